"""deploy/: the router config, Dockerfile, docker-compose.yml and Kubernetes manifests parse
and agree with the CLI (commands and flags checked with the real ``gpp`` parser), with each
other (port, run name, router address, checkpoint path) and with Zenoh itself.

Nothing here runs Docker or Kubernetes. The actors are one service (Compose) or one-pod
Deployment (Kubernetes) per actor id, each with its own login, as
``python -m fleet_wire.access_deploy`` makes them (tests/test_deploy_identities.py).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import re
import shlex
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from cli.main import build_parser

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy"
K8S = DEPLOY / "k8s"
PORT = 7447
RUN = "fleet"  # the run name every deployment file uses (compose: the ${GPP_RUN} default)
# The key expressions of issue 4 that deploy/README.md documents.
KEY_EXPRESSIONS = [
    "gpp/<run>/transitions/<actor>",
    "gpp/<run>/policy",
    "gpp/<run>/human/**",
    "gpp/<run>/control/**",
    "gpp/<run>/stats/**",
    "gpp/<run>/alive/<role>/<id>",
]


# --- the real CLI -------------------------------------------------------------------------


@functools.cache
def _subcommands() -> dict[str, argparse.ArgumentParser] | None:
    """The real parser's subcommands, or None if building the parser itself fails (then
    no check is excused as "not written yet" and the CLI tests fail with the real error)."""
    try:
        parser = build_parser()
    except Exception:
        return None
    for action in parser._actions:  # argparse keeps subparsers only here
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _missing(command: str) -> bool:
    subs = _subcommands()
    return subs is not None and command not in subs


def needs(*commands: str) -> pytest.MarkDecorator:
    """xfail only while a subcommand the check needs is not implemented yet."""
    absent = [c for c in commands if _missing(c)]
    return pytest.mark.xfail(
        bool(absent), reason=f"`gpp {' '.join(absent)}` not implemented yet", strict=False
    )


def parse_gpp(argv: list[str]) -> argparse.Namespace:
    """Parse a gpp command line with the real parser, as `gpp` would; fail on rejection.

    argparse also accepts unambiguous prefixes of long options, so additionally require
    every --flag to be spelled exactly as the subcommand defines it: a deploy file using
    --check for --checkpoint-dir would work today and break when another flag is added.
    """
    try:
        ns = build_parser().parse_args(argv)
    except SystemExit as exc:
        pytest.fail(f"the gpp parser rejects `gpp {shlex.join(argv)}` (exit {exc.code})")
    sub = _subcommands()[argv[0]]
    for token in argv[1:]:
        if token.startswith("--"):
            flag = token.split("=", 1)[0]
            assert flag in sub._option_string_actions, f"`gpp {argv[0]}` has no flag {flag}"
    return ns


def option(argv: list[str], flag: str) -> str | None:
    """The value given to ``flag`` in argv (``--flag v`` or ``--flag=v``), else None."""
    for i, token in enumerate(argv):
        if token == flag:
            return argv[i + 1]
        if token.startswith(flag + "="):
            return token.split("=", 1)[1]
    return None


def endpoint(value: str) -> tuple[str, int]:
    m = re.fullmatch(r"(?:tcp|tls)/(\[[^\]]+\]|[^:/\[\]]+):(\d+)", value)
    assert m, f"not a tcp/HOST:PORT or tls/HOST:PORT Zenoh endpoint: {value!r}"
    return m.group(1), int(m.group(2))


# --- json5 ----------------------------------------------------------------------------------


def strip_json5(text: str) -> str:
    """JSON5 as written in deploy/ (quoted keys) to JSON: drop // and /* */ comments
    outside strings and trailing commas before a closing bracket."""
    out, i, n = [], 0, len(text)
    while i < n:
        c = text[i]
        if c == '"':
            j = i + 1
            while text[j] != '"':
                j += 2 if text[j] == "\\" else 1
            out.append(text[i : j + 1])
            i = j + 1
        elif text.startswith("//", i):
            i = text.find("\n", i) if "\n" in text[i:] else n
        elif text.startswith("/*", i):
            i = text.index("*/", i) + 2
        else:
            out.append(c)
            i += 1
    return re.sub(r",(\s*[}\]])", r"\1", "".join(out))


def load_json5(path: Path) -> dict:
    return json.loads(strip_json5(path.read_text()))


def test_strip_json5_handles_comments_strings_and_trailing_commas():
    text = '{\n // c\n "a": "x//y", /* b */ "b": [1, 2,], "c": "q\\"//",\n}'
    assert json.loads(strip_json5(text)) == {"a": "x//y", "b": [1, 2], "c": 'q"//'}


def test_router_json5_is_a_standalone_router_on_7447_without_multicast():
    cfg = load_json5(DEPLOY / "zenoh-router.json5")
    assert cfg["mode"] == "router"
    assert cfg["listen"]["endpoints"] == [f"tls/[::]:{PORT}"]
    assert cfg["connect"]["endpoints"] == []
    assert cfg["scouting"]["multicast"]["enabled"] is False
    assert cfg["plugins"] == {}
    # Blocking congestion control must not give up on a slow learner after Zenoh's 5 s.
    block = cfg["transport"]["link"]["tx"]["queue"]["congestion_control"]["block"]
    assert block["wait_before_close"] >= 30_000_000  # microseconds


def test_client_json5_connects_to_the_compose_router():
    cfg = load_json5(DEPLOY / "zenoh-client.json5")
    assert cfg["mode"] == "client"
    assert cfg["scouting"]["multicast"]["enabled"] is False
    [ep] = cfg["connect"]["endpoints"]
    assert endpoint(ep) == ("router", PORT)
    assert "router" in compose()["services"]


@pytest.mark.parametrize("name", ["zenoh-router.json5", "zenoh-client.json5"])
def test_zenoh_itself_accepts_the_config_and_reads_the_same_values(name):
    # Zenoh rejects unknown keys, so this catches a misspelled key that plain JSON would not.
    import zenoh

    path = DEPLOY / name
    cfg = zenoh.Config.from_file(str(path))
    ours = load_json5(path)
    assert json.loads(cfg.get_json("mode")) == ours["mode"]
    assert json.loads(cfg.get_json("connect/endpoints")) == ours["connect"]["endpoints"]
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    if "listen" in ours:
        assert json.loads(cfg.get_json("listen/endpoints")) == ours["listen"]["endpoints"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


SECRETS = "/run/secrets/"


def test_router_json5_requires_tls_a_login_and_the_fleet_acl():
    from fleet_wire.access_deploy import router_acl

    cfg = load_json5(DEPLOY / "zenoh-router.json5")
    n = len(actor_services())
    assert cfg["access_control"] == router_acl(n), "python -m fleet_wire.access_deploy --actors N"
    users = [u for s in cfg["access_control"]["subjects"] for u in s["usernames"]]
    assert "actor" not in users  # no shared actor identity: one per actor id
    assert cfg["access_control"]["default_permission"] == "deny"
    assert cfg["transport"]["auth"]["usrpwd"] == {"dictionary_file": SECRETS + "gpp-dictionary"}
    tls = cfg["transport"]["link"]["tls"]
    assert tls == {
        "listen_certificate": SECRETS + "gpp-tls-cert",
        "listen_private_key": SECRETS + "gpp-tls-key",
    }


def _router_secrets(tmp_path: Path) -> dict[str, Path]:
    """What deploy/README.md tells operators to make: a CA, the router's certificate and
    key, and the fleet's credentials."""
    from test_access_control import _tls_files

    from fleet_wire.access import generate

    files = _tls_files(tmp_path / "tls")
    access = generate(tmp_path, RUN, range(len(actor_services())))
    return {**files, "dictionary": access / "dictionary.txt", "access": access}


