"""Finite, bounded values into the learning engine.

The wire decoder only checks that rewards are finite, and 1.7e308 is finite: two such
rewards in one TD error overflow to inf, inf - inf is NaN, and a NaN in the Q-table makes
every later snapshot undecodable for the actors (no new actor could join). Two guards:

- ``check_batch``: a batch whose reward or episode return exceeds a bound is refused
  whole at ingest (reason ``reward_bound``), before the learner sees it;
- ``GuardedTable``: every write the learner makes (TD updates, traces, human feedback)
  is checked on the entries it touched; a non-finite increment is dropped and an entry
  beyond ``q_bound`` is clipped back to it, each counted, so no entry ever becomes
  non-finite whatever a learner's arithmetic does (accumulating traces can diverge too).
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from fleet_wire.protocol import TransitionBatch

# Per-row rewards of the shipped problems are below 100 (measured on 300 episodes of maze,
# taxi and vrp: max |r| 1, 13 and 38); 1e6 leaves four orders of magnitude.
REWARD_BOUND = 1e6
# |Q| <= REWARD_BOUND / (1 - gamma) for gamma up to 1 - 1e-6, with room for shaping; far
# from float64 overflow (1.8e308), so an update of two bounded terms cannot overflow.
Q_BOUND = 1e12

REJECT_REASONS = ("reward_bound",)  # a reward or return outside the learner's bound


def check_batch(msg: TransitionBatch, reward_bound: float = REWARD_BOUND) -> str | None:
    """The reason to refuse ``msg`` (None if its values are inside the bounds)."""
    r = msg.batch.r
    if len(r) and not float(np.abs(r).max()) <= reward_bound:
        return "reward_bound"
    if len(msg.returns):
        # An episode's return is at most its length times the per-row bound.
        limit = reward_bound * np.maximum(msg.lengths, 1)
        if not (np.abs(msg.returns) <= limit).all():
            return "reward_bound"
    return None


class GuardedTable:
    """A ``ValueTable`` whose writes cannot leave a non-finite or out-of-bound entry.

    Everything but ``add`` is the wrapped table's own (``__getattr__``), so checkpoints,
    views and snapshots see the same array as before.
    """

    # Writers that bypass ``add``/``assign``: after one, which entries changed is unknown.
    _BULK_WRITES = frozenset({"load", "load_items", "clear"})

    def __init__(self, inner, q_bound: float = Q_BOUND, counts: Counter | None = None):
        self.inner, self.q_bound = inner, float(q_bound)
        self.counts: Counter[str] = counts if counts is not None else Counter()
        # Entries written since ``touched()`` was last called, so that the snapshot differ
        # compares only those with its keyframe. Past a quarter of the table, tracking
        # costs more than comparing everything: then "unknown" (None).
        self._touched: list[np.ndarray] | None = []
        self._touched_n = 0
        self._touched_cap = max(1, inner.n_states * inner.n_actions // 4)

    def __getattr__(self, name):
        if name in self._BULK_WRITES:
            self._touched = None
        return getattr(self.inner, name)

    def _touch(self, s, a) -> None:
        if self._touched is None:
            return
        s_, a_ = np.broadcast_arrays(np.asarray(s, np.int64), np.asarray(a, np.int64))
        self._touch_keys((s_ * self.inner.n_actions + a_).reshape(-1))

    def _touch_keys(self, key: np.ndarray) -> None:
        if self._touched is None:
            return
        self._touched.append(key)
        self._touched_n += key.size
        if self._touched_n > self._touched_cap:
            self._touched = None

    def assign(self, s: np.ndarray, a: np.ndarray, value: np.ndarray) -> None:
        self._touch(s, a)
        self.inner.assign(s, a, value)

    def touched(self) -> np.ndarray | None:
        """Flat indices (s * A + a, with repeats) written since the last call, or None if
        that is unknown (a bulk write, or too many to track); starts tracking afresh."""
        out = self._touched
        self._touched, self._touched_n = [], 0
        if out is None:
            return None
        return np.concatenate(out) if out else np.zeros(0, np.int64)

    def _finite(self, delta) -> np.ndarray:
        delta = np.asarray(delta, dtype=np.float64)
        # Fast path first: max/min are single reductions and propagate NaN (so a NaN
        # fails the comparison); the per-entry masks are only built when something is off.
        if delta.size and not (-np.inf < delta.min() and delta.max() < np.inf):
            bad = ~np.isfinite(delta)
            self.counts["nonfinite_update"] += int(bad.sum())
            delta = np.where(bad, 0.0, delta)
        return delta

    def add(self, s: np.ndarray, a: np.ndarray, delta: np.ndarray) -> None:
        delta = self._finite(delta)
        self._touch(s, a)
        self.inner.add(s, a, delta)
        self._bound(s, a, self.inner.get(s, a))

    def add_unique(self, key: np.ndarray, delta: np.ndarray) -> None:
        """``add`` for distinct flat keys ``s * n_actions + a`` (the table's fast path),
        guarded and tracked the same way."""
        delta = self._finite(delta)
        key = np.asarray(key, dtype=np.int64).reshape(-1)
        self._touch_keys(key)
        self.inner.add_unique(key, delta)
        s, a = np.divmod(key, self.inner.n_actions)
        self._bound(s, a, self.inner.get(s, a))

    def _bound(self, s, a, v) -> None:
        """Clip the entries (s, a) whose new values ``v`` left [-q_bound, q_bound]."""
        if not v.size or (-self.q_bound <= v.min() and v.max() <= self.q_bound):
            return
        over = ~(np.abs(v) <= self.q_bound)  # NaN compares False: caught here too
        self.counts["q_clipped"] += int(over.sum())
        fixed = np.clip(
            np.nan_to_num(v[over], nan=0.0, posinf=self.q_bound, neginf=-self.q_bound),
            -self.q_bound,
            self.q_bound,
        )
        s_, a_ = np.broadcast_arrays(np.asarray(s), np.asarray(a))
        self.inner.assign(s_[over], a_[over], fixed)
