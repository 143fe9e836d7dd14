"""One owner per operator setting: the learner's operator state, read by everyone else.

Real processes on 127.0.0.1. The values differ on every side (the run config's w, the
learner's --autonomy, `gpp run`'s default) so that a copy that is not synchronised shows.
"""

import json
import time

import numpy as np
import pytest
from procs import client_config, free_port, open_when_up

from gpp.config import run_defaults
from gpp.train import load_checkpoint, make_config, train

RUN = run_defaults("vrp")

CONFIG_W, AUTONOMY = 0.2, 0.7  # the run config's w and the learner's --autonomy


def test_learner_autonomy_is_the_w_its_shaper_learns_with(procs, tmp_path):
    """`gpp learner --autonomy 0.7` with shaping=human_sim: the simulated human's reward is
    weighted by 0.7 from the first update, not by the run config's w until a control
    message arrives. A --sync actor makes the table comparable bit for bit with the
    single-process trainer's at w = 0.7."""
    port, run = free_port(), "owner"
    flags = ["--episodes", "1500", "--batch", "64", "--seed", "7", "--autonomy", str(AUTONOMY)]
    learner = procs.start(
        "learner",
        "learner", "--run", run, "--listen", f"tcp/127.0.0.1:{port}",
        "--checkpoint-dir", str(tmp_path / "ck"), "--summary", str(tmp_path / "learner.json"),
        "--quiet", *flags, "--shaping", "human_sim", "--w", str(CONFIG_W), "vrp", "m=2",
    )  # fmt: skip
    actor = procs.start(
        "actor", "actor", "--run", run, "--id", "0", "--connect", f"tcp/127.0.0.1:{port}", "--sync"
    )
    base = {**RUN, "overrides": {**RUN["overrides"], "m": 2}}
    base.update(episodes=1500, batch=64, seed=7, shaping="human_sim")
    expected = train(make_config({**base, "w": AUTONOMY}))
    assert procs.wait(learner, 90) == 0, procs.log("learner")
    assert procs.wait(actor, 20) == 0, procs.log("actor")
    got = load_checkpoint(tmp_path / "ck" / "checkpoint.npz")
    assert got.snapshot.version == expected.snapshot.version
    # The config's w would learn another table: the comparison can tell them apart.
    assert not np.array_equal(
        train(make_config({**base, "w": CONFIG_W})).snapshot.q, expected.snapshot.q
    )
    assert np.array_equal(got.snapshot.q, expected.snapshot.q)
    summary = json.loads((tmp_path / "learner.json").read_text())
    assert summary["operator"]["w"] == AUTONOMY


@pytest.fixture(scope="module")
def checkpoint_22(tmp_path_factory):
    """A small vrp 2x2 table of the same problem as the learner below (`vrp m=2`)."""
    from gpp.train import save_checkpoint

    cfg = make_config(
        {**RUN, "overrides": {**RUN["overrides"], "m": 2}, "episodes": 300, "batch": 64}
    )
    return save_checkpoint(tmp_path_factory.mktemp("ck") / "vrp22.npz", train(cfg))


def test_gpp_run_reads_w_from_the_learner_and_pair_feedback_carries_none(
    procs, tmp_path, checkpoint_22
):
    """`gpp run` joining a fleet blends with the learner's w (not its own default 0.5),
    and the pair feedback it sends carries no w of its own: the learner credits it with
    its w, the only one."""
    import msgpack
    import zenoh

    from fleet_wire.protocol import Keys, decode_stats

    port, run = free_port(), "ownerrun"
    learner = procs.start(
        "learner",
        "learner", "--run", run, "--listen", f"tcp/127.0.0.1:{port}", "--no-checkpoint",
        "--quiet", "--episodes", "100000000", "--autonomy", str(AUTONOMY), "--w", str(CONFIG_W),
        "vrp", "m=2",
    )  # fmt: skip
    log = tmp_path / "run.jsonl"
    script = tmp_path / "commands.txt"
    script.write_text("0 0 none 1\n")  # one command, so one pair feedback
    session = open_when_up(lambda: zenoh.open(client_config(port)), 30, procs.log("learner"))
    keys = Keys(run)
    stats = session.declare_subscriber(keys.stats("learner", 0), zenoh.handlers.RingChannel(1))
    feedback = session.declare_subscriber(keys.human("pair_feedback"))
    try:
        deadline = time.monotonic() + 30
        while stats.try_recv() is None:  # gpp run joins a running fleet
            assert time.monotonic() < deadline, procs.log("learner")
            time.sleep(0.1)
        run_proc = procs.start(
            "run",
            "run", "--checkpoint", str(checkpoint_22), "--run", run, "--episodes", "1",
            "--pace", "0", "--commands", str(script), "--json-log", str(log),
            "--connect", f"tcp/127.0.0.1:{port}",
        )  # fmt: skip
        assert procs.wait(run_proc, 60) == 0, procs.log("run")
        rows = [json.loads(line) for line in log.read_text().splitlines()]
        decisions = [r for r in rows if r["kind"] == "decision"]
        assert decisions and {r["w"] for r in decisions} == {AUTONOMY}, procs.log("run")
        op, deadline = None, time.monotonic() + 10
        while time.monotonic() < deadline:
            sample = stats.try_recv()
            if sample is not None:
                op = decode_stats(sample.payload.to_bytes()).values["operator"]
                if op["accepted"].get("pair_feedback"):
                    break
            time.sleep(0.05)
        assert op is not None and op["accepted"].get("pair_feedback") == 1, op
        assert op["last"]["w"] == AUTONOMY
        sent = []
        while (sample := feedback.try_recv()) is not None:
            sent.append(msgpack.unpackb(sample.payload.to_bytes()))
        assert len(sent) == 1 and "w" not in sent[0], sent
        # --w while the learner runs sets the learner's w (one owner), not a private copy.
        run2 = procs.start(
            "run2",
            "run", "--checkpoint", str(checkpoint_22), "--run", run, "--episodes", "1",
            "--pace", "0", "--w", "0.3", "--json-log", str(tmp_path / "run2.jsonl"),
            "--connect", f"tcp/127.0.0.1:{port}",
        )  # fmt: skip
        assert procs.wait(run2, 60) == 0, procs.log("run2")
        rows = [json.loads(line) for line in (tmp_path / "run2.jsonl").read_text().splitlines()]
        assert {r["w"] for r in rows if r["kind"] == "decision"} == {0.3}
        w, deadline = None, time.monotonic() + 10
        while w != 0.3 and time.monotonic() < deadline:
            sample = stats.try_recv()
            if sample is not None:
                w = decode_stats(sample.payload.to_bytes())["operator"]["w"]
            time.sleep(0.05)
        assert w == 0.3, procs.log("run2")
        assert learner.poll() is None, procs.log("learner")
    finally:
        feedback.undeclare()
        stats.undeclare()
        session.close()