def test_router_config_enforces_logins_and_the_acl_over_tls_on_loopback(tmp_path):
    """Open a real router from deploy/zenoh-router.json5 (endpoint moved to loopback and a
    free port, secrets from a temporary folder) and clients from deploy/zenoh-client.json5
    with the CA and a login: the console's control message reaches a learner, an actor's
    does not, and a client without a login cannot connect."""
    import zenoh

    sys.path.insert(0, str(REPO / "tests"))
    sec = _router_secrets(tmp_path)
    port = _free_port()
    rcfg = zenoh.Config.from_file(str(DEPLOY / "zenoh-router.json5"))
    rcfg.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    rcfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(sec["dictionary"])))
    rcfg.insert_json5("transport/link/tls/listen_certificate", json.dumps(str(sec["cert"])))
    rcfg.insert_json5("transport/link/tls/listen_private_key", json.dumps(str(sec["key"])))

    def client(role: str | None):
        cfg = zenoh.Config.from_file(str(DEPLOY / "zenoh-client.json5"))
        cfg.insert_json5("connect/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
        cfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(sec["ca"])))
        if role:
            c = json.loads((sec["access"] / f"{role}.json").read_text())
            auth = {"user": c["user"], "password": c["password"]}
            cfg.insert_json5("transport/auth/usrpwd", json.dumps(auth))
        return zenoh.open(cfg)

    router = zenoh.open(rcfg)
    opened = []
    try:
        with pytest.raises(zenoh.ZError):
            opened.append(client(None))
        learner, console, actor = (client(r) for r in ("learner", "console", "actor0"))
        opened += [learner, console, actor]
        sub = learner.declare_subscriber(f"gpp/{RUN}/control/**")
        key = f"gpp/{RUN}/control/pause"
        block = zenoh.CongestionControl.BLOCK
        got, deadline = None, time.monotonic() + 10
        while got is None and time.monotonic() < deadline:
            # Repeat until the subscription has propagated through the router.
            actor.put(key, b"forged", congestion_control=block)
            console.put(key, b"ok", congestion_control=block)
            time.sleep(0.05)
            got = sub.try_recv()
        assert got is not None, "nothing arrived through the router within 10 s"
        time.sleep(0.5)
        seen = [got.payload.to_bytes()]
        while (more := sub.try_recv()) is not None:
            seen.append(more.payload.to_bytes())
        assert set(seen) == {b"ok"}, seen  # the actor identity may not send control
        sub.undeclare()
    finally:
        for s in [*opened, router]:
            s.close()


