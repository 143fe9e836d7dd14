"""The actor loop's shortcuts give the same floats as the plain computations they replace
(seeded runs must not change when the loop gets faster)."""

import numpy as np
import pytest

from gpp import dynamics
from gpp.costs import discretise
from gpp.problems import make
from gpp.rollout import EpisodeRecord, FinishedEpisodes


def discretise_plain(cost, done, levels, scale, reference=1.0):
    """The absolute/relative levels as first written (masks for non-finite costs always)."""
    top = levels - 1
    open_ = ~done[:, None, :]
    if scale == "relative":
        finite = np.where(open_ & np.isfinite(cost), cost, 0.0)
        reference = finite.max(axis=(1, 2), keepdims=True)
    ref = np.maximum(np.asarray(reference, dtype=np.float64), 1e-12)
    with np.errstate(invalid="ignore", over="ignore"):
        b = np.floor(np.where(np.isfinite(cost), cost, np.inf) / ref * top)
    lv = 1 + np.clip(np.nan_to_num(b, nan=top - 1, posinf=top - 1), 0, top - 1)
    return np.where(open_, lv, 0).astype(np.int64)


@pytest.mark.parametrize("scale", ["absolute", "relative"])
@pytest.mark.parametrize("levels", [1, 2, 5])
@pytest.mark.parametrize("special", [False, True])
def test_discretise_matches_the_plain_formula(scale, levels, special):
    rng = np.random.default_rng(levels)
    cost = rng.random((500, 2, 3)) * 3.0
    if special:  # infeasible pairs, huge costs, an exact bin edge
        cost[rng.random(cost.shape) < 0.1] = np.inf
        cost[rng.random(cost.shape) < 0.05] = 1e300
        cost[0, 0, 0] = 0.75
    done = rng.random((500, 3)) < 0.3
    np.testing.assert_array_equal(
        discretise(cost, done, levels, scale, 3.0), discretise_plain(cost, done, levels, scale, 3.0)
    )


def test_point_distance_is_the_zero_length_segment_distance():
    rng = np.random.default_rng(0)
    p, q = rng.random((300, 2, 2)) * 100, rng.random((300, 3, 2)) * 100
    a, b = dynamics.point_distance(p, q), dynamics.segment_point_distance(p, p, q)
    assert a.tobytes() == b.tobytes()


PROBLEMS = [
    ("vrp", {}),
    ("vrp", {"view": "mdp"}),
    ("vrp", {"cost_scale": "rank"}),
    ("vrp", {"agent": "grid"}),
    ("taxi", {}),
    ("maze", {}),
    ("chain", {}),
]


@pytest.mark.parametrize("name,params", PROBLEMS)
def test_observe_and_greedy_are_row_by_row(name, params):
    """The rollout re-observes only restarted rows and pi3 asks the heuristic only for the
    rows it seeds: both rely on a row's answer not depending on the other rows."""
    p = make(name, **params)
    rng = np.random.default_rng(4)
    state = p.reset(rng, 64)
    for _ in range(3):  # states in mid-episode, not only starts
        p.decide(state, rng.integers(0, p.n_actions, 64), rng, 0.99)
    rows = np.array([0, 5, 6, 40, 63])
    np.testing.assert_array_equal(p.observe(state.take(rows)), p.observe(state)[rows])
    np.testing.assert_array_equal(p.greedy(state.take(rows)), p.greedy(state)[rows])


def test_finished_episodes_iterate_as_records():
    fin = FinishedEpisodes([3, 9], [2.5, 7.0], [1, 4], [0.5, -1.0], [True, False], {"x": [1, 2]})
    assert list(fin) == [
        EpisodeRecord(3, 2.5, 1, 0.5, True, {"x": 1.0}),
        EpisodeRecord(9, 7.0, 4, -1.0, False, {"x": 2.0}),
    ]
    both = FinishedEpisodes.concat([fin, fin])
    assert len(both) == 4 and both[3].episode == 9 and both[1:2][0].ret == -1.0
    assert len(FinishedEpisodes.concat([])) == 0 and not FinishedEpisodes.empty()


@pytest.mark.parametrize("ufunc", [np.minimum, np.maximum, np.logical_or, np.logical_and])
@pytest.mark.parametrize("axis", [1, 2, (1, 2)])
def test_fold_is_the_reduction(ufunc, axis):
    from gpp.rows import fold

    rng = np.random.default_rng(3)
    for shape in [(200, 2, 3), (200, 1, 4), (0, 2, 3)]:
        a = rng.random(shape)
        a[rng.random(shape) < 0.05] = np.nan  # min/max propagate NaN the same way
        a[rng.random(shape) < 0.05] = np.inf
        if ufunc in (np.logical_or, np.logical_and):
            a = a < 0.5
        np.testing.assert_array_equal(fold(ufunc, a, axis), ufunc.reduce(a, axis=axis))


def test_stable_order_and_distinct_check_match_the_sorts():
    from gpp.learning.learners import _distinct_small, stable_order

    rng = np.random.default_rng(4)
    for n, hi in [(1024, 50), (1024, 10**7), (1, 5), (300, 2**40)]:
        key = rng.integers(0, hi, n)
        order, ks = stable_order(key, hi)
        ref = np.argsort(key, kind="stable")
        np.testing.assert_array_equal(order, ref)
        np.testing.assert_array_equal(ks, key[ref])
        assert _distinct_small(key) == (len(np.unique(key)) == n)
        perm = rng.permutation(n) + hi  # distinct, in a narrow range
        assert _distinct_small(perm)


def test_dense_max_and_guarded_unique_add_match_the_plain_ones():
    from collections import Counter

    from gpp.learning.tables import DenseTable
    from learner_service.guards import GuardedTable

    rng = np.random.default_rng(5)
    t = DenseTable(50, 7)
    t.q[:] = rng.standard_normal((50, 7))
    t.q[3, 4] = np.nan
    s = rng.integers(0, 50, 400)
    np.testing.assert_array_equal(t.max(s), t.q[s].max(axis=1))
    a, b = DenseTable(500, 7), DenseTable(500, 7)
    ga, gb = GuardedTable(a, 10.0, Counter()), GuardedTable(b, 10.0, Counter())
    key = rng.permutation(3500)[:200]
    delta = rng.standard_normal(200) * 8
    delta[0] = np.nan
    for _ in range(3):
        ga.add(key // 7, key % 7, delta)
        gb.add_unique(key, delta)
    np.testing.assert_array_equal(a.q, b.q)
    assert ga.counts == gb.counts and ga.counts["q_clipped"] > 0
    np.testing.assert_array_equal(np.sort(ga.touched()), np.sort(gb.touched()))
