"""Access control on a real fleet (issue 10, item 2): `gpp up` turns authentication and a
least-privilege Zenoh ACL on by default.

An anonymous client and a client holding the actor identity each try what issue 10 found
an unauthenticated client could do: pause and stop the fleet, set w and greedy_prob, send
human rewards and a potential, publish a forged snapshot (version 2**62) and forged
learner stats, and read the Q-table and config from the policy queryable. Nothing may
change: the learner and actor stay unpaused with the same w and no human input
accepted, the actor never acts on the forged version, the launcher never sees the forged
stats, the queryable answers nobody but fleet readers, and the fleet keeps learning. Then
the console identity pauses the fleet (acknowledged) and stops it.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from faults import until  # noqa: E402
from procs import GPP, ROOT, free_port  # noqa: E402

from fleet_wire.protocol import (  # noqa: E402
    Autonomy,
    Explore,
    Feedback,
    Keys,
    Pause,
    SnapshotMessage,
    Stats,
    Stop,
    decode_snapshot,
    decode_stats,
    encode_control,
    encode_feedback,
    encode_snapshot,
    encode_stats,
)

RUN = "fleet"
BLOCK = zenoh.CongestionControl.BLOCK


def conf_for(port: int, creds: Path | None) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if creds is not None and creds.is_file():
        c = json.loads(creds.read_text())
        usrpwd = {"user": c["user"], "password": c["password"]}
        conf.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    return conf


class Watch:
    """The newest learner and actor stats, read with the observer identity (anonymous
    where no credentials exist, as on a fleet without access control)."""

    def __init__(self, port: int, creds: Path | None):
        self.latest: dict[str, Stats] = {}
        deadline = time.monotonic() + 30
        while True:
            try:
                self.session = zenoh.open(conf_for(port, creds))
                break
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.3)
        self.sub = self.session.declare_subscriber(Keys(RUN).stats_all, self._on)

    def _on(self, sample) -> None:
        try:
            st = decode_stats(sample.payload.to_bytes())
        except Exception:
            return
        self.latest[f"{st.role}/{st.ident}"] = st

    def latest_versions(self) -> list[int]:
        """Versions of every answer to a policy query (what a joining actor would get)."""
        out = []
        for r in self.session.get(Keys(RUN).policy_latest, timeout=3.0):
            if r.ok is not None:
                out.append(decode_snapshot(r.ok.payload.to_bytes()).version)
        return out

    def learner(self) -> Stats | None:
        return self.latest.get("learner/0")

    def wait(self, pred, timeout: float, what: str):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            out = pred()
            if out:
                return out
            time.sleep(0.1)
        pytest.fail(f"timed out waiting for {what}")

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def attack(port: int, creds: Path | None, sender: str, base: int, shape, during) -> dict:
    """Everything a forger tried in issue 10; returns what it observed. ``during()`` runs
    while the forger's session (and its forged policy queryable) is still open."""
    try:
        s = zenoh.open(conf_for(port, creds))
    except zenoh.ZError:
        return {"session": False, "replies": 0}
    k = Keys(RUN)
    forged_reply = encode_snapshot(
        SnapshotMessage(version=2**62, base=2**62, shape=(1, 1), q=np.zeros((1, 1)))
    )

    def answer(query) -> None:  # a late-joining actor would start from this table
        query.reply(k.policy_latest, forged_reply)

    queryable = s.declare_queryable(k.policy_latest, answer)
    try:

        def put(key: str, payload: bytes, n: int = 1) -> None:
            pub = s.declare_publisher(key, congestion_control=BLOCK)
            for _ in range(n):
                pub.put(payload)
            pub.undeclare()

        put(k.control("pause"), encode_control(Pause(seq=0, sender=sender)))
        put(k.control("autonomy"), encode_control(Autonomy(seq=1, sender=sender, w=1.0)))
        put(k.control("explore"), encode_control(Explore(seq=2, sender=sender, greedy_prob=0.0)))
        for i in range(50):
            fb = Feedback(0, 10.0, 6, None, 1.0, 3 + i, sender)
            put(k.human("feedback"), encode_feedback(fb))
        # A snapshot far ahead of any real one would freeze actors on this table.
        for final in (False, True):  # a forged final used to make actors exit 0
            snap = SnapshotMessage(
                version=2**62,
                base=base,
                shape=shape,
                index=np.array([0], np.int64),
                values=np.array([1e6]),
                final=final,
            )
            put(k.policy, encode_snapshot(snap))
        put(k.stats("learner", 0), encode_stats(Stats("learner", 0, 0, {"run": RUN})), 5)
        replies = sum(1 for r in s.get(k.policy_latest, timeout=2.0) if r.ok is not None)
        put(k.control("stop"), encode_control(Stop(seq=60, sender=sender)))
        time.sleep(0.5)  # let the router take (or drop) the last puts before closing
        during()
        return {"session": True, "replies": replies}
    finally:
        queryable.undeclare()
        s.close()


