"""A resumed learner's totals continue where its checkpoint left them (issue 10, durable
state), with real processes: a standalone router in the test process, a learner that
checkpoints every second, one actor that sends 30 batches and exits, and from the
router's own session a rejected batch, accepted and rejected operator feedback and one
liveliness token beyond the learner's cap. Once the
checkpoint holds all of it, the learner is SIGKILLed and restarted with --resume: every
counter its stats and summary report as a whole-run figure (per-actor deliveries,
rejects by reason, guarded writes, Zenoh misses, caps, batches after the end, operator
input accepted, rejected and credited) reads the same as before the crash, not 0.
"""

import os
import signal
import sys
import time
from pathlib import Path

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from faults import (  # noqa: E402
    LearnerStats,
    actor_args,
    checkpoint_batches,
    learner_args,
    router,
    until,
)
from procs import free_port  # noqa: E402

from fleet_wire.protocol import Feedback, Keys, encode_feedback  # noqa: E402

RUN = "counters"
BLOCK = zenoh.CongestionControl.BLOCK
# What a learner reports for the whole run; rates, snapshot and checkpoint counts, live
# actors and the policy test belong to one process and restart with it.
TOTALS = (
    "version",
    "episodes",
    "transitions",
    "batches",
    "updates",
    "actors",
    "sender_dropped",
    "rejected",
    "guarded",
    "duplicates",
    "gaps",
    "zenoh_missed",
    "after_end",
    "capped",
)
OPERATOR_TOTALS = ("accepted", "rejected", "credited", "reward_sum")


def test_a_resumed_learner_continues_every_total(procs, tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    rt = router(port)
    stats = LearnerStats(rt, RUN)
    k = Keys(RUN)
    try:
        learner = procs.start("learner0", *learner_args(RUN, tmp_path, connect=endpoint))
        actor = procs.start(
            "actor0", *actor_args(RUN, 0, endpoint, tmp_path, "--max-batches", "30")
        )
        assert procs.wait(actor, 90) == 0, procs.log("actor0")[-3000:]
        until(
            lambda: stats.batches() == 30,
            30,
            "30 batches applied",
            log=lambda: procs.log("learner0"),
        )
        rt.put(k.transitions(99), b"not a batch", congestion_control=BLOCK)
        for seq in range(3):  # credited to actor 0's last decisions
            fb = Feedback(0, 5.0, 4, seq=seq, sender="tester")
            rt.put(k.human("feedback"), encode_feedback(fb), congestion_control=BLOCK)
        fb = Feedback(0, 1e9, 4, seq=3, sender="tester")  # beyond the human bound
        rt.put(k.human("feedback"), encode_feedback(fb), congestion_control=BLOCK)

        def operator_done():
            op = stats.poll().get("operator", {})
            return op.get("accepted", {}).get("feedback") == 3 and sum(op["rejected"].values()) == 1

        until(operator_done, 20, "the operator input counted", log=lambda: procs.log("learner0"))
        until(lambda: stats.poll()["rejected"], 20, "the rejected batch counted")
        # One liveliness token more than the learner tracks (256): the last is refused.
        tokens = [rt.liveliness().declare_token(k.alive("actor", 1000 + i)) for i in range(257)]
        until(
            lambda: stats.poll().get("capped", {}).get("live_refused"),
            30,
            "a refused liveliness token counted",
        )
        for t in tokens:
            t.undeclare()
        until(lambda: stats.poll()["live_actors"] == [], 30, "the forged tokens gone")
        time.sleep(3.0)  # three checkpoint periods: the newest checkpoint holds all of it
        before = dict(stats.poll())
        assert checkpoint_batches(tmp_path) == before["batches"] == 30
        assert before["operator"]["credited"] > 0, before["operator"]

        os.kill(learner.pid, signal.SIGKILL)
        procs.wait(learner, 10)
        stats.poll()  # whatever the dead process sent is read now, not taken for the new one
        stats.last = {}
        procs.start("learner1", *learner_args(RUN, tmp_path, connect=endpoint, extra=["--resume"]))
        after = until(lambda: dict(stats.poll()) or None, 60, "stats of the resumed learner")
        assert after["live_actors"] == [], "stats must be the new process's"
        for name in TOTALS:
            assert after[name] == before[name], (name, before[name], after[name])
        for name in OPERATOR_TOTALS:
            b, a = before["operator"][name], after["operator"][name]
            assert a == b, ("operator", name, b, a)
    finally:
        stats.close()
        procs.stop_all()
        rt.close()


def test_checkpoints_carry_the_counters_no_test_fleet_can_cheaply_provoke(tmp_path):
    """Guarded writes, Zenoh misses and batches after the end take a diverging learner, a
    lossy network or a finished run to happen; their trip through a checkpoint is the same
    as the counters above, checked here on the service itself."""
    from test_bounded_history import make_service

    from learner_service import checkpoints

    svc = make_service(tmp_path)
    ing = svc.ingest
    ing.guarded.update({"nonfinite": 2, "clipped": 5})
    ing.zenoh_missed.update({"0": 7, "other": 1})
    ing.capped.update({"sources_forgotten": 3})
    ing.after_end = 4
    svc.operator.accepted.update({"pause": 1})
    svc.operator.rejected.update({"rate_limited": 9})
    svc.save_checkpoint()
    result, state = checkpoints.load(checkpoints.checkpoint_path(tmp_path), svc.problem)
    again = make_service(tmp_path, state, result.lengths, result.returns)
    for name in ("guarded", "zenoh_missed", "capped", "after_end"):
        assert again.ingest.delivery()[name] == ing.delivery()[name], name
    assert again.operator.counts() == svc.operator.counts()