def test_an_actor_that_joins_a_paused_fleet_takes_the_learners_settings(
    procs, tmp_path, checkpoint_22
):
    """Pause and exploration are the learner's too: an actor that starts (or restarts)
    after `pause` and `explore` sends nothing and reports the console's greedy_prob,
    instead of running with its own defaults until the next control message; `gpp run`
    started during the pause holds until resume."""
    import zenoh

    from fleet_wire.protocol import Keys, decode_stats
    from operator_console.client import ConsoleClient

    port, run = free_port(), "latejoin"
    learner = procs.start(
        "learner",
        "learner", "--run", run, "--listen", f"tcp/127.0.0.1:{port}", "--no-checkpoint",
        "--quiet", "--stats-ms", "200", "--episodes", "100000000", "vrp", "m=2",
    )  # fmt: skip
    actor_args = ["--run", run, "--connect", f"tcp/127.0.0.1:{port}", "--stats-ms", "200"]
    procs.start("actor0", "actor", "--id", "0", *actor_args)
    client = open_when_up(lambda: ConsoleClient(client_config(port), run), 30)
    stats = client.session.declare_subscriber(
        Keys(run).stats("actor", 1), zenoh.handlers.FifoChannel(256)
    )
    try:
        deadline = time.monotonic() + 30
        while not (client.learner.get("batches") and client.fleet()["learner"]):
            assert time.monotonic() < deadline, procs.log("actor0")
            time.sleep(0.1)
        assert client.explore(greedy_prob=0.3)["acked"]
        assert client.pause()["acked"]
        procs.start("actor1", "actor", "--id", "1", *actor_args)
        seen = []
        deadline = time.monotonic() + 20
        while len(seen) < 5 and time.monotonic() < deadline:
            sample = stats.try_recv()
            if sample is None:
                time.sleep(0.05)
                continue
            seen.append(decode_stats(sample.payload.to_bytes()))
        assert len(seen) >= 5, procs.log("actor1")
        assert all(s["paused"] for s in seen), [s["paused"] for s in seen]
        assert all(s["sent_batches"] == 0 for s in seen), [s["sent_batches"] for s in seen]
        assert seen[-1]["greedy_prob"] == 0.3, seen[-1].values
        log = tmp_path / "run.jsonl"
        run_proc = procs.start(
            "run",
            "run", "--checkpoint", str(checkpoint_22), "--run", run, "--episodes", "1",
            "--pace", "0", "--json-log", str(log), "--connect", f"tcp/127.0.0.1:{port}",
        )  # fmt: skip
        deadline = time.monotonic() + 20
        while "paused" not in procs.log("run"):
            assert run_proc.poll() is None and time.monotonic() < deadline, procs.log("run")
            time.sleep(0.1)
        time.sleep(1.0)  # it would have run its episode by now (it takes well under 1 s)
        assert '"kind": "decision"' not in log.read_text(), procs.log("run")
        assert client.resume()["acked"]
        assert procs.wait(run_proc, 30) == 0, procs.log("run")
        assert '"kind": "decision"' in log.read_text()
        assert learner.poll() is None
    finally:
        stats.undeclare()
        client.close()


def test_resume_keeps_the_w_in_effect_at_the_checkpoint(procs, tmp_path):
    """--resume without --autonomy continues with the w the run had (saved with the
    shaper), not the run config's: feedback and the shaper agree after a restart too."""
    port, run = free_port(), "resumew"
    common = ["--run", run, "--listen", f"tcp/127.0.0.1:{port}", "--quiet"]
    common += ["--checkpoint-dir", str(tmp_path / "ck"), "--summary", str(tmp_path / "s.json")]
    flags = ["--batch", "64", "--w", str(CONFIG_W), "vrp", "m=2"]
    actor = ["actor", "--run", run, "--id", "0", "--connect", f"tcp/127.0.0.1:{port}"]
    first = procs.start(
        "learner1", "learner", *common, "--episodes", "300", "--autonomy", str(AUTONOMY), *flags
    )
    procs.start("actor1", *actor)
    assert procs.wait(first, 60) == 0, procs.log("learner1")
    saved = load_checkpoint(tmp_path / "ck" / "checkpoint.npz")
    second = procs.start("learner2", "learner", *common, "--resume", "--episodes", "600", *flags)
    procs.start("actor2", *actor)
    assert procs.wait(second, 60) == 0, procs.log("learner2")
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["episodes"] > len(saved.lengths), summary["episodes"]
    assert summary["operator"]["w"] == AUTONOMY, procs.log("learner2")
