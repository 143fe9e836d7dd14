"""An actor's re-send buffer never overflows because the learner's checkpoint period is
longer than the buffer lasts: each batch says how full its sender's buffer is, and the
learner checkpoints early when one is half full (real router, learner and actor
processes on 127.0.0.1).

Measured before this was built (soak, docs/benchmarks/soak.md): at 258 batches/s per actor
the default 128 MB held less than one 10 s checkpoint period, and the actors dropped
114,516 of 310,797 sent batches from their buffers on purpose (1,764 of them then lost
to learner crashes).
"""

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from faults import LearnerStats, actor_args, learner_args, router, until  # noqa: E402
from procs import free_port  # noqa: E402

RUN = "pressure"
# 12 MB left a loaded CI run (2026-12-24) 240 batches short: the pressure checkpoints were
# written, but not before the other half of the buffer filled. 24 MB doubles the headroom.
CAP_MB = 24.0


def test_a_half_full_resend_buffer_brings_the_checkpoint_forward(procs, tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    rt = router(port)
    stats = LearnerStats(rt, RUN)
    actor = LearnerStats(rt, RUN, "actor", 0)
    try:
        # No periodic checkpoint within the test: only pressure can bring one.
        args = learner_args(RUN, tmp_path, connect=endpoint)
        args[args.index("--checkpoint-s") + 1] = "600"
        procs.start("learner", *args)
        procs.start(
            "actor0",
            *actor_args(RUN, 0, endpoint, tmp_path, "--unacked-mb", str(CAP_MB)),
        )
        # Enough sent to fill the buffer several times over without checkpoints.
        until(
            lambda: actor.poll().get("sent_bytes", 0) > 3 * CAP_MB * 1e6,
            120,
            f"the actor to send {3 * CAP_MB:g} MB",
            log=lambda: procs.log("actor0") + procs.log("learner"),
        )
        time.sleep(0.3)
        a, s = actor.poll(), stats.poll()
    finally:
        procs.stop_all()
        actor.close()
        stats.close()
        rt.close()
    ck = s.get("checkpoints", {})
    print(
        f"\nsent {a['sent_batches']} batches ({a['sent_bytes'] / 1e6:.1f} MB) into a "
        f"{CAP_MB:g} MB buffer; dropped {a['dropped_unacked']}; learner checkpoints {ck}"
    )
    assert a["dropped_unacked"] == 0, (a, ck)
    assert ck.get("pressure", 0) >= 2 and ck.get("written", 0) >= 2, ck
    # Each early write let the actor forget what it held: the buffer stayed under its cap.
    assert a["unacked_bytes"] <= CAP_MB * 1e6, a
