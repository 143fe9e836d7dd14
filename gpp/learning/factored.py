"""An additive model of the agent view's advantages, fitted to the learned table.

Rollout policy iteration on vrp-agent (``learner=rollout_pi``) stores, per canonical state
and slot, the sample mean of the advantages the actors measured over greedy's choice
(slot 0), and the number of rows behind it. At 3x3 the states a policy meets are mostly
stored; at 10x30 a fifth of them are not and most stored ones were seen once, so the
table alone is noise where it is not empty (docs/results/table_alone.md, run f).

``FactoredQ`` shares what the table learned across states. It predicts the advantage of
slot ``a`` from a sum of three small tables over what the canonical state says of it:

- (a, slot a's code, slot 0's makespan level): the candidate's own levels, read against
  how long greedy's own choice would make the schedule;
- (a, slot 0's code): what greedy's choice looks like;
- (a, open tasks, free agents still to decide).

Slot 0 is the reference, so its advantage is 0. A state id decodes to these codes
(``AgentView.slot_codes``), so the model answers every state, stored or not, with
(K x V x levels) + (K x V) + (K x 12) numbers, about 3,000 for the order view.

The fit is weighted ridge least squares on the table's written entries, each weighted by
its update count. A cell's sample mean weighted by its count gives the same solution as a
fit to every row the learner averaged (the rows' spread about their mean does not depend on
the model), so fitting the table is fitting the data; tests/test_factored.py checks it.
Each row has exactly one 1 per block, so the normal equations are solved by conjugate
gradients with one gather and one bincount per block and step, never a dense matrix
(``ridge_fit``).
"""

from __future__ import annotations

import numpy as np

# The ridge term, in update counts: a weight only one row informs is shrunk about halfway
# to 0, one informed by hundreds hardly at all. 1 and 10 gave the same policy within noise
# at 10x30 (docs/results/table_alone.md); 100 was no better on a smaller model.
RIDGE = 1.0
TOL, MAX_STEPS = 1e-10, 2000


def _blocks(problem, codes: np.ndarray, low: np.ndarray, a: np.ndarray) -> list[np.ndarray]:
    """The three one-hot block indices of (state, slot ``a``) rows; see the docstring."""
    f = problem.f
    V, b = f.slot_values, f.bottleneck_levels
    rows = np.arange(len(a))
    own, first = codes[rows, a], codes[:, 0]
    # Slot 0's makespan level (0 for a view without one); idle or missing: its own level.
    lvl0 = np.where(first >= 2, (first - 2) % b, b)
    return [
        (a * V + own) * (b + 1) + lvl0,
        a * V + first,
        a * (f.open_cap * f.others_cap) + low,
    ]


def block_sizes(problem) -> list[int]:
    f, K = problem.f, problem.K
    return [
        K * f.slot_values * (f.bottleneck_levels + 1),
        K * f.slot_values,
        K * f.open_cap * f.others_cap,
    ]


def ridge_fit(
    blocks: list[np.ndarray], sizes: list[int], y: np.ndarray, w: np.ndarray, ridge: float
) -> tuple[list[np.ndarray], int]:
    """Weighted ridge regression of ``y`` on one-hot blocks: (weights per block, steps).

    Minimises sum w (y - sum_k theta_k[blocks_k])^2 + ridge |theta|^2 by conjugate
    gradients on the normal equations, preconditioned by their diagonal (each cell's
    weight plus the ridge). A product with X^T W X is one gather and one bincount per
    block, so no dense matrix is formed.
    """
    off = np.cumsum([0, *sizes[:-1]])
    idx = [b + o for b, o in zip(blocks, off, strict=True)]
    D = int(sum(sizes))

    def normal(theta):  # (X^T W X + ridge I) theta
        pred = sum(theta[i] for i in idx)
        return sum(np.bincount(i, weights=w * pred, minlength=D) for i in idx) + ridge * theta

    rhs = sum(np.bincount(i, weights=w * y, minlength=D) for i in idx)
    diag = sum(np.bincount(i, weights=w, minlength=D) for i in idx) + ridge
    theta = np.zeros(D)
    r = rhs.copy()
    z = r / diag
    d = z.copy()
    rz = r @ z
    stop = TOL * max(float(np.linalg.norm(rhs)), 1e-300)
    steps = 0
    while steps < MAX_STEPS and np.linalg.norm(r) > stop:
        Ad = normal(d)
        step = rz / (d @ Ad)
        theta += step * d
        r -= step * Ad
        z = r / diag
        rz, rz_old = r @ z, rz
        d = z + (rz / rz_old) * d
        steps += 1
    return [theta[o : o + n] for o, n in zip(off, sizes, strict=True)], steps


def table_entries(q, counts) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(state, slot, mean, weight) of every written entry of a value table.

    ``q`` a dense (S, A) array or a sparse snapshot (``items()``); ``counts`` the
    learner's update counts (dense, ``SparseTable``) or None, when every written entry
    weighs 1 (a run with alpha_d = 0 keeps no counts).
    """
    if hasattr(q, "items"):
        keys, vals = q.items()
        A = q.shape[1]
    else:
        q = np.asarray(q)
        A = q.shape[1]
        written = q != 0 if counts is None else np.asarray(counts) > 0
        keys = np.flatnonzero(written)
        vals = q.reshape(-1)[keys]
    s, a = keys // A, keys % A
    if counts is None:
        w = np.ones(len(keys))
    elif hasattr(counts, "get"):
        w = np.asarray(counts.get(s, a), dtype=np.float64)
    else:
        w = np.asarray(counts, dtype=np.float64)[s, a]
    return s, a, np.asarray(vals, dtype=np.float64), w


class FactoredQ:
    """Advantages of every slot for any state id of ``problem``, indexed like a Q table.

    ``FactoredQ.fit(problem, q, counts)`` learns it from a table; ``q[s]`` gives (B, K)
    predictions with slot 0 at 0, so ``evaluation.table_policy`` acts on it as on a table.
    """

    def __init__(self, problem, theta: list[np.ndarray], entries: int, steps: int):
        self.problem, self.theta = problem, theta
        self.entries, self.steps = entries, steps
        self.shape = (problem.n_states, problem.K)
        self.ndim = 2

    @classmethod
    def fit(cls, problem, q, counts=None, ridge: float = RIDGE) -> FactoredQ:
        s, a, y, w = table_entries(q, counts)
        keep = (a > 0) & (w > 0)  # slot 0 is the reference: its advantage is 0 by definition
        s, a, y, w = s[keep], a[keep], y[keep], w[keep]
        codes, low = problem.slot_codes(s)
        theta, steps = ridge_fit(_blocks(problem, codes, low, a), block_sizes(problem), y, w, ridge)
        return cls(problem, theta, int(keep.sum()), steps)

    @property
    def n_params(self) -> int:
        return sum(t.size for t in self.theta)

    def __getitem__(self, s) -> np.ndarray:
        scalar = np.ndim(s) == 0
        s = np.atleast_1d(np.asarray(s, dtype=np.int64))
        codes, low = self.problem.slot_codes(s)
        out = np.zeros((len(s), self.problem.K))
        for k in range(1, self.problem.K):
            idx = _blocks(self.problem, codes, low, np.full(len(s), k))
            out[:, k] = sum(t[i] for t, i in zip(self.theta, idx, strict=True))
        return out[0] if scalar else out