def console(port: int, creds: Path | None, *action: str, timeout: float = 60):
    argv = [*GPP, "console", *action, "--run", RUN, "--connect", f"tcp/127.0.0.1:{port}"]
    argv += ["--credentials", str(creds) if creds else "none"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, env=env)


def test_only_the_console_identity_controls_a_gpp_up_fleet(procs, tmp_path):
    port = free_port()
    folder = tmp_path / "run"
    up = procs.start(
        "up",
        "up",
        "vrp",  # the console's controls (explore, reward) act on a vrp fleet
        *("--run", RUN, "--port", str(port), "--checkpoint-dir", str(folder)),
        *("--actors", "1", "--episodes", "100000000", "--no-record", "--stop-timeout", "10"),
    )
    access = folder / "access"
    watch = Watch(port, access / "observer.json")
    try:
        watch.wait(
            lambda: (st := watch.learner()) and st["version"] > 0 and "actor/0" in watch.latest,
            60,
            "learner and actor stats",
        )
        first = watch.learner()
        op0 = first["operator"]
        assert op0["paused"] is False
        w0 = op0["w"]

        # The default problem (vrp 2x3): a one-entry delta on top of the learner's version.
        forge = {"base": first["version"], "shape": (250_000, 16)}
        for who, creds in (("anonymous", None), ("actor identity", access / "actor0.json")):
            answers: list[int] = []

            def during(out: list[int] = answers) -> None:
                out.extend(watch.latest_versions())

            seen = attack(port, creds, who, **forge, during=during)
            time.sleep(3.0)  # several stats periods: what got through would show by now
            st = watch.learner()
            op = st["operator"]
            assert op["paused"] is False, f"{who} paused the fleet: {op}"
            assert op["w"] == w0, f"{who} changed w: {op}"
            assert sum(op.get("accepted", {}).values()) == 0, f"{who}'s human input: {op}"
            assert up.poll() is None, f"{who} stopped the fleet:\n{procs.log('up')[-2000:]}"
            assert st["version"] > first["version"], "the fleet stopped learning"
            actor = watch.latest["actor/0"]
            assert actor["paused"] is False
            assert actor["version"] < 2**62 and actor["newest"] < 2**62, f"{who}: {actor}"
            assert "ignored" not in procs.log("up"), f"{who}'s learner stats reached gpp up"
            if creds is None:
                assert seen == {"session": False, "replies": 0}, "an anonymous client got in"
                answers = watch.latest_versions()
            else:  # a fleet member may read the policy (actors start from it) ...
                assert seen == {"session": True, "replies": 1}, seen
            # ... but only the learner answers the policy queryable: one real version.
            assert len(answers) == 1 and answers[0] < 2**62, f"{who}: {answers}"
            first = st

        # The operator's identity does what the forgers could not.
        r = console(port, access / "console.json", "pause")
        assert r.returncode == 0 and "acknowledged" in r.stdout, r.stdout + r.stderr
        watch.wait(lambda: watch.learner()["operator"]["paused"], 10, "paused learner")
        r = console(port, access / "console.json", "stop")
        assert r.returncode == 0, r.stdout + r.stderr
        assert procs.wait(up, 60) == 0
    finally:
        watch.close()


