"""Learning metrics of Section 3.5.1: utility, learning curve, Bellman error, coverage.

* Learning curve: the length (primitive steps) of every finished episode, in order.
* Utility (Eq. 3.18): ``U = sum_s V(s) P(s)`` with ``V(s) = max_a Q(s, a)`` and P(s) the
  visit frequency of s, i.e. the fraction of all decisions so far taken in state s (the
  empirical state distribution of the behaviour policy). With no visits P is uniform.
* Bellman error (Eq. 3.19-3.21): exact ``B = max_{s,a} |T Q - Q|`` from a model
  (P[s, a, s'], R[s, a, s'], as ``Maze.transition_model`` gives); without a model, the
  sampled stand-in is the largest |TD error| of a batch.
* Coverage: the fraction of (valid) states visited at least once, as the state a decision
  was taken in or as the state reached (so terminal states count).
* Updates per second: rows applied by the learner per second of learner time.
"""

from __future__ import annotations

import time

import numpy as np

from gpp.transitions import Transitions


class VisitCounter:
    """Counts decisions per abstract state (the P(s) of the utility) and states seen."""

    def __init__(self, n_states: int):
        self.counts = np.zeros(n_states, dtype=np.int64)
        self.seen = np.zeros(n_states, dtype=bool)

    def add(self, s: np.ndarray, s2: np.ndarray | None = None) -> None:
        # O(batch), not O(states): a bincount over all 250k vrp states per batch was a
        # tenth of the in-process trainer's time.
        np.add.at(self.counts, s, 1)
        self.seen[s] = True
        if s2 is not None:
            self.seen[s2] = True

    def utility(self, q: np.ndarray) -> float:
        """Eq. 3.18 over the visited states, the only ones with P(s) > 0. The max over every
        row of a 658,464 x 3 table took 35 ms, more than half of an in-process vrp-agent
        run recording its curve every 100 episodes; the visited rows are a few thousand."""
        visited = np.flatnonzero(self.counts)
        if visited.size == 0:
            return utility(q, self.frequency())
        p = self.counts[visited] / self.counts[visited].sum()
        return float(np.asarray(q[visited]).max(axis=1) @ p)

    def frequency(self) -> np.ndarray:
        total = self.counts.sum()
        if total == 0:
            return np.full(len(self.counts), 1.0 / len(self.counts))
        return self.counts / total


def utility(q: np.ndarray, p: np.ndarray) -> float:
    """Eq. 3.18: ``sum_s max_a Q(s, a) * P(s)``."""
    return float(q.max(axis=1) @ p)


def coverage(seen: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Fraction of states (of the ``valid`` ones, if given) with ``seen`` (bool or count > 0)."""
    seen = np.asarray(seen) > 0
    if valid is not None:
        return float(seen[valid].mean()) if valid.any() else 0.0
    return float(seen.mean())


def bellman_backup(q: np.ndarray, P: np.ndarray, R: np.ndarray, gamma: float) -> np.ndarray:
    """``(T Q)(s, a) = sum_s' P(s'|s,a) [R(s,a,s') + gamma max_a' Q(s', a')]`` (Eq. 3.19)."""
    v = q.max(axis=1)
    return (P * (R + gamma * v[None, None, :])).sum(axis=2)


def bellman_error(
    q: np.ndarray,
    P: np.ndarray,
    R: np.ndarray,
    gamma: float,
    valid: np.ndarray | None = None,
) -> float:
    """Eq. 3.21 with absolute values: ``max_{s,a} |T Q - Q|`` (over ``valid`` states)."""
    err = np.abs(bellman_backup(q, P, R, gamma) - q)
    if valid is not None:
        err = err[valid]
    return float(err.max()) if err.size else 0.0


def td_errors(
    q: np.ndarray, batch: Transitions, gamma: float, r: np.ndarray | None = None
) -> np.ndarray:
    """``r + gamma**k max Q(s2) - Q(s, a)`` of every row (no bootstrap where terminated).

    ``q`` is a dense (S, A) array or a sparse table's ``SparseQ``: both are read by rows.
    """
    r = batch.r if r is None else r
    best = np.asarray(q[batch.s2]).max(axis=1)
    boot = np.where(batch.terminated, 0.0, np.power(gamma, batch.k) * best)
    q_sa = np.take_along_axis(np.asarray(q[batch.s]), batch.a[:, None], 1)[:, 0]
    return r + boot - q_sa


def sampled_td_error(
    q: np.ndarray, batch: Transitions, gamma: float, r: np.ndarray | None = None
) -> float:
    """The largest |TD error| over a batch (``td_errors``; no model needed)."""
    if len(batch) == 0:
        return 0.0
    return float(np.abs(td_errors(q, batch, gamma, r)).max())


def greedy_agreement(q: np.ndarray, optimal: np.ndarray, states: np.ndarray) -> float:
    """Fraction of ``states`` whose argmax action is among the ``optimal`` (S, A) ones."""
    a = q[states].argmax(axis=1)
    return float(optimal[states, a].mean()) if len(states) else 1.0


class Rate:
    """Rows per second of measured time (``with rate.timing(n): ...``)."""

    def __init__(self):
        self.rows = 0
        self.seconds = 0.0

    def timing(self, rows: int):
        rate = self

        class _T:
            def __enter__(self):
                self.t0 = time.perf_counter()

            def __exit__(self, *exc):
                rate.seconds += time.perf_counter() - self.t0
                rate.rows += rows

        return _T()

    @property
    def per_second(self) -> float:
        return self.rows / self.seconds if self.seconds > 0 else 0.0
