"""deploy/ gives every actor its own identity (``actor<i>.json``), as `gpp up` does:
the Compose services, Kubernetes Deployments, Secrets and the router's ACL are what
``python -m fleet_wire.access_deploy`` makes from one actor count, the credentials come
from ``python -m fleet_wire.access --actor-ids``, and a real router started from the
shipped router config drops what one actor's login publishes under another actor's id.

No Docker or Kubernetes: the files are parsed and rendered; the router is a real Zenoh
router on 127.0.0.1 with TLS and logins.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time

import yaml
from test_deploy import DEPLOY, REPO, RUN, _free_port, _router_secrets, actor_services, load_json5

from fleet_wire.access_deploy import render_all, router_acl


def run_module(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, "-m", *args], capture_output=True, text=True, env=env, timeout=60
    )


def test_the_shipped_files_are_what_the_generator_makes():
    n = len(actor_services())
    out = run_module("fleet_wire.access_deploy", "--actors", str(n), "--check")
    assert out.returncode == 0, out.stdout + out.stderr
    stale = run_module("fleet_wire.access_deploy", "--actors", str(n + 1), "--check")
    assert stale.returncode == 1 and "docker-compose.yml" in stale.stdout, stale.stdout


def test_four_actors_get_four_services_deployments_secrets_and_acl_subjects(tmp_path):
    deploy = tmp_path / "deploy"
    shutil.copytree(DEPLOY, deploy)
    out = run_module("fleet_wire.access_deploy", "--actors", "4", "--deploy", str(deploy))
    assert out.returncode == 0, out.stderr
    creds = run_module("fleet_wire.access", str(deploy / "secrets"), "--actor-ids", "0-3")
    assert creds.returncode == 0, creds.stderr
    made = {p.name for p in (deploy / "secrets" / "access").iterdir()}
    assert {f"actor{i}.json" for i in range(4)} <= made and "actor.json" not in made

    compose = yaml.safe_load((deploy / "docker-compose.yml").read_text())
    actors = {k: v for k, v in compose["services"].items() if k.startswith("actor")}
    assert sorted(actors) == [f"actor-{i}" for i in range(4)]
    files = []
    for i in range(4):
        svc = actors[f"actor-{i}"]
        argv = [str(a) for a in svc["command"]]
        assert argv[argv.index("--id") + 1] == str(i)
        assert argv[argv.index("--credentials") + 1] == f"/run/secrets/gpp-actor-{i}"
        assert svc["secrets"] == [f"gpp-actor-{i}", "gpp-tls-ca"]  # its own, nobody else's
        # Its spool on a named volume: kept batches outlive a crash of the container.
        spool = argv[argv.index("--spool") + 1]
        assert f"spool:{spool}" in svc["volumes"] and "spool" in compose["volumes"]
        files.append(compose["secrets"][f"gpp-actor-{i}"]["file"])
    assert files == [f"./secrets/access/actor{i}.json" for i in range(4)]
    for f in files:  # each names a file the credentials generator made
        assert (deploy / f).is_file(), f
        who = json.loads((deploy / f).read_text())["user"]
        assert f.endswith(f"/{who}.json")

    docs = [d for d in yaml.safe_load_all((deploy / "k8s" / "30-actors.yaml").read_text()) if d]
    assert [d["metadata"]["name"] for d in docs] == [f"gpp-actor-{i}" for i in range(4)]
    for i, d in enumerate(docs):
        assert d["kind"] == "Deployment" and d["spec"]["replicas"] == 1
        [vol] = [v for v in d["spec"]["template"]["spec"]["volumes"] if "projected" in v]
        secrets = [s["secret"]["name"] for s in vol["projected"]["sources"]]
        assert secrets == [f"gpp-actor-{i}", "gpp-tls"]  # one Secret per actor
        container = d["spec"]["template"]["spec"]["containers"][0]
        args = container["args"]
        assert args[args.index("--id") + 1] == str(i)
        [mount] = [m for m in container["volumeMounts"] if m["name"] == "spool"]
        assert mount["mountPath"] == args[args.index("--spool") + 1]

    router = load_json5(deploy / "zenoh-router.json5")
    assert router["access_control"] == router_acl(4)
    users = sorted(u for s in router["access_control"]["subjects"] for u in s["usernames"])
    assert users == sorted(["learner", "console", "observer", *(f"actor{i}" for i in range(4))])
    cm = yaml.safe_load_all((deploy / "k8s" / "10-router.yaml").read_text())
    [data] = [d["data"] for d in cm if d and d["kind"] == "ConfigMap"]
    assert data["router.json5"] == (deploy / "zenoh-router.json5").read_text()
    # Rendering again changes nothing: the generated parts are delimited, not appended.
    assert all(p.read_text() == t for p, t in render_all(deploy, 4).items())


def test_the_router_config_drops_an_actor_publishing_under_another_actors_id(tmp_path):
    """The shipped router config (endpoint and secret paths moved to a temporary folder):
    actor0's login reaches a learner on transitions/0, and its puts on transitions/1 (actor
    1's key) are dropped by the router, while actor1's own puts there arrive."""
    import zenoh

    sec = _router_secrets(tmp_path)
    port = _free_port()
    rcfg = zenoh.Config.from_file(str(DEPLOY / "zenoh-router.json5"))
    rcfg.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    rcfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(sec["dictionary"])))
    rcfg.insert_json5("transport/link/tls/listen_certificate", json.dumps(str(sec["cert"])))
    rcfg.insert_json5("transport/link/tls/listen_private_key", json.dumps(str(sec["key"])))

    def client(user: str):
        cfg = zenoh.Config.from_file(str(DEPLOY / "zenoh-client.json5"))
        cfg.insert_json5("connect/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
        cfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(sec["ca"])))
        c = json.loads((sec["access"] / f"{user}.json").read_text())
        auth = {"user": c["user"], "password": c["password"]}
        cfg.insert_json5("transport/auth/usrpwd", json.dumps(auth))
        return zenoh.open(cfg)

    router = zenoh.open(rcfg)
    opened = []
    try:
        learner, a0, a1 = (client(u) for u in ("learner", "actor0", "actor1"))
        opened += [learner, a0, a1]
        sub = learner.declare_subscriber(f"gpp/{RUN}/transitions/*")
        block = zenoh.CongestionControl.BLOCK
        seen: set[tuple[str, bytes]] = set()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and len(seen) < 2:
            a0.put(f"gpp/{RUN}/transitions/0", b"a0-own", congestion_control=block)
            a0.put(f"gpp/{RUN}/transitions/1", b"a0-forged", congestion_control=block)
            a1.put(f"gpp/{RUN}/transitions/1", b"a1-own", congestion_control=block)
            time.sleep(0.05)
            while (s := sub.try_recv()) is not None:
                seen.add((str(s.key_expr), s.payload.to_bytes()))
        time.sleep(0.5)
        while (s := sub.try_recv()) is not None:
            seen.add((str(s.key_expr), s.payload.to_bytes()))
        assert seen == {
            (f"gpp/{RUN}/transitions/0", b"a0-own"),
            (f"gpp/{RUN}/transitions/1", b"a1-own"),
        }, seen
        sub.undeclare()
    finally:
        for s in [*opened, router]:
            s.close()
