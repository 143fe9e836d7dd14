"""The actor's per-event records are bounded samples (actors/samples.py): exact until
full, then a fixed number of rows whatever the run's length, still uniform over the run,
and rows measured together stay together."""

import numpy as np
import pytest

from actors.samples import Reservoir


def test_every_row_is_kept_until_the_reservoir_is_full():
    r = Reservoir(size=100, width=2)
    for i in range(60):
        r.add(i, -i)
    assert len(r) == 60 and r.seen == 60
    np.testing.assert_array_equal(r.array()[:, 0], np.arange(60))
    np.testing.assert_array_equal(r.array()[:, 1], -np.arange(60))


def test_a_long_stream_keeps_size_rows_a_uniform_sample_and_pairs_intact():
    n, size = 200_000, 4096
    r = Reservoir(size=size, width=2)
    for i in range(n):
        r.add(i, 2.0 * i)
    rows = r.array()
    assert rows.shape == (size, 2) and r.seen == n
    assert len(np.unique(rows[:, 0])) == size  # each event at most once
    np.testing.assert_array_equal(rows[:, 1], 2.0 * rows[:, 0])
    # Uniform over the whole run, not the last or first events: the sample's quantiles
    # match the stream's (the standard error of a quantile here is under 1% of n).
    for q in (0.01, 0.5, 0.99):
        assert abs(np.quantile(rows[:, 0], q) - q * n) < 0.03 * n, q
    assert rows[:, 0].min() < 0.01 * n and rows[:, 0].max() > 0.99 * n


def test_the_memory_does_not_grow_with_the_stream():
    r = Reservoir(size=64, width=3)
    before = r.rows.nbytes
    for i in range(50_000):
        r.add(i, i, 1.0)
    assert r.rows.nbytes == before == 64 * 3 * 8


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError, match="size and width must be >= 1"):
        Reservoir(size=0)
    with pytest.raises(ValueError, match="size and width must be >= 1"):
        Reservoir(width=0)
