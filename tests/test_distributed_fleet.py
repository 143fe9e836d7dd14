"""The distributed service as real OS processes over real Zenoh sessions on 127.0.0.1.

Every process gets a free port, multicast scouting off, a deadline, and is stopped by its
pid in a finally block.
"""

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import zenoh
from procs import free_port
from test_cli_defaults import help_defaults

from fleet_wire.adapters import fetch_latest
from fleet_wire.protocol import (
    SCHEMA_VERSION,
    Keys,
    TransitionBatch,
    decode_stats,
    encode_transitions,
)
from gpp.config import run_defaults
from gpp.train import load_checkpoint, make_config, train
from gpp.transitions import Transitions

VRP22 = ["vrp", "m=2"]


def client(port: int) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    deadline = time.monotonic() + 20
    while True:
        try:
            return zenoh.open(conf)
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def learner_args(run: str, port: int, tmp: Path, *extra: str) -> list[str]:
    return [
        "learner",
        "--run",
        run,
        "--listen",
        f"tcp/127.0.0.1:{port}",
        "--checkpoint-dir",
        str(tmp / "ck"),
        "--summary",
        str(tmp / "learner.json"),
        "--quiet",
        *extra,
    ]


def actor_args(run: str, port: int, ident: int, *extra: str) -> list[str]:
    return [
        "actor", "--run", run, "--id", str(ident), "--connect", f"tcp/127.0.0.1:{port}", *extra
    ]  # fmt: skip


def counted_actor_args(run: str, port: int, ident: int, batches: int, tmp: Path, *extra: str):
    """An actor of B = 64 that sends ``batches`` batches, its summary in tmp/actor<id>.json."""
    summary = str(tmp / f"actor{ident}.json")
    return actor_args(
        run, port, ident, "--batch", "64", "--max-batches", str(batches), "--summary", summary,
        *extra,
    )  # fmt: skip


def test_two_actors_learn_vrp_2x2_to_the_greedy_baseline(procs, tmp_path):
    """(b) gpp up: 2 actors + learner reach at least greedy's policy-test score."""
    port = free_port()
    up = procs.start(
        "up",
        "up",
        "--port",
        str(port),
        "--run",
        "b",
        "--episodes",
        "300000",
        "--checkpoint-dir",
        str(tmp_path / "ck"),
        "--summary",
        str(tmp_path / "learner.json"),
        *VRP22,
    )
    assert procs.wait(up, 90) == 0, procs.log("up")[-3000:]
    summary = json.loads((tmp_path / "learner.json").read_text())
    learned = next(r for r in summary["policy_test"] if r["policy"] == "learned")
    assert learned["gap_to_greedy"] <= 0.0, procs.log("up")
    assert summary["episodes"] >= 300_000 and summary["gaps"] == 0
    # Both actors delivered (300,000 episodes leave a loaded machine time to start both).
    assert len(summary["actors"]) == 2, summary["actors"]
    log = procs.log("up")
    assert "vs greedy" in log and "optimal" in log
    # What the fleet ran is what `gpp up --help` shows for every flag not given above.
    ran = load_checkpoint(tmp_path / "ck" / "checkpoint.npz").config
    shown = help_defaults("up", "vrp")
    for name in ("learner", "policy", "alpha", "alpha_d", "batch", "epsilon_max", "seed"):
        assert shown[name] == getattr(ran, name), name


def bad_payloads(keys: Keys) -> list[tuple[str, bytes, str]]:
    """(key, payload, expected reason) for the learner's rejection counters."""
    n = 4
    b = Transitions(
        episode=np.arange(n),
        step=np.zeros(n),
        s=np.zeros(n),
        a=np.zeros(n),
        r=np.zeros(n),
        k=np.ones(n),
        s2=np.zeros(n),
        terminated=np.zeros(n, bool),
        truncated=np.zeros(n, bool),
        greedy=np.zeros(n, bool),
    )

    def msg(batch, actor=99):
        return encode_transitions(
            TransitionBatch(actor, 0, 0, batch, 0, 0, np.zeros(0, np.int64), np.zeros(0))
        )

    nan = b.take(np.arange(n))
    nan.r[1] = np.nan
    far = b.take(np.arange(n))
    far.s2[0] = 10**9
    good = msg(b)
    wrong_schema = good.replace(b"schema" + bytes([SCHEMA_VERSION]), b"schema\x09")
    return [
        (keys.transitions(99), good[:-7], "undecodable"),
        (keys.transitions(99), wrong_schema, "schema"),
        (keys.transitions(99), msg(nan), "nonfinite"),
        (keys.transitions(99), msg(far), "state_range"),
        (keys.transitions(98), msg(b, actor=99), "key_mismatch"),
    ]