# --- docker-compose.yml ------------------------------------------------------------------------


def _compose_interpolate(value):
    """Compose variable interpolation with every variable unset: ${VAR:-default} becomes
    the default, $$ a literal $. A bare $VAR or ${VAR} (no default) is an error here, so
    that the file works without an .env file."""
    if isinstance(value, dict):
        return {k: _compose_interpolate(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_compose_interpolate(v) for v in value]
    if not isinstance(value, str):
        return value
    s = value.replace("$$", "\0")
    s = re.sub(r"\$\{\w+:-([^}]*)\}", r"\1", s)
    assert "$" not in s, f"compose variable without a default in {value!r}"
    return s.replace("\0", "$")


@functools.cache
def compose() -> dict:
    return _compose_interpolate(yaml.safe_load((DEPLOY / "docker-compose.yml").read_text()))


def _argv(service: dict) -> list[str]:
    return [str(a) for a in service["command"]]


def actor_services() -> list[str]:
    """Compose's actor services, actor-0 .. actor-<N-1> (fleet_wire.access_deploy)."""
    names = [n for n in compose()["services"] if n.startswith("actor-")]
    assert names == [f"actor-{i}" for i in range(len(names))] and names, names
    return names


def test_compose_services_image_and_build():
    c = compose()
    assert set(c["services"]) == {"router", "learner", "console", *actor_services()}
    for name in ("learner", "console", *actor_services()):
        s = c["services"][name]
        assert s["image"] == "gpp-fleet:latest"
        context = (DEPLOY / s["build"]["context"]).resolve()
        assert context == REPO
        assert (context / s["build"]["dockerfile"]).is_file()
        assert "router" in s["depends_on"]


def test_compose_router_runs_zenohd_on_the_mounted_json5_and_publishes_7447():
    r = compose()["services"]["router"]
    assert r["image"].startswith("eclipse/zenoh:")
    assert r["command"][0] == "-c"
    target = r["command"][1]
    mounts = [v.split(":") for v in r["volumes"]]
    assert [src for src, dst, *_ in mounts if dst == target] == ["./zenoh-router.json5"]
    assert (DEPLOY / "zenoh-router.json5").is_file()
    assert f"{PORT}:{PORT}/tcp" in r["ports"]


def test_compose_learner_has_a_checkpoint_volume_and_resumes():
    c = compose()
    learner = c["services"]["learner"]
    argv = _argv(learner)
    assert argv[0] == "learner"
    assert "--resume" in argv
    ckpt = option(argv, "--checkpoint-dir")
    mounts = dict(reversed(v.split(":")[:2]) for v in learner["volumes"])
    assert ckpt in mounts, "--checkpoint-dir is not a mounted volume"
    assert mounts[ckpt] in c["volumes"], "the checkpoint volume is not a named volume"
    assert "on-failure" in learner["restart"]


def test_compose_actors_are_one_service_per_id_without_fixed_names_or_ports():
    for i, name in enumerate(actor_services()):
        actor = compose()["services"][name]
        argv = _argv(actor)
        assert (option(argv, "--id"), option(argv, "--seed")) == (str(i), str(i)), name
        assert "container_name" not in actor and "ports" not in actor and "deploy" not in actor


def test_compose_console_is_behind_a_profile_with_a_terminal():
    console = compose()["services"]["console"]
    assert console["profiles"] == ["console"]
    assert console["stdin_open"] is True and console["tty"] is True
    assert _argv(console)[0] == "console"


def compose_command_lines(tmp_path: Path) -> dict[str, list[str]]:
    s = compose()["services"]
    actors = {name: _argv(s[name]) for name in actor_services()}
    return {"learner": _argv(s["learner"]), **actors, "console": _argv(s["console"])}


def test_compose_endpoints_and_run_names_agree(tmp_path):
    for service, argv in compose_command_lines(tmp_path).items():
        assert option(argv, "--run") == RUN, service
        assert endpoint(option(argv, "--connect")) == ("router", PORT), service
        # Across machines passwords and Q-tables must not travel in clear text.
        assert option(argv, "--connect").startswith("tls/"), service


@pytest.mark.parametrize(
    "service,command",
    [
        pytest.param(svc, cmd, marks=needs(cmd), id=svc)
        for svc, cmd in [("learner", "learner"), ("actor-0", "actor"), ("console", "console")]
    ],
)
def test_compose_commands_parse_with_the_real_cli(tmp_path, service, command):
    argv = compose_command_lines(tmp_path)[service]
    assert argv[0] == command
    parse_gpp(argv)


# --- Kubernetes -----------------------------------------------------------------------------


@functools.cache
def k8s_docs() -> list[dict]:
    docs = []
    for path in sorted(K8S.glob("*.yaml")):
        docs += [d for d in yaml.safe_load_all(path.read_text()) if d]
    return docs


def k8s(kind: str, name: str | None = None) -> dict:
    found = [d for d in k8s_docs() if d["kind"] == kind and name in (None, d["metadata"]["name"])]
    assert len(found) == 1, f"expected one {kind} {name or ''}, found {len(found)}"
    return found[0]


def _k8s_expand(s: str) -> str:
    """Kubernetes' expansion of command/args with no env vars defined: $$ -> $, and a
    $(VAR) reference to an undefined variable stays as written."""
    return re.sub(r"\$\$", "$", s)


def _container(workload: dict) -> dict:
    [c] = workload["spec"]["template"]["spec"]["containers"]
    return c


def _k8s_argv(workload: dict) -> list[str]:
    c = _container(workload)
    return [_k8s_expand(str(a)) for a in c.get("command", []) + c.get("args", [])]


def test_k8s_documents_are_well_formed_and_share_one_namespace():
    docs = k8s_docs()
    ns = k8s("Namespace")["metadata"]["name"]
    assert (K8S / "00-namespace.yaml").is_file()  # applied first by `kubectl apply -f`
    for d in docs:
        assert {"apiVersion", "kind", "metadata"} <= set(d), d.get("kind")
        if d["kind"] != "Namespace":
            assert d["metadata"]["namespace"] == ns, d["metadata"]["name"]
    kinds = sorted(d["kind"] for d in docs)
    actors = ["Deployment"] * len(k8s_actors())
    assert kinds == sorted(
        ["Namespace", "ConfigMap", "Deployment", "Service", "Service", "StatefulSet", *actors]
    )


def test_k8s_workload_selectors_match_their_pods():
    for d in k8s_docs():
        if d["kind"] in ("Deployment", "StatefulSet"):
            labels = d["spec"]["template"]["metadata"]["labels"]
            assert d["spec"]["selector"]["matchLabels"].items() <= labels.items()
    for svc in (d for d in k8s_docs() if d["kind"] == "Service"):
        pods = [
            w
            for w in k8s_docs()
            if w["kind"] in ("Deployment", "StatefulSet")
            and svc["spec"]["selector"].items()
            <= w["spec"]["template"]["metadata"]["labels"].items()
        ]
        assert len(pods) == 1, f"Service {svc['metadata']['name']} selects {len(pods)} workloads"


def test_k8s_router_configmap_is_the_router_json5_and_the_service_exposes_7447():
    cm = k8s("ConfigMap", "gpp-router-config")
    assert cm["data"]["router.json5"] == (DEPLOY / "zenoh-router.json5").read_text()
    dep = k8s("Deployment", "gpp-router")
    c = _container(dep)
    assert c["image"].startswith("eclipse/zenoh:")
    assert c["image"] == compose()["services"]["router"]["image"]  # same zenohd both ways
    assert c["args"][0] == "-c"
    cfg_path = Path(c["args"][1])
    [mount] = [m for m in c["volumeMounts"] if Path(m["mountPath"]) == cfg_path.parent]
    [vol] = [v for v in dep["spec"]["template"]["spec"]["volumes"] if v["name"] == mount["name"]]
    assert vol["configMap"]["name"] == cm["metadata"]["name"]
    assert cfg_path.name in cm["data"]
    ports = {p["name"]: p["containerPort"] for p in c["ports"]}
    svc = k8s("Service", "gpp-router")
    [sp] = svc["spec"]["ports"]
    assert sp["port"] == PORT and ports[sp["targetPort"]] == PORT


def test_k8s_learner_statefulset_keeps_checkpoints_on_a_persistent_volume():
    sts = k8s("StatefulSet", "gpp-learner")
    assert sts["spec"]["replicas"] == 1  # one learner owns the Q-tables
    governing = k8s("Service", sts["spec"]["serviceName"])
    assert governing["spec"]["clusterIP"] == "None"
    argv = _k8s_argv(sts)
    assert argv[0] == "learner" and "--resume" in argv
    [claim] = sts["spec"]["volumeClaimTemplates"]
    assert claim["spec"]["resources"]["requests"]["storage"]
    [mount] = [m for m in _container(sts)["volumeMounts"] if m["name"] == claim["metadata"]["name"]]
    assert mount["mountPath"] == option(argv, "--checkpoint-dir")
    # The same path as in compose, where the Dockerfile prepares it for the image's user.
    assert mount["mountPath"] == option(_argv(compose()["services"]["learner"]), "--checkpoint-dir")
    assert sts["spec"]["template"]["spec"]["securityContext"]["fsGroup"] == 10001


def k8s_actors() -> list[dict]:
    """The actors' one-pod Deployments, gpp-actor-0 .. gpp-actor-<N-1>, in id order."""
    deps = [
        d
        for d in k8s_docs()
        if d["kind"] == "Deployment" and d["metadata"]["name"].startswith("gpp-actor-")
    ]
    names = [d["metadata"]["name"] for d in deps]
    assert names == [f"gpp-actor-{i}" for i in range(len(names))] and names, names
    return deps


def test_k8s_actors_are_one_pod_each_with_their_own_id():
    assert len(k8s_actors()) == len(actor_services())  # the same fleet both ways
    for i, dep in enumerate(k8s_actors()):
        assert dep["spec"]["replicas"] == 1
        # An old and a new pod under one id at once would be two actors with one identity.
        assert dep["spec"]["strategy"] == {"type": "Recreate"}
        argv = _k8s_argv(dep)
        assert (option(argv, "--id"), option(argv, "--seed")) == (str(i), str(i))


def k8s_command_lines(tmp_path: Path) -> dict[str, list[str]]:
    actors = {d["metadata"]["name"]: _k8s_argv(d) for d in k8s_actors()}
    return {"learner": _k8s_argv(k8s("StatefulSet", "gpp-learner")), **actors}


def test_k8s_endpoints_name_the_router_service_and_run_names_agree(tmp_path):
    svc = k8s("Service", "gpp-router")
    for role, argv in k8s_command_lines(tmp_path).items():
        assert option(argv, "--run") == RUN, role
        assert endpoint(option(argv, "--connect")) == (svc["metadata"]["name"], PORT), role
        assert option(argv, "--connect").startswith("tls/"), role


@pytest.mark.parametrize(
    "workload,role",
    [
        pytest.param(w, r, marks=needs(r))
        for w, r in [("learner", "learner"), ("gpp-actor-0", "actor")]
    ],
)
def test_k8s_commands_parse_with_the_real_cli(tmp_path, workload, role):
    argv = k8s_command_lines(tmp_path)[workload]
    assert argv[0] == role
    parse_gpp(argv)


# --- Dockerfile ----------------------------------------------------------------------------


def test_dockerfile_installs_every_package_and_runs_gpp():
    text = (DEPLOY / "Dockerfile").read_text()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    assert lines[0] == "FROM python:3.11-slim"
    assert 'ENTRYPOINT ["gpp"]' in lines
    assert any(re.match(r"RUN pip install \.( |$)", ln) for ln in lines)
    copied = set()
    for ln in lines:
        if ln.startswith("COPY "):
            *sources, _dest = ln.split()[1:]
            for src in sources:
                assert (REPO / src).exists(), f"Dockerfile copies missing {src}"
                copied.add(src)
    # Every package directory pyproject.toml installs must be in the image.
    pyproject = (REPO / "pyproject.toml").read_text()
    include = re.search(r"include = \[([^\]]*)\]", pyproject).group(1)
    for pattern in re.findall(r'"([^"]+)"', include):
        assert pattern.rstrip("*") in copied, f"Dockerfile does not copy {pattern}"
    assert {"pyproject.toml", "README.md"} <= copied
    # /checkpoints must exist in the image for the named volume to inherit its owner.
    assert "/checkpoints" in text and "uid 10001" in text


# --- README ----------------------------------------------------------------------------------


README = (DEPLOY / "README.md").read_text()


def readme_gpp_lines() -> list[list[str]]:
    lines = []
    for block in re.findall(r"```bash\n(.*?)```", README, flags=re.S):
        for ln in textwrap.dedent(block).splitlines():
            ln = ln.split(" #", 1)[0].strip()
            if ln.startswith("gpp "):
                lines.append(shlex.split(ln)[1:])
    return lines


def test_readme_has_the_sections_and_key_expressions():
    assert README.startswith("# Running across machines")
    for heading in (
        "One machine",
        "Two hosts by hand",
        "Docker Compose",
        "Kubernetes",
        "Checkpoints and resume",
    ):
        assert f"## {heading}" in README
    for key in KEY_EXPRESSIONS:
        assert f"`{key}`" in README, key
    assert "docker compose -f deploy/docker-compose.yml up" in README
    assert "python -m fleet_wire.access_deploy --actors" in README
    assert "kubectl apply -f deploy/k8s/" in README
    assert "--listen tls/0.0.0.0:7447" in README
    for heading in ("Secrets", "Security"):
        assert f"## {heading}" in README


def readme_key_table() -> list[str]:
    return re.findall(r"^\| `(gpp/[^`]+)`", README, flags=re.M)


def test_readme_key_table_matches_the_protocol_module():
    """The table of keys in deploy/README.md against fleet_wire.protocol.Keys, the one
    module that spells them: every key it builds is documented, every documented key is
    one it builds; and the deploy files' run name and port are valid for it."""
    protocol = pytest.importorskip("fleet_wire.protocol", reason="wire protocol not written yet")
    zsession = pytest.importorskip("fleet_wire.zsession", reason="wire sessions not written yet")
    keys = protocol.Keys(RUN)  # also validates the run name the deploy files use
    built = [
        keys.transitions(4294967295),
        keys.policy,
        keys.policy_latest,
        keys.stats_all,
        keys.control_all,
        keys.human_all,
        keys.alive("actor", 3),
    ]
    table = readme_key_table()
    patterns = {
        doc: re.compile(
            re.escape(doc)
            .replace(re.escape("<run>"), re.escape(RUN))
            .replace(re.escape("<actor>"), r"\d+")
            .replace(re.escape("<id>"), r"\d+")
            .replace(re.escape("<role>"), r"[a-z][a-z0-9_]*")
        )
        for doc in table
    }
    for key in built:
        assert any(p.fullmatch(key) for p in patterns.values()), f"{key} is not in the README"
    for doc, p in patterns.items():
        assert any(p.fullmatch(key) for key in built), f"README documents {doc}, Keys has not"
    assert zsession.DEFAULT_PORT == PORT
    # Actor ids derived by CRC-32 fit the protocol's id range.
    assert protocol.ACTOR_ID_LIMIT == 2**32


def test_readme_names_only_files_services_and_workloads_that_exist():
    for path in re.findall(r"deploy/[\w./-]+", README):
        if path.startswith("deploy/secrets"):  # made by the README's commands, git-ignored
            continue
        assert (REPO / path.rstrip(".")).exists(), path
    for svc in re.findall(r"--scale (\w+)=", README) + re.findall(r"logs -f (\w+)$", README, re.M):
        assert svc in compose()["services"], svc
    for kind, name in re.findall(r"(deployment|statefulset)/([\w-]+)", README):
        k8s({"deployment": "Deployment", "statefulset": "StatefulSet"}[kind], name)


@pytest.mark.parametrize(
    "argv",
    [pytest.param(a, marks=needs(a[0]), id=" ".join(a[:1] + a[-2:])) for a in readme_gpp_lines()],
)
def test_readme_gpp_commands_parse_with_the_real_cli(argv):
    parse_gpp(argv)
    for flag in ("--listen", "--connect"):
        if option(argv, flag) is not None:
            assert endpoint(option(argv, flag))[1] == PORT
    listen = option(argv, "--listen")
    if listen is not None and not listen.startswith("tcp/127.0.0.1:"):
        # What the README tells people to type must not be refused (or be unsafe).
        assert "--credentials" in argv and listen.startswith("tls/"), argv


def test_readme_covers_every_role():
    assert {a[0] for a in readme_gpp_lines()} >= {"up", "learner", "actor", "console"}


# --- --help of the services ------------------------------------------------------------------


@pytest.mark.parametrize(
    "command,flags",
    [
        pytest.param(
            "learner",
            ["--run", "--listen", "--connect", "--checkpoint-dir", "--resume"],
            marks=needs("learner"),
        ),
        pytest.param(
            "actor", ["--run", "--id", "--connect", "--batch", "--seed"], marks=needs("actor")
        ),
        pytest.param("console", ["--run", "--connect"], marks=needs("console")),
    ],
)
def test_help_lists_the_multi_host_flags(command, flags):
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }
    out = subprocess.run(
        [sys.executable, "-m", "gpp.cli", command, "--help"],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    for flag in flags:
        assert flag in out.stdout, f"`gpp {command} --help` does not list {flag}"


# --- secrets ----------------------------------------------------------------------------------


def own_secret(service: str) -> tuple[str, str]:
    """(Compose secret, credentials file) of a service: actor-i has actor<i>.json."""
    if service.startswith("actor-"):
        i = service.split("-")[1]
        return f"gpp-actor-{i}", f"actor{i}.json"
    return f"gpp-{service}", f"{service}.json"


def _secret_args(argv: list[str]) -> tuple[str, str]:
    return option(argv, "--credentials"), option(argv, "--tls-ca")


def test_compose_gives_each_service_only_its_own_login_and_the_router_its_keys(tmp_path):
    c = compose()
    declared = c["secrets"]
    for name, spec in declared.items():
        assert spec["file"].startswith("./secrets/"), name  # git-ignored, never committed
    assert (DEPLOY / ".gitignore").read_text().split() == ["secrets/"]
    for service, argv in compose_command_lines(tmp_path).items():
        secret, file = own_secret(service)
        creds, ca = _secret_args(argv)
        assert creds == SECRETS + secret, service
        assert ca == SECRETS + "gpp-tls-ca", service
        mounted = c["services"][service]["secrets"]
        assert sorted(mounted) == sorted([secret, "gpp-tls-ca"]), service
        assert declared[secret]["file"] == f"./secrets/access/{file}"
    router = c["services"]["router"]["secrets"]
    cfg = load_json5(DEPLOY / "zenoh-router.json5")
    paths = [cfg["transport"]["auth"]["usrpwd"]["dictionary_file"]]
    paths += list(cfg["transport"]["link"]["tls"].values())
    assert sorted(SECRETS + n for n in router) == sorted(paths)


def _projected(workload: dict, mount_path: str) -> dict[str, tuple[str, str]]:
    """Files under ``mount_path`` from projected Secret volumes: path -> (secret, key)."""
    c = _container(workload)
    [m] = [m for m in c["volumeMounts"] if m["mountPath"] == mount_path]
    [vol] = [v for v in workload["spec"]["template"]["spec"]["volumes"] if v["name"] == m["name"]]
    out = {}
    for src in vol["projected"]["sources"]:
        for item in src["secret"]["items"]:
            out[f"{mount_path}/{item['path']}"] = (src["secret"]["name"], item["key"])
    return out


def test_k8s_pods_mount_only_their_own_login_from_secrets(tmp_path):
    workloads = {"learner": k8s("StatefulSet", "gpp-learner")}
    workloads.update((d["metadata"]["name"], d) for d in k8s_actors())
    for role, argv in k8s_command_lines(tmp_path).items():
        files = _projected(workloads[role], SECRETS.rstrip("/"))
        creds, ca = _secret_args(argv)
        own = ("gpp-access", "learner.json") if role == "learner" else (role, "actor.json")
        assert files == {creds: own, ca: ("gpp-tls", "ca.pem")}, role
        # The pod's user (10001) reads the group-readable files through fsGroup.
        assert workloads[role]["spec"]["template"]["spec"]["securityContext"]["fsGroup"] == 10001
    files = _projected(k8s("Deployment", "gpp-router"), SECRETS.rstrip("/"))
    assert files == {
        SECRETS + "gpp-dictionary": ("gpp-access", "dictionary.txt"),
        SECRETS + "gpp-tls-cert": ("gpp-tls", "cert.pem"),
        SECRETS + "gpp-tls-key": ("gpp-tls", "key.pem"),
    }
