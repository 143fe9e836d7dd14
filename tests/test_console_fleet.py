"""The operator console against a real learner and real actors (processes, Zenoh on 127.0.0.1).

One fleet (a learner with its router, two actors) serves the module; every process has a
free port, multicast scouting off, a deadline, and is stopped by its pid in a finally.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh
from procs import GPP, ROOT, Procs, free_port

from fleet_wire.adapters import fetch_latest
from fleet_wire.protocol import (
    SCHEMA_VERSION,
    Advice,
    Autonomy,
    Feedback,
    Keys,
    PairFeedback,
    Pause,
    decode_transitions,
    encode_advice,
    encode_control,
    encode_feedback,
    encode_pair_feedback,
)
from fleet_wire.snapshots import SnapshotAssembler
from operator_console.client import ConsoleClient

RUN = "console"


def zconf(port: int) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def wait_for(pred, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.05)
    pytest.fail(f"timed out after {timeout} s waiting for {what}")


class Fleet(Procs):
    """The module's processes (see tests/procs.py) plus how to reach them."""

    def __init__(self, tmp: Path):
        super().__init__(tmp)
        self.port = free_port()
        self.env = {**os.environ, "PYTHONPATH": str(ROOT)}

    @property
    def connect(self) -> list[str]:
        return ["--run", RUN, "--connect", f"tcp/127.0.0.1:{self.port}"]

    def console(self, *args: str, timeout: float = 20) -> subprocess.CompletedProcess:
        return subprocess.run(
            [*GPP, "console", *args],
            capture_output=True,
            text=True,
            env=self.env,
            timeout=timeout,
        )


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    f = Fleet(tmp_path_factory.mktemp("console"))
    try:
        f.start(
            "learner",
            "learner",
            "--run",
            RUN,
            "--listen",
            f"tcp/127.0.0.1:{f.port}",
            "--no-checkpoint",
            "--quiet",
            "--stats-ms",
            "200",
            "--episodes",
            "100000000",
            "vrp",
            "m=2",
        )
        for ident in (0, 1):
            f.start(
                f"actor{ident}",
                "actor",
                "--run",
                RUN,
                "--id",
                str(ident),
                "--connect",
                f"tcp/127.0.0.1:{f.port}",
                "--stats-ms",
                "100",
            )
        f.client = None
        yield f
    finally:
        if getattr(f, "client", None) is not None:
            f.client.close()
        f.stop_all()


@pytest.fixture(scope="module")
def client(fleet):
    deadline = time.monotonic() + 20
    while True:
        try:
            # A generous ack timeout: a loaded CI machine can take seconds per round trip.
            c = ConsoleClient(zconf(fleet.port), RUN, sender="test-console", ack_timeout=20.0)
            break
        except Exception:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)
    fleet.client = c
    wait_for(lambda: c.fleet()["actor"] == [0, 1], 30, "two live actors")
    wait_for(lambda: (c.learner.get("actors") or {}).keys() >= {"0", "1"}, 30, "batches")
    return c


def operator_counts(c: ConsoleClient) -> tuple[dict, dict]:
    c.poll()
    time.sleep(0.5)  # at least two stats periods: anything in flight has arrived
    op = c.learner["operator"]
    return dict(op["accepted"]), dict(op["rejected"])


# -- (c) bad input --------------------------------------------------------------------------------
BAD_CLI = [
    (["reward", "--actor", "0", "nan"], "not a finite number"),
    (["reward", "--actor", "0", "inf"], "not a finite number"),
    (["reward", "--actor", "0", "11"], "outside the bound"),
    (["reward", "--actor", "0", "abc"], "not a number"),
    (["reward", "--actor", "99", "1"], "unknown actor 99"),
    (["autonomy", "1.5"], "must be in [0, 1]"),
    (["autonomy", "-0.1"], "must be in [0, 1]"),
    (["explore", "--greedy-prob", "2"], "must be in [0, 1]"),
    (["advise", "--states", "1", "2", "--values", "1"], "as many values"),
]


def test_bad_console_input_is_one_line_exit_2_and_nothing_sent(fleet, client):
    before = operator_counts(client)
    for args, text in BAD_CLI:
        r = fleet.console(*args, *fleet.connect)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        assert r.stdout == "" and len(r.stderr.strip().splitlines()) == 1, (args, r.stderr)
        assert text in r.stderr, (args, r.stderr)
    # A console with no router behind its endpoint.
    r = fleet.console("reward", "--actor", "0", "1", "--connect", f"tcp/127.0.0.1:{free_port()}")
    assert r.returncode == 2 and "cannot reach its router" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert operator_counts(client) == before  # the learner saw none of it


def _raw(kind: str, **fields) -> bytes:
    return msgpack.packb(
        {"schema": SCHEMA_VERSION, "kind": kind, "seq": 0, "sender": "raw", **fields},
        use_bin_type=True,
    )


