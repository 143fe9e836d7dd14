"""Exactly-once through repeated learner crashes, with real processes.

A standalone router runs in this test process (so actors outlive the learner), the learner
and two actors are OS processes on 127.0.0.1. The learner checkpoints every second and is
SIGKILLed 10 times at seeded random moments, each time restarted with --resume: what it
applied after its last checkpoint dies with it, and must come back from the actors'
unacknowledged buffers. The actors' Zenoh caches are kept tiny (16 batches), so that the
re-send, not Zenoh's history, has to do the work.
"""

import os
import random
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from faults import (  # noqa: E402
    LearnerStats,
    actor_args,
    checkpoint_batches,
    exactly_once,
    learner_args,
    read_json,
    router,
    settle,
    stop_fleet,
    until,
)
from procs import free_port  # noqa: E402

RUN = "kill10"
KILLS = 10
SEED = 20261215


def test_ten_learner_sigkills_with_resume_apply_every_batch_exactly_once(procs, tmp_path):
    t0 = time.monotonic()
    rng = random.Random(SEED)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    rt = router(port)
    stats = LearnerStats(rt, RUN)
    lost_with_crash = []  # batches applied by each killed learner after its last checkpoint
    try:
        learner = procs.start("learner0", *learner_args(RUN, tmp_path, connect=endpoint))
        # 256 episodes a step, not the run's 64: since the compiled kernels the actors
        # out-send a learner at 64 (thousands of batches re-sent after each crash, 64 s in
        # all against 34 s before them); the larger messages keep each catch-up short.
        actors = [
            procs.start(
                f"actor{i}",
                *actor_args(RUN, i, endpoint, tmp_path, "--cache", "16", "--batch", "256"),
            )
            for i in range(2)
        ]
        for k in range(KILLS):
            name = f"learner{k}"
            # This incarnation is learning (past what it resumed from), then a random moment.
            start = stats.batches() if k else 0
            until(
                lambda start=start: stats.batches() > start + 20,
                60,
                f"{name} to apply batches",
                log=lambda name=name: procs.log(name),
            )
            time.sleep(rng.uniform(0.2, 2.5))
            os.kill(learner.pid, signal.SIGKILL)
            learner.wait(timeout=10)
            time.sleep(0.3)  # the last stats in flight
            applied = stats.batches()
            held = checkpoint_batches(tmp_path) or 0
            lost_with_crash.append(applied - held)
            learner = procs.start(
                f"learner{k + 1}",
                *learner_args(RUN, tmp_path, connect=endpoint, extra=["--resume"]),
                "--summary",
                str(tmp_path / "learner.json"),
            )
        # The last incarnation catches up and learns on; then a clean end.
        until(
            lambda: stats.batches() > applied + 50,
            60,
            "the last learner to learn past the crashes",
            log=lambda: procs.log(f"learner{KILLS}"),
        )
        settle(stats)
        stop_fleet(procs, actors, learner)  # actors flush, wait for the ack, exit 0
    finally:
        procs.stop_all()
        stats.close()
        rt.close()
    got = read_json(tmp_path / "learner.json")
    sent = [read_json(tmp_path / f"actor{i}.json") for i in range(2)]
    assert exactly_once(got, sent) == [], (got["actors"], sent)
    for s in sent:
        assert s["dropped_unacked"] == 0, s  # (its last acks may come after its exit)
        assert s["rejoins"] >= KILLS, s  # found every restarted learner
    assert got["sender_dropped"] == 0 and got["gaps"] == 0
    # Batches did die with the crashes and were applied again (the point of the test).
    assert sum(lost_with_crash) > 0, lost_with_crash
    assert sum(s["resent"] for s in sent) > 0
    print(
        f"\n{KILLS} learner SIGKILLs: applied after the last checkpoint and lost with the "
        f"crash {lost_with_crash} (total {sum(lost_with_crash)}); sent "
        f"{[s['sent_batches'] for s in sent]}, applied "
        f"{[got['actors'][str(s['actor'])]['batches'] for s in sent]}, re-sent "
        f"{[s['resent'] for s in sent]}, duplicates recognised {got['duplicates']}, "
        f"zenoh_missed {got['zenoh_missed']}; {time.monotonic() - t0:.0f} s"
    )


def test_a_full_unacknowledged_buffer_is_counted_and_written_off_not_a_gap(procs, tmp_path):
    """Actors that may keep only ~50 kB (a dozen batches) cannot cover a checkpoint period:
    after each learner crash what they dropped is gone. Nothing is silent: the actors count
    their drops, announce them (floor), and the learner writes them off as sender_dropped;
    applied + written off == sent, no gaps, never more written off than dropped."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    rt = router(port)
    stats = LearnerStats(rt, RUN)
    small = ("--cache", "16", "--unacked-mb", "0.05")
    try:
        learner = procs.start("learner0", *learner_args(RUN, tmp_path, connect=endpoint))
        actors = [
            procs.start(f"actor{i}", *actor_args(RUN, i, endpoint, tmp_path, *small))
            for i in range(2)
        ]
        for k in range(3):
            start = stats.batches() if k else 0
            until(lambda start=start: stats.batches() > start + 20, 60, "learning")
            time.sleep(1.5)
            os.kill(learner.pid, signal.SIGKILL)
            learner.wait(timeout=10)
            learner = procs.start(
                f"learner{k + 1}",
                *learner_args(RUN, tmp_path, connect=endpoint, extra=["--resume"]),
                "--summary",
                str(tmp_path / "learner.json"),
            )
        start = stats.batches()
        until(lambda: stats.batches() > start + 50, 60, "the last learner to learn")
        settle(stats)
        stop_fleet(procs, actors, learner)
    finally:
        procs.stop_all()
        stats.close()
        rt.close()
    got = read_json(tmp_path / "learner.json")
    sent = [read_json(tmp_path / f"actor{i}.json") for i in range(2)]
    assert exactly_once(got, sent) == [], (got["actors"], sent)
    assert got["gaps"] == 0
    assert sum(s["dropped_unacked"] for s in sent) > 0  # the buffer did overflow
    assert "unacknowledged buffer full" in procs.log("actor0") + procs.log("actor1")
    print(
        f"\n50 kB buffers, 3 learner SIGKILLs: sent {[s['sent_batches'] for s in sent]}, "
        f"dropped from the buffer {[s['dropped_unacked'] for s in sent]}, applied "
        f"{[got['actors'][str(s['actor'])]['batches'] for s in sent]}, written off by the "
        f"learner {[got['actors'][str(s['actor'])]['sender_dropped'] for s in sent]}, gaps "
        f"{got['gaps']}"
    )
