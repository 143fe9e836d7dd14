"""What Zenoh's advanced publisher/subscriber buy the transition stream, with real processes.

A standalone router runs in this test process (so actors outlive the learner's session),
the learner and the actor are OS processes connected to it on 127.0.0.1, multicast
scouting is off, every wait is bounded, and processes are stopped by pid in finally.
"""

import json
import os
import signal
import sys
import time
from pathlib import Path

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from procs import Procs, free_port  # noqa: E402
from test_distributed_fleet import VRP22  # noqa: E402

from fleet_wire.protocol import Keys, decode_stats  # noqa: E402
from gpp.train import load_checkpoint  # noqa: E402

RUN = "rec"


def router(port: int) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def learner_args(endpoint: str, tmp, *extra: str) -> list[str]:
    return [
        "learner",
        "--run",
        RUN,
        "--connect",
        endpoint,
        "--checkpoint-dir",
        str(tmp / "ck"),
        "--checkpoint-s",
        "2",
        "--stats-ms",
        "50",
        "--episodes",
        "10000000",
        "--batch",
        "64",
        "--quiet",
        *extra,
        *VRP22,
    ]


def checkpoint_batches(tmp) -> int | None:
    path = tmp / "ck" / "checkpoint.npz"
    if not path.is_file():
        return None
    return int(load_checkpoint(path).extra["service"]["batches"])


def until(cond, timeout: float, what: str, poll=None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if poll is not None:
            poll()
        if (v := cond()) is not None and v is not False:
            return v
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def test_resumed_learner_gets_the_batches_its_crash_lost_from_the_actors_cache(tmp_path):
    """SIGKILL the learner a moment after a checkpoint: the batches it applied after that
    checkpoint die with it. The resumed learner (--resume) receives the actor's cached
    batches as history, drops the ones its checkpoint already has (counted duplicates)
    and applies the rest: every batch the actor sent is applied exactly once, no gaps.
    (With a plain publisher/subscriber those batches were gaps.)"""
    t_start = time.monotonic()
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    keys = Keys(RUN)
    rt = router(port)
    stats = rt.declare_subscriber(keys.stats("learner", 0), zenoh.handlers.FifoChannel(4096))
    procs = Procs(tmp_path)
    applied = {"batches": 0}

    def poll_stats():
        while (s := stats.try_recv()) is not None:
            applied["batches"] = max(
                applied["batches"], decode_stats(s.payload.to_bytes())["batches"]
            )

    try:
        learner1 = procs.start("learner1", *learner_args(endpoint, tmp_path))
        actor = procs.start(
            "actor",
            "actor",
            "--run",
            RUN,
            "--id",
            "0",
            "--connect",
            endpoint,
            "--cache",
            "1024",
            "--summary",
            str(tmp_path / "actor.json"),
        )
        # Kill the learner shortly after a checkpoint, once it has applied 50 more batches.
        # (The newest checkpoint is re-read each time: one may land while we wait.)
        until(lambda: checkpoint_batches(tmp_path), 30, "the first checkpoint")
        until(
            lambda: applied["batches"] >= checkpoint_batches(tmp_path) + 50,
            30,
            "50 batches past the newest checkpoint",
            poll_stats,
        )
        os.kill(learner1.pid, signal.SIGKILL)
        learner1.wait(timeout=10)
        poll_stats()
        k = checkpoint_batches(tmp_path)
        lost = applied["batches"] - k
        assert 0 < lost < 1024, (k, applied)  # applied, then lost with the process

        learner2 = procs.start(
            "learner2",
            *learner_args(endpoint, tmp_path, "--resume"),
            "--summary",
            str(tmp_path / "learner2.json"),
        )
        # The resumed learner has caught up with everything lost and is learning again.
        until(lambda: applied["batches"] >= k + lost + 50, 30, "learner2 to catch up", poll_stats)
        os.kill(actor.pid, signal.SIGTERM)  # flushes, waits for the ack, exits 0
        assert procs.wait(actor, 20) == 0, procs.log("actor")
        os.kill(learner2.pid, signal.SIGTERM)
        assert procs.wait(learner2, 30) == 0, procs.log("learner2")
        sent = json.loads((tmp_path / "actor.json").read_text())
        got = json.loads((tmp_path / "learner2.json").read_text())
    finally:
        procs.stop_all()
        stats.undeclare()
        rt.close()
    assert "resuming" in procs.log("learner2")
    mine = got["actors"]["0"]
    assert sent["all_acked"], sent
    assert mine["batches"] == sent["sent_batches"], (mine, sent)
    assert mine["transitions"] == sent["sent_transitions"]
    assert got["gaps"] == 0 and mine["gaps"] == 0, got
    # Not asserted: Zenoh's own miss counter. On a loaded machine it reported one missed
    # sample (a CI run of 2026-12-24) while every batch was applied exactly once, as the
    # counts above show: the actor re-sends what is not acknowledged.
    assert got["duplicates"] > 0  # the replayed history overlapped the checkpoint
    print(
        f"\nlost with learner1: {lost} batches (checkpoint at {k}); replayed duplicates "
        f"{got['duplicates']}; sent {sent['sent_batches']}, applied {mine['batches']}; "
        f"{time.monotonic() - t_start:.1f} s"
    )
