"""The additive model fitted to vrp-agent's table (gpp.learning.factored)."""

import numpy as np
import pytest

from gpp import evaluation as ev
from gpp.learning.factored import FactoredQ, _blocks, block_sizes, ridge_fit
from gpp.learning.learners import SMDPQ
from gpp.learning.sparse import SparseTable
from gpp.problems import make
from gpp.transitions import Transitions


def _dense_ridge(blocks, sizes, y, w, ridge):
    off = np.cumsum([0, *sizes[:-1]])
    X = np.zeros((len(y), sum(sizes)))
    for b, o in zip(blocks, off, strict=True):
        X[np.arange(len(y)), b + o] = 1.0
    A = X.T @ (w[:, None] * X) + ridge * np.eye(X.shape[1])
    return np.linalg.solve(A, X.T @ (w * y))


def test_conjugate_gradients_reach_the_ridge_solution():
    rng = np.random.default_rng(3)
    sizes = [7, 5, 4]
    blocks = [rng.integers(0, n, 400) for n in sizes]
    y = rng.normal(size=400)
    w = rng.integers(1, 5, 400).astype(float)
    theta, steps = ridge_fit(blocks, sizes, y, w, ridge=0.5)
    assert steps < 100
    exact = _dense_ridge(blocks, sizes, y, w, 0.5)
    np.testing.assert_allclose(np.concatenate(theta), exact, atol=1e-8)


def _rows(problem, rng, n_rows):
    """Terminated rows (s, a, advantage) on real state ids: a pool of states, seen often."""
    state = problem.reset(rng, 300)
    pool = problem.observe(state)
    s = pool[rng.integers(0, len(pool), n_rows)]
    valid = problem.valid_actions(s)
    a = np.array([rng.choice(np.flatnonzero(v)) for v in valid])
    y = np.where(a > 0, rng.normal(0.1 * a, 0.3), 0.0)
    return s, a, y


def _learned(p, s, a, y, sparse=True) -> SMDPQ:
    """The rows as the fleet's learner takes them: terminated, averaged per cell (the
    preset's sample-mean step), with update counts."""
    table = SparseTable(p.n_states, p.K) if sparse else None
    learner = SMDPQ(p.n_states, p.K, alpha=1.0, alpha_d=1.0, gamma=1.0, table=table)
    n = len(s)
    learner.update(
        Transitions(
            episode=np.arange(n),
            step=np.zeros(n),
            s=s,
            a=a,
            r=y,
            k=np.zeros(n),
            s2=s,
            terminated=np.ones(n, bool),
            truncated=np.zeros(n, bool),
            greedy=a == 0,
        )  # fmt: skip
    )
    return learner


def test_fitting_the_tables_means_is_fitting_every_row():
    """The learner keeps per-cell sample means and counts; weighted by the counts, the fit
    to the table equals the least-squares fit to the rows it averaged."""
    p = make("vrp-agent", n=3, m=5, features="order")
    s, a, y = _rows(p, np.random.default_rng(0), 3000)
    learner = _learned(p, s, a, y)
    assert learner.counts.items()[1].max() > 1  # cells with several rows: means, not rows
    fitted = FactoredQ.fit(p, learner.table.snapshot(), learner.counts)
    codes, low = p.slot_codes(s)
    keep = a > 0
    direct, _ = ridge_fit(
        _blocks(p, codes[keep], low[keep], a[keep]),
        block_sizes(p),
        y[keep],
        np.ones(int(keep.sum())),
        ridge=1.0,
    )
    for mine, theirs in zip(fitted.theta, direct, strict=True):
        np.testing.assert_allclose(mine, theirs, atol=1e-7)


def test_dense_and_sparse_tables_give_one_fit():
    p = make("vrp-agent", n=3, m=5, features="coarse")
    s, a, y = _rows(p, np.random.default_rng(4), 2000)
    fits = []
    for sparse in (True, False):
        learner = _learned(p, s, a, y, sparse)
        fits.append(FactoredQ.fit(p, learner.table.snapshot(), learner.counts))
    for one, other in zip(fits[0].theta, fits[1].theta, strict=True):
        np.testing.assert_allclose(one, other, atol=1e-12)
    assert fits[0].entries == fits[1].entries > 0


def test_it_answers_states_the_table_never_stored_and_slot_0_is_the_reference():
    p = make("vrp-agent", n=3, m=5, features="order")
    rng = np.random.default_rng(1)
    s, a, y = _rows(p, rng, 2000)
    fitted = FactoredQ.fit(p, _learned(p, s, a, y).table.snapshot(), None)
    fresh = p.observe(p.reset(np.random.default_rng(99), 300))
    unseen = fresh[~np.isin(fresh, s)]
    assert len(unseen) > 50
    q = fitted[unseen]
    assert q.shape == (len(unseen), p.K)
    assert np.all(q[:, 0] == 0)
    assert np.count_nonzero(q[:, 1:]) > 0.5 * q[:, 1:].size
    # The synthetic advantages grow with the slot: the fit ranks slot 2 above slot 1.
    assert q[:, 2].mean() > q[:, 1].mean() > 0


@pytest.mark.parametrize("features", ["order", "coarse"])
def test_the_policy_test_has_its_row_and_it_never_picks_an_empty_slot(features):
    p = make("vrp-agent", n=3, m=5, features=features)
    rng = np.random.default_rng(2)
    s, a, y = _rows(p, rng, 2000)
    learner = _learned(p, s, a, y)
    q = learner.table.snapshot()
    start = ev.start_states(p, 20, 12345)
    tests, _ = p.policy_test(q, start, 12345, counts=learner.counts)
    names = [t.policy for t in tests]
    assert names[:2] == ["learned", "learned_factored"]
    fitted = FactoredQ.fit(p, q, learner.counts)
    state = p.reset(np.random.default_rng(5), 200)
    s = p.observe(state)
    act = ev.table_policy(fitted)(p, state, s)
    assert np.all(p.valid_actions(s)[np.arange(len(s)), act])
