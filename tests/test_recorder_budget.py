"""The recording stays bounded (issue 10 item 4, issue 11): per-episode series in geometric
buckets, logging intervals that grow with the run, and a size budget after which only
aggregates are recorded, said once.

Pure logic against a plain loop; then a real fleet (learner, actor, recorder on 127.0.0.1)
with a tiny budget, read back with Rerun's own reader.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from test_rerun_recording import read_rrd, record_fleet, rows

from operator_console.series import Buckets, Interval, SizeBudget


def brute_force(values: np.ndarray, raw: int) -> tuple[list, list]:
    """Every (centre, min, mean, max, n) bucket by a plain loop over episodes."""
    kept, buckets, e = [], [], 0
    b = Buckets(raw)
    while e < len(values):
        w = b.width(e)
        if w == 1:
            kept.append((e, values[e]))
            e += 1
            continue
        chunk = values[e : e + w]
        if len(chunk) < w:
            break
        buckets.append((e + w // 2, chunk.min(), chunk.mean(), chunk.max(), w))
        e += w
    return kept, buckets


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_buckets_match_a_plain_loop_whatever_the_batch_sizes(seed):
    rng = np.random.default_rng(seed)
    values = rng.normal(20, 5, 70_000)
    raw = 256
    b = Buckets(raw)
    got_raw, got = [], []
    i = 0
    while i < len(values):
        n = int(rng.choice([1, 3, 64, 1000, 4097]))
        pts = b.add(values[i : i + n])
        got_raw += list(zip(pts.raw_index.tolist(), pts.raw.tolist(), strict=True))
        got += list(
            zip(pts.index.tolist(), pts.lo, pts.mean, pts.hi, pts.count.tolist(), strict=True)
        )
        i += n
    want_raw, want = brute_force(values, raw)
    assert got_raw == want_raw
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert g[0] == w[0] and g[4] == w[4]
        assert np.allclose(g[1:4], w[1:4])
    # The partial last bucket comes out on flush, with what it holds.
    tail = b.flush()
    done = sum(w[4] for w in want) + len(want_raw)
    assert int(tail.count.sum()) == len(values) - done


def test_points_grow_with_the_log_of_the_run():
    b = Buckets(2048)
    total = 0
    for _ in range(2000):  # 2,048,000 episodes
        pts = b.add(np.ones(1024))
        total += len(pts.raw) + len(pts.index)
    # 2,048 raw + 1,024 per doubling: 10 doublings to 2M episodes.
    assert total <= 2048 + 1024 * math.ceil(math.log2(2_048_000 / 2048))
    assert b.width(2_000_000) == 1024  # octave [2048 * 512, 2048 * 1024)


def test_interval_points_grow_with_the_log_of_the_elapsed_time():
    def count(seconds: float) -> int:
        it = Interval(0.5, 400.0, t0=0.0)
        return sum(it.due(t) for t in np.arange(0.0, seconds, 0.5))

    hour, day = count(3600), count(86_400)
    assert hour < 400 * (1 + math.log(3600 / 200)) + 10
    assert day < 400 * (1 + math.log(86_400 / 200)) + 10
    assert day < 2 * hour  # 24 times the run, not 24 times the points


def test_size_budget_says_so_once(tmp_path):
    f = tmp_path / "run.rrd"
    f.write_bytes(b"x" * 100)
    budget = SizeBudget(f, 1000, every_s=0.0)
    assert not budget.check(1.0) and not budget.over
    f.write_bytes(b"x" * 2000)
    assert budget.check(2.0) and budget.over
    assert not budget.check(3.0)  # once


def test_a_fleet_over_its_budget_keeps_only_aggregates(tmp_path):
    run = record_fleet(tmp_path, record_args=("--max-mb", "0.05"))
    log = (run / "recorder.log").read_text()
    said = [line for line in log.splitlines() if "recording reached its 0.05 MB budget" in line]
    assert len(said) == 1, log
    v = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "verify", str(run / "run.rrd")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert v.returncode == 0, v.stdout + v.stderr
    ents = read_rrd(run / "run.rrd")
    warn = [
        (e, t[0]) for e, t in rows(ents["/events/fleet"], "TextLog:text", "episode")
        if "budget" in t[0]
    ]  # fmt: skip
    assert len(warn) == 1, warn
    at = warn[0][0]
    # After the budget: the learning curve goes on (buckets) to the end of the run, the
    # watched episodes and policy tests stop.
    curve = [e for e, _ in rows(ents["/metrics/episode_length"], "Scalars:scalars", "episode")]
    assert max(curve) > at
    for e in ("/cost/J", "/world/agents", "/test/mean_length/learned"):
        late = [x for x, _ in rows(ents.get(e, []), "rerun.controls.RowId", "episode") if x > at]
        assert not late, (e, late[:5])
    assert "over its size budget" in log
