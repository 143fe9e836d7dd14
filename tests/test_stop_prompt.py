"""A stopped learner exits promptly at any problem size, with nothing applied lost (issue 10).

Real processes on 127.0.0.1, on the large problem a teammate stopped with Ctrl-C
(vrp-agent n=10 m=30 interrupt=false): there the learner's policy tests are slow (100
episodes of the table alone take about a second, the final report's two lookahead rows
2-3 minutes), and `gpp up` killed the learner 10 s after its SIGTERM. Each test SIGTERMs a
process while it is in the slow part and bounds the time to its exit 0; the final
checkpoint must hold every batch the learner applied.
"""

import os
import signal
import time

import zenoh
from faults import LearnerStats, checkpoint_batches, read_json, until
from procs import client_config, free_port, open_when_up

from gpp.train import load_checkpoint

BIG = ["vrp-agent", "n=10", "m=30", "interrupt=false"]
# SIGTERM to exit 0: the fixed learner took 2.2-3.7 s here at load 3-6 (docs/faults.md,
# "Stopping"), most of it the final policy test's 2 s budget;
# the old one did not finish its final policy test within 60 s.
BOUND_S = 5.0


def _learner(procs, tmp_path, port: int, *extra: str):
    return procs.start(
        "learner",
        "learner", "--run", "stop", "--listen", f"tcp/127.0.0.1:{port}",
        "--checkpoint-dir", str(tmp_path / "ck"), "--stats-ms", "100", "--quiet",
        "--summary", str(tmp_path / "learner.json"), *extra, *BIG,
    )  # fmt: skip


def _stop_within(procs, p, bound: float) -> float:
    """SIGTERM ``p``; the seconds to its exit, which must be 0 and within ``bound``."""
    t0 = time.monotonic()
    os.kill(p.pid, signal.SIGTERM)
    rc = procs.wait(p, 30)
    took = time.monotonic() - t0
    log = procs.log(p.name)[-3000:]
    assert rc == 0, log
    assert took <= bound, f"{p.name} took {took:.1f} s to stop (bound {bound} s):\n{log}"
    return took


def test_sigterm_during_a_long_policy_test_cuts_it_short_and_stops_in_time(procs, tmp_path):
    """5,000 test episodes: the first policy test (greedy baseline, then the table) runs
    for seconds from the loop's start; a SIGTERM in it ends the learner within the bound,
    the test reported as cut short (no figures), the final checkpoint written."""
    port = free_port()
    # 5,000, not 2,000: on a faster machine (2026-12-24) the whole 2,000-episode test was
    # over before the SIGTERM came.
    learner = _learner(procs, tmp_path, port, "--test-episodes", "5000")
    until(lambda: "learner: run 'stop'" in procs.log("learner"), 60, "the learner to start")
    # Into the first policy test (a ~7 s greedy baseline here, idle; twice that with the
    # other core busy), past the learner's set-up before its loop (1 s was not, loaded).
    time.sleep(3.0)
    took = _stop_within(procs, learner, BOUND_S)
    log = procs.log("learner")
    assert "learner: policy test cut short" in log, log[-3000:]  # the periodic one
    assert "final policy test skipped" in log, log[-3000:]
    summary = read_json(tmp_path / "learner.json")
    assert summary["tests_cut_short"] >= 1 and summary["test_gap_to_greedy"] is None, summary
    assert summary["policy_test"] is None, summary["policy_test"]  # cut short, not a result
    # The test ran for seconds in slices, and the loop went on turning (it held the loop
    # for all of them when it ran whole).
    assert summary["loop_gap_max_s"] < 1.0, summary["loop_gap_max_s"]
    assert "policy test, 5000 episodes" not in log
    assert load_checkpoint(tmp_path / "ck" / "checkpoint.npz").snapshot.version == 0
    print(f"\nlearner in a 5,000-episode policy test at 10x30: stopped {took:.2f} s after SIGTERM")