@pytest.fixture
def secured_learner(procs, tmp_path):
    """A bare `gpp learner` with credentials from fleet_wire.access.generate (no actors:
    these tests only knock on its door)."""
    from fleet_wire.access import generate

    access = generate(tmp_path / "run", RUN)
    port = free_port()
    procs.start(
        "learner",
        *("learner", "--run", RUN, "--listen", f"tcp/127.0.0.1:{port}", "--no-checkpoint"),
        *("--credentials", str(access / "learner.json"), "--quiet"),
    )
    Watch(port, access / "observer.json").close()  # up once an identity gets in
    return port, access


def one_error_line(r: subprocess.CompletedProcess) -> str:
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gpp: error: "), r.stderr
    assert "Traceback" not in r.stdout + r.stderr
    return lines[0]


def test_wrong_or_missing_credentials_fail_in_one_line_without_retrying(secured_learner, tmp_path):
    port, access = secured_learner
    wrong = tmp_path / "wrong.json"
    creds = json.loads((access / "console.json").read_text())
    wrong.write_text(json.dumps({**creds, "password": "not-" + creds["password"]}))
    r = console(port, wrong, "status", timeout=30)
    assert r.returncode == 2
    assert "refused user 'console' (wrong password" in one_error_line(r)
    r = console(port, None, "status", timeout=30)
    assert r.returncode == 2
    assert "refused an anonymous session: it requires credentials" in one_error_line(r)
    # An actor would otherwise retry for its whole --wait-s (30 s) and then say "cannot
    # reach": a router that answers TCP but refuses the login is final.
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    wrong.write_text(json.dumps({"user": "actor", "password": "guess"}))
    t0 = time.monotonic()
    r = subprocess.run(
        [*GPP, "actor", "--run", RUN, "--id", "0", "--connect", f"tcp/127.0.0.1:{port}"]
        + ["--credentials", str(wrong)],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert r.returncode == 2 and time.monotonic() - t0 < 15
    assert "refused user 'actor'" in one_error_line(r)
    r = subprocess.run(
        [*GPP, "console", "status", "--credentials", str(tmp_path / "missing.json")],
        capture_output=True,
        text=True,
        timeout=30,
        env=env,
    )
    assert r.returncode == 2 and "cannot be used" in one_error_line(r)


@pytest.mark.parametrize(
    "listen", ["tcp/0.0.0.0:7447", "tcp/[::]:7447", "tls/192.0.2.1:7447", "tcp/gpp.example:7"]
)
def test_a_learner_refuses_to_listen_beyond_loopback_without_auth(listen, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    argv = [*GPP, "learner", "--listen", listen, "--no-checkpoint"]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path)
    assert r.returncode == 2
    line = one_error_line(r)
    assert f"refusing to listen on {listen} without authentication" in line
    assert "--insecure" in line


def test_listen_check_passes_loopback_credentials_mtls_and_insecure():
    from fleet_wire.zsession import check_listen_secure, is_loopback
    from gpp.params import ParamError

    assert is_loopback("tcp/127.0.0.1:7447") and is_loopback("tcp/[::1]:7447")
    assert is_loopback("tcp/localhost:7447") and is_loopback("tls/127.0.0.5:1#iface=lo")
    assert not is_loopback("tcp/[::]:7447") and not is_loopback("tcp/10.0.0.1:7447")

    def conf(**extra):
        c = zenoh.Config()
        c.insert_json5("listen/endpoints", '["tcp/0.0.0.0:7447"]')
        for path, value in extra.items():
            c.insert_json5(path.replace("__", "/"), json.dumps(value))
        return c

    with pytest.raises(ParamError):
        check_listen_secure(conf(), insecure=False)
    check_listen_secure(conf(), insecure=True)
    check_listen_secure(conf(transport__auth__usrpwd__dictionary_file="/x"), insecure=False)
    check_listen_secure(conf(transport__link__tls__enable_mtls=True), insecure=False)


def _tls_files(d: Path) -> dict[str, Path]:
    """A throwaway CA and a server certificate for 127.0.0.1 signed by it. Zenoh's TLS
    (rustls) refuses a lone self-signed certificate as its own trust anchor, so the test
    makes a CA, as deploy/README.md tells operators to."""
    d.mkdir()

    def ssl(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True, timeout=60)

    ssl(
        "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
        "-subj", "/CN=gpp test CA", "-keyout", "ca.key", "-out", "ca.pem",
    )  # fmt: skip
    ssl("genrsa", "-out", "key.pem", "2048")
    ssl("req", "-new", "-key", "key.pem", "-subj", "/CN=127.0.0.1", "-out", "srv.csr")
    (d / "ext.cnf").write_text(
        "subjectAltName=IP:127.0.0.1,DNS:localhost\nbasicConstraints=CA:FALSE\n"
    )
    ssl(
        "x509", "-req", "-in", "srv.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
        "-CAcreateserial", "-days", "1", "-extfile", "ext.cnf", "-out", "cert.pem",
    )  # fmt: skip
    return {"ca": d / "ca.pem", "cert": d / "cert.pem", "key": d / "key.pem"}


def test_learner_and_actor_over_tls_with_credentials(procs, tmp_path):
    from fleet_wire.access import generate

    tls = tmp_path / "tls"
    _tls_files(tls)
    access = generate(tmp_path / "run", RUN)
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    learner = procs.start(
        "learner",
        *("learner", "--run", RUN, "--listen", endpoint, "--no-checkpoint"),
        *("--tls-cert", str(tls / "cert.pem"), "--tls-key", str(tls / "key.pem")),
        *("--credentials", str(access / "learner.json"), "--quiet", "--episodes", "3000"),
        *("--test-episodes", "5"),
    )
    actor = procs.start(
        "actor",
        *("actor", "--run", RUN, "--id", "0", "--connect", endpoint),
        *("--tls-ca", str(tls / "ca.pem"), "--credentials", str(access / "actor.json")),
    )
    assert procs.wait(learner, 120) == 0, procs.log("learner")[-2000:]
    assert procs.wait(actor, 60) == 0, procs.log("actor")[-2000:]
    assert "3,000 episodes done" in procs.log("learner")


def test_console_finds_the_runs_credentials_and_gpp_up_removes_them_at_the_end(tmp_path):
    """With the default run folder (runs/<run> under the working directory) `gpp console`
    needs no --credentials; when the run ends its passwords are deleted."""
    port = free_port()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    log = open(tmp_path / "up.log", "w")
    up = subprocess.Popen(
        [*GPP, "up", "vrp", "--run", RUN, "--port", str(port), "--actors", "1"]
        + ["--remote-actors", "2"]
        + ["--episodes", "100000000", "--no-record", "--no-progress"],
        cwd=tmp_path,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    access = tmp_path / "runs" / RUN / "access"
    try:
        watch = Watch(port, access / "observer.json")
        until(lambda: "learner/0" in watch.latest, 60, "the learner's first stats")
        watch.close()
        assert sorted(p.name for p in access.iterdir()) == sorted(
            ["dictionary.txt", "learner.json", "console.json", "observer.json"]
            + ["actor0.json", "actor1.json", "actor2.json"]  # one local, two remote actors
        )
        assert all(p.stat().st_mode & 0o077 == 0 for p in [access, *access.iterdir()])

        def console_here(*action: str) -> subprocess.CompletedProcess:
            argv = [*GPP, "console", *action, "--connect", f"tcp/127.0.0.1:{port}"]
            return subprocess.run(
                argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60
            )

        r = console_here("status", "--json")
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["version"] is not None
        assert console_here("stop").returncode == 0
        assert up.wait(timeout=60) == 0, (tmp_path / "up.log").read_text()[-2000:]
        assert not access.exists(), "the run's passwords outlived it"
    finally:
        if up.poll() is None:
            up.terminate()
            try:
                up.wait(timeout=15)
            except subprocess.TimeoutExpired:
                up.kill()
                up.wait()
        log.close()


def actor_process(port: int, actor: int) -> tuple[int, Path]:
    """The pid of `gpp up`'s actor ``actor`` and the credentials file it was started with
    (read from its command line: whatever identity the launcher chose is the one a stolen
    file gives)."""
    endpoint = f"tcp/127.0.0.1:{port}"
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            argv = (proc / "cmdline").read_bytes().decode().split("\0")
        except OSError:
            continue
        if "actor" in argv and endpoint in argv and argv[argv.index("--id") + 1] == str(actor):
            return int(proc.name), Path(argv[argv.index("--credentials") + 1])
    pytest.fail(f"no actor {actor} process on {endpoint}")


def valid_batches(actor: int, epoch: int, seqs, shape, *, floor: int = 0) -> list[bytes]:
    """Batches the learner would apply: in range, finite, each finishing episodes."""
    from fleet_wire.protocol import TransitionBatch, encode_transitions
    from gpp.transitions import Transitions

    S, A = shape
    out = []
    for seq in seqs:
        rng = np.random.default_rng(seq)
        n = 32
        b = Transitions(
            episode=np.arange(n),
            step=np.zeros(n, np.int64),
            s=rng.integers(0, S, n),
            a=rng.integers(0, A, n),
            r=np.full(n, -1.0),
            k=np.ones(n, np.int64),
            s2=rng.integers(0, S, n),
            terminated=np.ones(n, bool),
            truncated=np.zeros(n, bool),
            greedy=np.ones(n, bool),
        )
        lengths = np.ones(n, np.int64)
        msg = TransitionBatch(actor, epoch, seq, b, 0, 0, lengths, -lengths.astype(float))
        msg.floor = min(floor, seq)
        out.append(encode_transitions(msg))
    return out


def publish(port: int, creds: Path, items: list[tuple[str, bytes]]) -> None:
    """Put ``items`` (key, payload) from a session logged in with ``creds``."""
    s = zenoh.open(conf_for(port, creds))
    try:
        pubs = {key: s.declare_publisher(key, congestion_control=BLOCK) for key, _ in items}
        time.sleep(1.0)  # let the router learn the learner's subscription first
        for key, payload in items:
            pubs[key].put(payload)
        time.sleep(0.5)
        for p in pubs.values():
            p.undeclare()
    finally:
        s.close()


def test_an_actor_identity_cannot_publish_under_another_actors_id(procs, tmp_path):
    """Issue 10: "forged actor ids with valid data were learned from". With actor 0's
    identity, valid batches on actor 1's key (a new epoch, and a far seq whose floor would
    write off actor 1's stream), actor 1's stats and liveliness token are dropped by the
    router: the learner's table and its counters for actor 1 do not move. The same batches
    from actor 1's identity on its own key are applied."""
    port = free_port()
    folder = tmp_path / "run"
    up = procs.start(
        "up",
        *("up", "vrp", "m=2", "--run", RUN, "--port", str(port)),
        *("--checkpoint-dir", str(folder), "--actors", "2", "--episodes", "100000000"),
        *("--no-record", "--stop-timeout", "10"),
    )
    watch = Watch(port, folder / "access" / "observer.json")
    k = Keys(RUN)
    stopped: list[int] = []
    try:
        watch.wait(
            lambda: (st := watch.learner()) and {"0", "1"} <= set(st["actors"]),
            60,
            "batches from both actors",
        )
        pids, creds = zip(*(actor_process(port, i) for i in (0, 1)), strict=True)
        for pid in pids:  # the table must hold still for "unchanged" to mean it
            os.kill(pid, signal.SIGSTOP)
            stopped.append(pid)

        def settled():
            a = watch.learner()["batches"]
            time.sleep(1.5)
            b = watch.learner()
            return b if b["batches"] == a else None

        before = watch.wait(settled, 30, "the learner to apply what the actors sent")
        reply = next(r for r in watch.session.get(k.policy_latest, timeout=5.0) if r.ok)
        snap0 = decode_snapshot(reply.ok.payload.to_bytes())
        shape = snap0.shape
        one = before["actors"]["1"]
        epoch, seq = int(one["epoch"]), int(one["seq"])
        forged = [(k.transitions(1), p) for p in valid_batches(1, epoch + 1, range(20), shape)]
        far = seq + 100  # its floor would write off seqs seq+1 .. seq+99 as sender_dropped
        forged += [(k.transitions(1), valid_batches(1, epoch, [far], shape, floor=far)[0])]
        marker = {"run": RUN, "forged": True}
        forged += [(k.stats("actor", 1), encode_stats(Stats("actor", 1, 10**6, marker)))]
        publish(port, creds[0], forged)
        s = zenoh.open(conf_for(port, creds[0]))  # a token as actor 1, briefly
        token = s.liveliness().declare_token(k.alive("actor", 1))
        time.sleep(1.0)
        token.undeclare()
        s.close()
        time.sleep(2.0)  # several stats periods: anything that got through shows by now
        after = watch.learner()
        reply = next(r for r in watch.session.get(k.policy_latest, timeout=5.0) if r.ok)
        snap1 = decode_snapshot(reply.ok.payload.to_bytes())
        for field in ("version", "batches", "transitions", "episodes", "updates"):
            assert after[field] == before[field], (field, before[field], after[field])
        assert after["actors"]["1"] == before["actors"]["1"], (before["actors"], after["actors"])
        for field in ("rejected", "sender_dropped", "gaps", "duplicates"):
            assert after[field] == before[field], (field, before[field], after[field])
        assert snap1.version == snap0.version
        for name in ("q", "q_keys", "q_values"):
            a, b = getattr(snap0, name), getattr(snap1, name)
            assert (a is None) == (b is None) and (a is None or np.array_equal(a, b)), name
        assert not watch.latest["actor/1"].values.get("forged"), "forged actor 1 stats arrived"

        # Actor 1's own identity on its own key: the same kind of batch is learned from.
        mine = valid_batches(1, epoch, range(seq + 1, seq + 6), shape)
        own = [(k.transitions(1), p) for p in mine]
        publish(port, creds[1], own)
        got = watch.wait(
            lambda: (st := watch.learner())["actors"]["1"]["batches"] == one["batches"] + 5 and st,
            20,
            "actor 1's own batches to be applied",
        )
        assert got["version"] > before["version"]
        assert got["actors"]["1"]["seq"] == seq + 5
    finally:
        for pid in stopped:
            os.kill(pid, signal.SIGCONT)
        watch.close()
    r = console(port, folder / "access" / "console.json", "stop")
    assert r.returncode == 0, r.stdout + r.stderr
    procs.wait(up, 60)


def test_an_actor_refuses_another_actors_credentials_in_one_line(tmp_path):
    """The router would drop everything it published: it is told at once, not after
    waiting for acknowledgements that cannot come."""
    from fleet_wire.access import generate

    access = generate(tmp_path / "run", RUN, [0, 1])
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    argv = [*GPP, "actor", "--run", RUN, "--id", "1", "--connect", f"tcp/127.0.0.1:{free_port()}"]
    r = subprocess.run(
        argv + ["--credentials", str(access / "actor0.json")],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert r.returncode == 2
    assert "is actor 0's identity, not actor 1's" in one_error_line(r)
    assert "actor1.json" in r.stderr


def test_per_actor_acl_names_only_its_own_keys_and_follows_the_dictionary(tmp_path):
    from fleet_wire.access import acl, actor_identities, dictionary_users, generate, main

    rules = acl("gpp/r", [3], shared_actor=False)
    by_id = {r["id"]: r for r in rules["rules"]}
    own = [by_id[i] for p in rules["policies"] if p["id"] == "actor3" for i in p["rules"]]
    keys = {k for r in own for k in r["key_exprs"]}
    assert keys == {
        "gpp/r/transitions/3",
        "gpp/r/transitions/3/@adv/**",
        "gpp/r/stats/actor/3",
        "gpp/r/alive/actor/3",
    }
    assert all("ingress" in r["flows"] for r in own)
    assert [s["id"] for s in rules["subjects"]] == ["learner", "actor3", "console", "observer"]
    # deploy/'s shared identity may publish under any id; it is there only when asked for.
    shared = {
        k for r in acl("gpp/*")["rules"] if r["id"].startswith("actor-") for k in r["key_exprs"]
    }
    assert "gpp/*/transitions/*" in shared
    access = generate(tmp_path, RUN, [0, 2])
    assert actor_identities(dictionary_users(access / "dictionary.txt")) == ([0, 2], False)
    assert main([str(tmp_path / "d"), "--actor-ids", "0-2,7", "--shared-actor"]) == 0
    users = dictionary_users(tmp_path / "d" / "access" / "dictionary.txt")
    assert actor_identities(users) == ([0, 1, 2, 7], True)
    with pytest.raises(SystemExit):
        main(["--acl", "gpp/*", "--actor-ids", "5-2"])
    # --add: two more actors; every identity already there keeps its password and file.
    d = tmp_path / "d" / "access"
    before = {p.name: p.read_text() for p in d.glob("*.json")}
    assert main([str(tmp_path / "d"), "--actor-ids", "8-9", "--add"]) == 0
    after = {p.name: p.read_text() for p in d.glob("*.json")}
    assert {n: after[n] for n in before} == before
    assert set(after) - set(before) == {"actor8.json", "actor9.json"}
    ids, shared = actor_identities(dictionary_users(d / "dictionary.txt"))
    assert ids == [0, 1, 2, 7, 8, 9] and shared


def test_zenoh_history_passes_the_acl_only_on_the_actors_own_key(tmp_path):
    """A router with the fleet's ACL (opened here, as the learner's embedded one), the
    learner's advanced subscriber joining after two actors published: it gets each
    actor's cached batches as history, and none of those actor 0's identity published on
    actor 1's key (its cache would answer with them)."""
    from fleet_wire.access import apply, generate, load
    from fleet_wire.zsession import advanced_publisher, advanced_subscriber

    access = generate(tmp_path, RUN, [0, 1])
    port = free_port()
    k = Keys(RUN)

    def conf(mode: str, user: str) -> zenoh.Config:
        c = conf_for(port, None)
        c.insert_json5("mode", json.dumps(mode))
        if mode == "router":
            c.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
            c.insert_json5("connect/endpoints", "[]")
        apply(c, load(access / f"{user}.json"), router=mode == "router", prefix=k.prefix)
        return c

    router = zenoh.open(conf("router", "learner"))
    a0, a1, learner = (zenoh.open(conf("client", u)) for u in ("actor0", "actor1", "learner"))
    pubs = [
        advanced_publisher(a0, k.transitions(0), cache=16),
        advanced_publisher(a1, k.transitions(1), cache=16),
        advanced_publisher(a0, k.transitions(1), cache=16),  # actor 0 as actor 1
    ]
    got: list[bytes] = []
    sub = None
    try:
        for i in range(5):
            for who, p in zip((b"a0", b"a1", b"forged"), pubs, strict=True):
                p.put(who + b"-%d" % i)
        time.sleep(0.5)
        sub = advanced_subscriber(
            learner, k.transitions_all, lambda s: got.append(s.payload.to_bytes())
        )
        deadline = time.monotonic() + 10
        while len(got) < 10 and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.0)  # anything more (the forged cache) would have come by now
        assert sorted(got) == sorted(
            [b"a0-%d" % i for i in range(5)] + [b"a1-%d" % i for i in range(5)]
        )
    finally:
        if sub is not None:
            sub.undeclare()
        for p in pubs:
            p.undeclare()
        for s in (a0, a1, learner, router):
            s.close()
