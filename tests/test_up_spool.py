"""`gpp up --spool`: the launcher's actors keep their unacknowledged batches in the run
folder, so an actor the launcher restarts after a SIGKILL re-sends what the killed one
held (tests/test_actor_spool.py tests the spool itself with a bare learner and actor)."""

import os
import re
import signal
import time

from procs import free_port


def _until(cond, timeout: float, what: str, log) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, f"no {what} in {timeout} s:\n{log()[-3000:]}"
        time.sleep(0.2)


def test_gpp_up_spool_resends_what_a_killed_actor_held(procs, tmp_path):
    port = free_port()
    folder = tmp_path / "run"
    # Checkpoints rare: what actor 0 sent stays unacknowledged, so it is in the spool.
    up = procs.start(
        "up", "up", "vrp", "m=2", "--spool", "--actors", "2", "--port", str(port),
        "--checkpoint-dir", str(folder), "--checkpoint-s", "600", "--episodes", "100000000",
        "--no-record", "--no-progress", "--insecure", "--unacked-mb", "16",
    )  # fmt: skip
    log = lambda: procs.log("up")  # noqa: E731
    _until(lambda: log().count("joined") >= 2, 90, "two actors joining", log)
    spool = folder / "spool" / "actor0"
    _until(lambda: len(list(spool.glob("*.batch"))) >= 20, 60, "spooled batches", log)
    # The learner dies before any checkpoint, then actor 0 while it is away: only the
    # spool still has actor 0's batches when both are back (without it they are lost).
    learner = int(re.search(r"started learner \(pid (\d+)\)", log())[1])
    actor = int(re.search(r"started actor 0 \(pid (\d+)\)", log())[1])
    os.kill(learner, signal.SIGKILL)
    time.sleep(0.3)
    os.kill(actor, signal.SIGKILL)
    _until(lambda: "spooled batches" in log(), 90, "a re-send from the spool", log)
    line = next(x for x in log().splitlines() if "spooled batches" in x)
    assert re.search(r"actor 0: re-sent [\d,]+ spooled batches of epoch 0", line), line
    os.kill(up.pid, signal.SIGTERM)
    assert procs.wait(up, 60) in (0, 130), log()[-3000:]
    tail = log()
    finished = [x for x in tail.splitlines() if "duplicates" in x and "gaps" in x]
    assert finished, tail[-3000:]
    # Nothing lost (no gap); re-sends the learner already had are refused by the
    # de-duplication ("duplicates": received again, never applied twice).
    assert "gaps 0" in finished[-1] and "rejected 0" in finished[-1], finished[-1]