def test_sigterm_at_10x30_with_an_actor_loses_no_applied_batch(procs, tmp_path):
    """An actor with the lookahead policy at 10x30, then the learner, each SIGTERMed while
    working: each exits 0 within the bound; the learner's final checkpoint holds every
    batch it applied and every batch the actor sent; its final test is bounded."""
    port = free_port()
    learner = _learner(procs, tmp_path, port)
    actor = procs.start(
        "actor",
        "actor", "--run", "stop", "--id", "0", "--connect", f"tcp/127.0.0.1:{port}",
        "--batch", "8", "--wait-s", "60", "--summary", str(tmp_path / "actor0.json"),
    )  # fmt: skip
    # A client of the learner's own router reads its stats.
    client = open_when_up(lambda: zenoh.open(client_config(port)), 60)
    try:
        stats = LearnerStats(client, "stop")
        until(lambda: stats.batches() >= 3, 90, "3 applied batches", log=lambda: procs.log("actor"))
        actor_s = _stop_within(procs, actor, BOUND_S)
        time.sleep(0.3)  # the learner applies what the actor flushed
        learner_s = _stop_within(procs, learner, BOUND_S)
        stats.close()
    finally:
        client.close()
    summary = read_json(tmp_path / "learner.json")
    sent = read_json(tmp_path / "actor0.json")
    held = checkpoint_batches(tmp_path)
    assert held == summary["batches"] == sent["sent_batches"], (held, summary, sent)
    assert summary["gaps"] == 0 and sent["all_acked"], (summary, sent)
    log = procs.log("learner")
    assert "final policy test skipped" in log, log[-3000:]
    # Bounded: the table-only rows may finish, the lookahead rows cannot at 10x30.
    assert summary["policy_test"] is None and "final policy test cut short" in log, log[-3000:]
    print(
        f"\n10x30, lookahead actor (batch 8): actor stopped {actor_s:.2f} s after SIGTERM, "
        f"learner {learner_s:.2f} s; {held} batches applied, sent and checkpointed"
    )


def test_ctrl_c_of_gpp_train_at_10x30_saves_what_it_learned(procs, tmp_path):
    """The in-process trainer on the same problem: SIGINT (Ctrl-C) mid-run ends it with
    exit 0 within the bound and a checkpoint of every step it learned (it used to exit
    130 with nothing saved)."""
    out = tmp_path / "run"
    # --no-estimate: the up-front estimate depends on the load (it refused this run at
    # about 100 min on a loaded machine); the test is about stopping, not the budget.
    train = procs.start(
        "train", "train", *BIG, "--batch", "8", "--out", str(out), "--quiet", "--no-estimate"
    )
    until(lambda: "training rollout_pi" in procs.log("train"), 60, "training to start")
    time.sleep(5.0)  # a few lookahead steps in (0.1-0.3 s each at batch 8)
    t0 = time.monotonic()
    os.kill(train.pid, signal.SIGINT)
    rc = procs.wait(train, 30)
    took = time.monotonic() - t0
    log = procs.log("train")
    assert rc == 0 and took <= BOUND_S, (rc, took, log[-3000:])
    assert "stopped (SIGINT)" in log and "final policy test cut short" in log, log[-3000:]
    got = load_checkpoint(out / "checkpoint.npz")
    assert got.snapshot.version > 0 and got.extra["stopped_at"] == len(got.lengths), got.extra
    assert read_json(out / "metrics.json")["policy_test"] is None
    version = got.snapshot.version
    print(f"\ngpp train at 10x30: stopped {took:.2f} s after SIGINT, version {version}")


def test_ctrl_c_of_gpp_up_at_10x30_stops_every_process_without_a_kill(procs, tmp_path):
    """The teammate's command: `gpp up vrp-agent n=10 m=30 interrupt=false --batch 32`
    stopped with SIGTERM once learning is under way. The launcher used to report that the
    learner "did not stop in 10 s" and SIGKILL it (in its final policy test)."""
    port = free_port()
    up = procs.start(
        "up",
        "up", *BIG, "--batch", "32", "--port", str(port), "--run", "big",
        "--checkpoint-dir", str(tmp_path / "ck"), "--summary", str(tmp_path / "learner.json"),
        "--no-record", "--no-progress", "--no-estimate",
    )  # fmt: skip
    until(lambda: procs.log("up").count("joined") >= 2, 90, "both actors to join")
    ck = tmp_path / "ck" / "checkpoint.npz"
    time.sleep(3.0)  # learning under way (a periodic checkpoint may or may not exist)
    t0 = time.monotonic()
    os.kill(up.pid, signal.SIGTERM)
    procs.wait(up, 40)
    took = time.monotonic() - t0
    log = procs.log("up")
    assert "did not stop" not in log and "killing it" not in log, log[-3000:]
    summary = read_json(tmp_path / "learner.json")  # the learner's own end, not a kill
    assert load_checkpoint(ck).extra["service"]["batches"] == summary["batches"], summary
    assert summary["gaps"] == 0
    # Actors first (each up to one step and a 2 s ack wait), then the learner.
    assert took <= 2 * BOUND_S, f"gpp up took {took:.1f} s to stop:\n{log[-3000:]}"
    print(f"\ngpp up at 10x30: every process stopped {took:.2f} s after SIGTERM")