def test_learner_rejects_hand_crafted_bad_messages_with_counted_reasons(fleet, client):
    keys = Keys(RUN)
    fb, pot, ctl = keys.human("feedback"), keys.human("potential"), keys.control("autonomy")
    good = {"actor": 0, "window": 1, "decay": 1.0, "seconds": None}
    bad = [
        (fb, _raw("feedback", **{**good, "value": math.nan}), "nonfinite"),
        (fb, _raw("feedback", **{**good, "value": 1e9}), "out_of_bounds"),
        (fb, _raw("feedback", **{**good, "value": 1.0, "actor": 77}), "unknown_actor"),
        (fb, _raw("feedback", **{**good, "value": 1.0, "window": 0}), "bad_window"),
        (fb, b"\xc1not msgpack", "undecodable"),
        (fb, _raw("feedback", **{**good, "value": 1.0, "sender": "a/b"}), "sender"),
        (fb, encode_feedback(Feedback(0, 1.0, sender="raw"))[:-3], "undecodable"),
        (ctl, encode_control(Autonomy(0, "raw", w=2.0)), "bad_weight"),
        (ctl, encode_control(Autonomy(0, "raw", w=math.nan)), "nonfinite"),
        (ctl, encode_control(Pause(0, "raw")), "key_mismatch"),
        (
            pot,
            encode_advice(Advice(states=np.array([10**7]), values=np.array([1.0]), sender="raw")),
            "unknown_state",
        ),
        (pot, encode_advice(Advice(feature={"name": "bogus", "scale": 1.0})), "unknown_feature"),
        (
            pot,
            encode_advice(Advice(feature={"name": "near", "agent": 5, "task": 0, "scale": 1.0})),
            "unknown_feature",
        ),
        (keys.human_all.replace("**", "other"), _raw("other"), "kind"),
    ]
    accepted0, rejected0 = operator_counts(client)
    for key, payload, _ in bad:
        client.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
    expected = dict(rejected0)
    for _, _, reason in bad:
        expected[reason] = expected.get(reason, 0) + 1
    wait_for(lambda: client.learner["operator"]["rejected"] == expected, 10, "rejections")
    accepted, rejected = operator_counts(client)
    assert rejected == expected and accepted == accepted0
    assert fleet.procs[0].poll() is None  # the learner is alive


def table(c: ConsoleClient) -> np.ndarray:
    """The learner's current Q, from its queryable (keyframe plus delta, assembled)."""
    return SnapshotAssembler().apply(fetch_latest(c.session, Keys(RUN)))


# -- (a) the credited Q values move by exactly alpha_h * w * value * decay**i --------------------
def test_human_reward_moves_q_of_credited_pairs_by_the_exact_amount(fleet, client):
    keys, K, value, decay = Keys(RUN), 6, 2.0, 0.5
    watch = client.session.declare_subscriber(keys.transitions(1), zenoh.handlers.RingChannel(4))
    try:
        # A batch must reach the watcher before the pause: one sent just before it
        # subscribed would leave it with nothing to credit (a race seen on a48c670).
        first = wait_for(watch.try_recv, 15, "a batch from actor 1")
        client.pause()

        def settled():
            st = client.learner
            actors = [client.stats.get(f"actor/{i}", {}) for i in (0, 1)]
            sent = sum(a.get("sent_transitions", -1) for a in actors)
            return all(a.get("paused") for a in actors) and st.get("transitions") == sent

        wait_for(settled, 15, "a paused fleet whose transitions are all applied")
        last = first
        while (sample := watch.try_recv()) is not None:
            last = sample
        problem_shape = fetch_latest(client.session, keys).shape
        batch = decode_transitions(last.payload.to_bytes(), *problem_shape).batch
        s, a = batch.s[::-1][:K], batch.a[::-1][:K]  # newest first
        alpha_h = client.learner["operator"]["alpha_h"]

        for w in (0.5, 0.0):
            q0 = table(client)
            assert client.autonomy(w)["acked"]
            rec = client.reward(1, value, K, decay=decay)
            assert rec["acked"], "learner did not acknowledge the reward"
            q1 = table(client)
            expected = q0.copy()
            np.add.at(expected, (s, a), alpha_h * w * value * decay ** np.arange(K))
            assert np.array_equal(q1, expected), (
                w,
                np.argwhere(q1 != expected),
                list(zip(s, a, strict=True)),
            )
            changed = q1 != q0
            if w == 0.0:
                assert not changed.any()  # w = 0 changes nothing
            else:
                assert changed.any() and (q1[changed] > q0[changed]).all()  # positive reward up
                credited = {(int(x), int(y)) for x, y in zip(s, a, strict=True)}
                assert {(int(x), int(y)) for x, y in np.argwhere(changed)} <= credited
        assert client.learner["operator"]["last"]["credited"] == K
    finally:
        watch.undeclare()
        client.resume()
    n = client.learner["transitions"]
    wait_for(lambda: client.learner["transitions"] > n, 10, "the fleet to resume")


