"""The learner's final stats (done=True) are repeated for a while after its run ends, even
once every actor has left: they go out with congestion control DROP, and a recorder whose
queue was full at the one moment they were sent never heard that the run had finished
(CI, 2026-12-24: tests/test_recorder_budget.py found no "learner finished" event).

Real processes on 127.0.0.1: a learner, one actor, and this test's Zenoh client counting
the done stats it receives.
"""

from __future__ import annotations

import threading
import time

import zenoh
from procs import Procs, client_config, free_port, open_when_up

from fleet_wire.codec import decode_stats
from fleet_wire.keys import Keys
from learner_service.service import FINAL_STATS_S


def test_final_stats_are_repeated_after_the_actors_left(tmp_path):
    procs = Procs(tmp_path)
    port = free_port()
    ep, run = f"tcp/127.0.0.1:{port}", f"final{port}"
    seen: list[float] = []
    lock = threading.Lock()

    def on_stats(sample):
        if decode_stats(sample.payload.to_bytes()).values.get("done"):
            with lock:
                seen.append(time.monotonic())

    try:
        learner = procs.start(
            "learner", "learner", "--run", run, "--listen", ep, "--episodes", "2000",
            "--quiet", "--test-episodes", "5", "vrp", "n=2", "m=2", cwd=tmp_path,
        )  # fmt: skip
        session = open_when_up(lambda: zenoh.open(client_config(port)), 60, "learner")
        sub = session.declare_subscriber(Keys(run).stats("learner", 0), on_stats)
        actor = procs.start(
            "actor", "actor", "--run", run, "--id", "0", "--connect", ep, cwd=tmp_path
        )
        assert procs.wait(learner, 120) == 0, procs.log("learner")
        assert procs.wait(actor, 30) == 0, procs.log("actor")
        sub.undeclare()
        session.close()
    finally:
        procs.stop_all()
    with lock:
        times = list(seen)
    assert len(times) >= 3, (times, procs.log("learner")[-2000:])
    # Spread over the learner's last FINAL_STATS_S, not one burst: a full queue has time
    # to drain between copies.
    assert times[-1] - times[0] >= 0.5 * FINAL_STATS_S, times