def test_controlled_run_applies_every_sent_transition_once(procs, tmp_path):
    """(e) counts equal, no duplicates, no gaps; (c) a late joiner's snapshot in < 1 s;
    (a) bad messages are rejected and counted by reason while the learner keeps going."""
    port, run = free_port(), "e"
    keys = Keys(run)
    learner = procs.start(
        "learner", *learner_args(run, port, tmp_path, "--episodes", "100000000", *VRP22)
    )
    session = client(port)
    try:
        # Wait for the learner to answer, then feed it garbage before any actor exists.
        deadline = time.monotonic() + 20
        while fetch_latest(session, keys, timeout=0.5) is None:
            assert time.monotonic() < deadline and learner.poll() is None
        expected = {}
        for key, payload, why in bad_payloads(keys):
            session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            expected[why] = expected.get(why, 0) + 1
        actors = [
            procs.start(f"actor{i}", *counted_actor_args(run, port, i, 40 + 10 * i, tmp_path))
            for i in range(2)
        ]
        # (c) while they run: a late joiner's query returns the current snapshot at once.
        stats = session.declare_subscriber(keys.stats("learner", 0), zenoh.handlers.RingChannel(1))
        version = 0
        deadline = time.monotonic() + 30
        while version < 5:
            assert time.monotonic() < deadline, procs.log("learner")
            sample = stats.recv()
            version = decode_stats(sample.payload.to_bytes())["version"]
        t0 = time.perf_counter()
        snap = fetch_latest(session, keys, timeout=1.0)
        elapsed = time.perf_counter() - t0
        assert snap is not None and elapsed < 1.0
        assert snap.version >= version and snap.config["problem"] == "vrp"
        stats.undeclare()
        for a in actors:
            assert procs.wait(a, 60) == 0, procs.log(a.name)
    finally:
        session.close()
    os.kill(learner.pid, signal.SIGTERM)
    assert procs.wait(learner, 30) == 0, procs.log("learner")
    summary = json.loads((tmp_path / "learner.json").read_text())
    assert summary["duplicates"] == 0 and summary["gaps"] == 0
    assert summary["rejected"] == expected
    for i in range(2):
        sent = json.loads((tmp_path / f"actor{i}.json").read_text())
        got = summary["actors"][str(i)]
        assert sent["sent_batches"] == 40 + 10 * i and sent["all_acked"]
        assert got["transitions"] == sent["sent_transitions"]
        assert got["batches"] == sent["sent_batches"] and got["duplicates"] == 0
    assert summary["transitions"] == sum(a["transitions"] for a in summary["actors"].values())
    assert "99" not in summary["actors"]  # nothing of the bad sender was applied


def test_sync_actor_reproduces_the_single_process_trainer(procs, tmp_path):
    """(f) one --sync actor: the learner's Q-table equals gpp.train.train's, bit for bit."""
    port, run = free_port(), "f"
    flags = ["--episodes", "3000", "--batch", "64", "--seed", "7"]
    learner = procs.start("learner", *learner_args(run, port, tmp_path, *flags, *VRP22))
    actor = procs.start("actor0", *actor_args(run, port, 0), "--sync")
    tuned = run_defaults("vrp")
    cfg = make_config(
        {
            **tuned,
            "overrides": {**tuned["overrides"], "m": 2},
            "episodes": 3000,
            "batch": 64,
            "seed": 7,
        }
    )
    expected = train(cfg)
    assert procs.wait(learner, 60) == 0, procs.log("learner")
    assert procs.wait(actor, 20) == 0, procs.log("actor0")
    got = load_checkpoint(tmp_path / "ck" / "checkpoint.npz")
    assert got.snapshot.version == expected.snapshot.version
    assert np.array_equal(got.snapshot.q, expected.snapshot.q)
    assert np.array_equal(got.lengths[: len(expected.lengths)], expected.lengths)


def test_resume_continues_from_the_saved_version(procs, tmp_path):
    """(g) a second learner with --resume starts at the checkpoint's version."""
    port, run = free_port(), "g"
    flags = ["--batch", "64", *VRP22]
    first = procs.start(
        "learner1", *learner_args(run, port, tmp_path, "--episodes", "2000", *flags)
    )
    a = procs.start("actor1", *actor_args(run, port, 0))
    assert procs.wait(first, 60) == 0, procs.log("learner1")
    procs.wait(a, 20)
    saved = load_checkpoint(tmp_path / "ck" / "checkpoint.npz")
    v1, e1 = saved.snapshot.version, len(saved.lengths)
    assert v1 > 0 and e1 >= 2000
    port = free_port()
    second = procs.start(
        "learner2",
        *learner_args(run, port, tmp_path, "--resume", "--episodes", "4000", *flags),
    )
    b = procs.start("actor2", *actor_args(run, port, 0), "--summary", str(tmp_path / "a2.json"))
    assert procs.wait(second, 60) == 0, procs.log("learner2")
    procs.wait(b, 20)
    assert f"resuming {tmp_path / 'ck' / 'checkpoint.npz'} at version {v1:,}" in procs.log(
        "learner2"
    )
    resumed = load_checkpoint(tmp_path / "ck" / "checkpoint.npz")
    assert resumed.snapshot.version > v1 and len(resumed.lengths) >= 4000
    assert np.array_equal(resumed.lengths[:e1], saved.lengths)
    assert json.loads((tmp_path / "a2.json").read_text())["epoch"] == 1  # a new incarnation


