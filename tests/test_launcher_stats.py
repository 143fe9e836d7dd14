"""`gpp up` reads the learner's stats key, on which anyone can publish: malformed stats
are counted and ignored (a stats message without 'episodes' crashed it with a KeyError)."""

import itertools
import sys
import time
from pathlib import Path

import msgpack
import pytest
from procs import free_port

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_distributed_fleet import VRP22, client  # noqa: E402

from fleet.launcher import progress_fields  # noqa: E402
from fleet_wire.protocol import Keys, Stats, encode_stats  # noqa: E402

FORGED = [
    {"version": 3},  # no episodes
    {"episodes": "many", "version": 1},
    {"episodes": 5, "version": 1, "rejected": [1, 2]},
    {"episodes": 5, "version": 1, "rejected": {"a": 1e308, "b": 1e308}},
    {"episodes": 5, "version": 1, "transitions_per_s": "fast"},
    {"episodes": 5, "version": 1, "test_gap_to_greedy": "x"},
    {"episodes": True, "version": 1},
]


@pytest.mark.parametrize("values", FORGED)
def test_malformed_stats_have_no_progress_fields(values):
    assert progress_fields(values) is None


def test_progress_fields_of_real_stats():
    got = progress_fields({"episodes": 10, "version": 4, "episodes_target": None})
    assert got["episodes"] == 10 and got["episodes_target"] == 1 and got["rejected"] == 0


def test_progress_names_the_baseline_its_gap_is_against():
    """On an interruptible view the learner's test compares with greedy_interrupt (a
    stronger baseline than greedy); the progress line must not call it greedy."""
    base = {"episodes": 10, "version": 4, "test_gap_to_greedy": -0.1}
    assert progress_fields(base)["baseline"] == "greedy"  # an older learner: no name sent
    got = progress_fields({**base, "test_baseline": "greedy_interrupt"})
    assert got["baseline"] == "greedy_interrupt"
    # taxi's reference=route: the learner's test compares with the route plan.
    assert progress_fields({**base, "test_baseline": "route"})["baseline"] == "route"
    assert progress_fields({**base, "test_baseline": "x" * 10_000})["baseline"] == "greedy"


def test_gpp_up_counts_and_ignores_forged_stats(procs, tmp_path):
    port, run = free_port(), "forgedstats"
    # --insecure: with access control on, an anonymous forger cannot reach the stats key at
    # all (tests/test_access_control.py); the launcher must still survive one that can.
    up = procs.start(
        "up",
        # Long enough for progress lines: a fleet that ends within a second prints none.
        *["up", "--port", str(port), "--run", run, "--episodes", "3000000", "--no-record"],
        *["--checkpoint-dir", str(tmp_path / "ck"), "--insecure", *VRP22],
    )
    session = client(port)
    key = Keys(run).stats("learner", 0)
    try:
        forged = itertools.cycle(
            [encode_stats(Stats("learner", 0, i, v)) for i, v in enumerate(FORGED)]
            + [b"\xc1 not msgpack", msgpack.packb([1, 2, 3])]
        )
        deadline = time.monotonic() + 120
        while up.poll() is None:
            assert time.monotonic() < deadline, procs.log("up")[-3000:]
            session.put(key, next(forged))
            time.sleep(0.02)
    finally:
        session.close()
    log = procs.log("up")
    assert up.returncode == 0 and "Traceback" not in log, log[-3000:]
    assert "gpp up: learner finished" in log
    line = next(x for x in log.splitlines() if "malformed learner stats" in x)
    assert int(line.split("ignored ", 1)[1].split()[0]) >= 1
    assert "gpp up: episode" in log  # the real stats still made progress lines


def test_growing_lag_is_reported_with_what_to_change():
    from fleet.launcher import LagWatch

    watch = LagWatch(grow=3, floor=64)
    hovering = [3, 9, 5, 12, 4, 8, 6, 11, 7, 10]  # a learner that keeps up
    assert all(watch.note(lag, 2) is None for lag in hovering)
    said = [watch.note(lag, 4) for lag in (20, 40, 80, 120, 160, 200, 260)]
    assert LagWatch().floor > 63  # the largest lag measured in a fleet that kept up
    warnings = [w for w in said if w]
    assert warnings and "lower --actors (now 4) or raise --batch" in warnings[0]
    assert said.index(warnings[0]) == 2  # the third growing line past the floor
    assert len(warnings) == 2  # again once it doubled (80 -> 160), not on every line


def test_actors_held_by_their_window_are_reported_with_what_to_change():
    from fleet.launcher import WaitWatch

    watch = WaitWatch(lines=3, share=0.5)
    assert all(watch.note(s, 2) is None for s in ([0.1, 0.3], [0.6, 0.2], [], [0.0]))
    said = [watch.note(s, 4) for s in ([0.7, 0.8], [0.9, 0.6], [0.8, 0.8], [0.9, 0.9])]
    warnings = [w for w in said if w]
    assert said.index(warnings[0]) == 2 and len(warnings) == 1  # the third line, once
    assert "wait for the learner 80%" in warnings[0]
    assert "lower --actors (now 4) or raise --batch" in warnings[0]
    assert watch.note([0.1, 0.1], 4) is None  # it fell below ...
    again = [watch.note([0.95, 0.95], 4) for _ in range(3)]
    assert again[2] is not None and again[:2] == [None, None]  # ... and rose again


def test_gpp_up_says_when_the_actors_wait_for_a_slow_learner(procs, tmp_path):
    """A learner that acknowledges only every 0.5 s holds two actors with windows of two
    batches most of the time; gpp up's progress says so, with what to change."""
    port = free_port()
    up = procs.start(
        "up",
        "up", "vrp", "m=2", "--episodes", "30000", "--port", str(port), "--run", "waits",
        "--checkpoint-dir", str(tmp_path / "ck"), "--no-record", "--insecure",
        "--snapshot-every", "1000000", "--snapshot-ms", "500", "--max-inflight", "2",
    )  # fmt: skip
    assert procs.wait(up, 120) == 0, procs.log("up")[-3000:]
    log = procs.log("up")
    line = next((x for x in log.splitlines() if "wait for the learner" in x), None)
    assert line is not None, log[-3000:]
    assert "lower --actors (now 2) or raise --batch" in line
    share = float(line.split("wait for the learner ", 1)[1].split("%")[0])
    assert 50 <= share <= 100
