"""A fleet that reaches its episode budget ends by itself, quietly (issue 11).

Real processes on 127.0.0.1: the documented maze command of docs/rerun.md at a small
budget. With batch 32 the actors outrun the learner, so its transitions channel is full
when the budget is reached; the learner used to stop reading it and then hang for good
in the subscriber's undeclare (Zenoh's delivery thread blocked on the full channel).
"""

import time

import pytest
from procs import Procs, free_port

# docs/rerun.md's maze fleet, at a budget the learner reaches in a few seconds here.
MAZE = ["maze", "--learner", "q_lambda", "--policy", "egreedy", "--greedy-prob", "0.5"]
MAZE += ["--alpha", "0.5", "--batch", "32"]
# A healthy run of this measured 6-9 s here (2 busy cores); the hang never ends.
BOUND_S = 60


@pytest.fixture
def procs(tmp_path):
    ps = Procs(tmp_path)
    try:
        yield ps
    finally:
        ps.stop_all()


def test_maze_fleet_at_its_budget_exits_by_itself_without_alarms(procs, tmp_path):
    port = free_port()
    t0 = time.monotonic()
    up = procs.start(
        "up",
        "up", *MAZE, "--episodes", "1000", "--port", str(port), "--run", "quiet",
        "--checkpoint-dir", str(tmp_path / "ck"), "--no-record", "--no-progress",
    )  # fmt: skip
    assert procs.wait(up, BOUND_S) == 0, procs.log("up")[-3000:]
    log = procs.log("up")
    wall = time.monotonic() - t0
    assert "gpp up: learner finished" in log and "did not stop" not in log, log[-3000:]
    assert "episodes done" in log  # the learner's own end line: it exited, not killed
    # Normal end, normal start: no alarm, no retry noise.
    assert "unacknowledged" not in log, log[-3000:]
    assert "retrying" not in log and "cannot reach" not in log, log[:3000]
    print(f"maze fleet, 1000 episodes, batch 32: {wall:.1f} s")