def test_explore_and_policy_test_reach_actors_and_stats(fleet, client):
    assert client.explore(greedy_prob=0.7, eta=0.25)["acked"]

    def reported():
        client.poll()
        got = [client.stats.get(f"actor/{i}", {}) for i in (0, 1)]
        return all(g.get("greedy_prob") == 0.7 and g.get("eta") == 0.25 for g in got)

    wait_for(reported, 5, "actors to report greedy_prob 0.7, eta 0.25")
    rec = client.policy_test()
    assert rec["acked"] and rec["result"] is not None, rec
    test = client.status()["policy_test"]
    assert test["sender"] == client.sender and test["gap_to_greedy"] is not None
    assert test == rec["result"]
    # The command: acknowledged at once, the result (run in slices by the learner's loop)
    # printed when it comes.
    out = fleet.console("test", *fleet.connect, timeout=90)
    assert out.returncode == 0, out.stderr
    printed = json.loads(out.stdout.strip().splitlines()[-1])
    assert printed["gap_to_greedy"] is not None and printed["episodes"] > 0, printed


# -- (b) the interactive console in a real pseudo-terminal ---------------------------------------
def test_interactive_console_keys_reach_the_learner(fleet, client):
    import fcntl
    import pty
    import select
    import struct
    import termios

    accepted0, _ = operator_counts(client)
    sum0 = client.learner["operator"]["reward_sum"]
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 160, 0, 0))
    env = {**fleet.env, "TERM": "xterm", "LINES": "40", "COLUMNS": "160"}
    p = subprocess.Popen(
        [*GPP, "console", *fleet.connect, "--watch", "1"],
        stdin=slave,
        stdout=slave,
        stderr=slave,
        env=env,
        close_fds=True,
    )
    os.close(slave)
    screen = bytearray()

    def read_until(text: bytes, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while text not in screen:
            if time.monotonic() > deadline:
                pytest.fail(f"screen never showed {text!r}:\n{screen[-2000:]!r}")
            r, _, _ = select.select([master], [], [], 0.1)
            if r:
                try:
                    screen.extend(os.read(master, 65536))
                except OSError:
                    break

    def keys(text: str, then: bytes) -> None:
        del screen[:]
        os.write(master, text.encode())
        read_until(then, 10)

    try:
        read_until(b"actor 1:", 20)  # the fleet is on screen
        keys("0.25w", b"autonomy w -> 0.25 sent")
        keys("p", b"pause sent")
        keys("3+", b"reward +3 to actor 1")
        keys("2-", b"reward -2 to actor 1")
        keys("99+", b"outside the bound")  # an error on the message line, no crash
        keys("E", b"greedy_prob (epsilon) -> ")
        keys("t", b"policy test requested")
        keys("r", b"resume sent")
        os.write(master, b"q")
        assert p.wait(timeout=10) == 0
    finally:
        if p.poll() is None:
            os.kill(p.pid, signal.SIGKILL)
            p.wait()
        os.close(master)

    def arrived():
        op = client.learner["operator"]
        return op["accepted"].get("resume", 0) > accepted0.get("resume", 0) and op

    op = wait_for(arrived, 10, "the console's commands at the learner")
    gained = {k: v - accepted0.get(k, 0) for k, v in op["accepted"].items()}
    assert gained == {
        "autonomy": 1,
        "pause": 1,
        "feedback": 2,
        "explore": 1,
        "policy_test": 1,
        "resume": 1,
    }
    assert op["w"] == 0.25 and op["reward_sum"] == sum0 + 3 - 2


def test_commanded_pair_feedback_moves_exactly_that_q_value(fleet, client):
    """`gpp run` credits each operator command to its (s, a) on human/pair_feedback."""

    keys, value = Keys(RUN), 1.5
    client.pause()
    try:
        assert client.autonomy(0.5)["acked"]
        shape = fetch_latest(client.session, keys).shape
        s, a = 7 % shape[0], 3 % shape[1]
        accepted0, rejected0 = operator_counts(client)
        q0 = table(client)
        payload = encode_pair_feedback(PairFeedback(s, a, value, 0, "run-test", 0, 1))
        client.session.put(
            keys.human("pair_feedback"), payload, congestion_control=zenoh.CongestionControl.BLOCK
        )
        want = accepted0.get("pair_feedback", 0) + 1
        wait_for(
            lambda: client.learner["operator"]["accepted"].get("pair_feedback", 0) == want,
            10,
            "pair feedback applied",
        )
        q1 = table(client)
        alpha_h = client.learner["operator"]["alpha_h"]
        expected = q0.copy()
        expected[s, a] += alpha_h * 0.5 * value
        assert np.array_equal(q1, expected)
        # Out of the table: rejected and counted, Q untouched.
        bad = encode_pair_feedback(PairFeedback(shape[0] + 5, a, value, 1, "run-test", 0, 1))
        client.session.put(
            keys.human("pair_feedback"), bad, congestion_control=zenoh.CongestionControl.BLOCK
        )
        want_rej = rejected0.get("unknown_state", 0) + 1
        wait_for(
            lambda: client.learner["operator"]["rejected"].get("unknown_state", 0) == want_rej,
            10,
            "bad pair feedback rejected",
        )
        assert np.array_equal(table(client), q1)
    finally:
        client.resume()