def test_sigkilled_actor_is_restarted_and_the_learner_keeps_running(procs, tmp_path):
    """(d) SIGKILL one actor of `gpp up`: the launcher restarts it, the learner runs on."""
    port = free_port()
    up = procs.start(
        "up",
        "up",
        "--port",
        str(port),
        "--run",
        "d",
        "--episodes",
        "100000000",
        "--checkpoint-dir",
        str(tmp_path / "ck"),
        "--stop-timeout",
        "10",
        *VRP22,
    )

    def wait_for(text: str, timeout: float, count: int = 1) -> str:
        deadline = time.monotonic() + timeout
        while procs.log("up").count(text) < count:
            assert time.monotonic() < deadline, f"no {text!r} in:\n{procs.log('up')[-3000:]}"
            assert up.poll() is None, procs.log("up")
            time.sleep(0.05)
        return procs.log("up")

    log = wait_for("learner: actor 0 joined", 30)
    line = next(x for x in log.splitlines() if x.startswith("gpp up: started actor 0 (pid"))
    pid = int(line.rsplit("pid ", 1)[1].rstrip(")"))
    wait_for("gpp up: episode", 30)
    os.kill(pid, signal.SIGKILL)
    log = wait_for("started actor 0 (pid", 20, count=2)
    assert "actor 0 killed by SIGKILL; restarting in" in log
    wait_for("learner: actor 0 joined", 30, count=2)
    assert "learner finished" not in procs.log("up") and "learner failed" not in procs.log("up")
    ticks = procs.log("up").count("gpp up: episode")
    wait_for("gpp up: episode", 20, count=ticks + 1)  # progress continues after the restart
    os.kill(up.pid, signal.SIGTERM)
    assert procs.wait(up, 40) == 130
    log = procs.log("up")
    assert "stopping the fleet" in log and "learner: stopped (SIGTERM)" in log


def test_in_flight_window_waits_for_acks_instead_of_outrunning_the_learner(procs, tmp_path):
    """An actor never has more than --max-inflight batches sent and unapplied: with acks
    every 0.2 s (the learner broadcasts on time only) it waits for them, still adopting
    snapshots, and loses nothing; with the window off it never waits."""
    port, run = free_port(), "window"
    slow_acks = ["--snapshot-every", "1000000", "--snapshot-ms", "200"]
    learner = procs.start(
        "learner",
        *learner_args(run, port, tmp_path, "--episodes", "100000000", *slow_acks, *VRP22),
    )
    windows = {0: "2", 1: "0"}
    actors = [
        procs.start(
            f"actor{i}", *counted_actor_args(run, port, i, 12, tmp_path, "--max-inflight", w)
        )
        for i, w in windows.items()
    ]
    for a in actors:
        assert procs.wait(a, 60) == 0, procs.log(a.name)
    os.kill(learner.pid, signal.SIGTERM)
    assert procs.wait(learner, 30) == 0, procs.log("learner")
    summary = json.loads((tmp_path / "learner.json").read_text())
    assert summary["duplicates"] == 0 and summary["gaps"] == 0
    got = {i: json.loads((tmp_path / f"actor{i}.json").read_text()) for i in windows}
    for i, s in got.items():
        assert s["sent_batches"] == 12 and s["all_acked"], s
        assert summary["actors"][str(i)]["batches"] == 12
        assert s["max_inflight"] == int(windows[i])
    windowed, free = got[0], got[1]
    # 12 batches in windows of 2 with acks every 0.2 s: the actor waited, within the bound.
    # An ack stalled past ACK_STALL_S (a learner descheduled that long) opens the window
    # for one step at a time, each counted: at most one batch beyond it per such step.
    assert windowed["window_waits"] > 0 and windowed["window_wait_s"] > 0.2
    assert windowed["inflight_max"] <= 2 + windowed["window_stalled"], windowed
    assert windowed["adopted"] >= 2  # snapshots still adopted while it waited
    assert free["window_waits"] == 0 and free["inflight_max"] > 2, free
