"""Bounded episode history of the learner: a ring of recent episodes plus running totals.

The learner used to keep every finished episode's length and return, in memory and in
every checkpoint: in a 471 s soak (23.3M episodes) RSS grew 229 -> 589 MB and the
checkpoint 86 -> 437 MB, linear in episodes. Only recent episodes are needed (the
checkpoint's curve, the recorder's learning curve); totals keep the whole run's means.
"""

from __future__ import annotations

from typing import Any

import numpy as np

# Recent episodes kept: 2 MB of arrays. Trainer-style consumers of a checkpoint's curve
# (gpp test, the recorder) see the newest CAPACITY episodes in finishing order.
CAPACITY = 1 << 17
# Stats records kept in the checkpoint log (episode, version, transitions per stats
# message, two a second): beyond it every other record is dropped, so the log spans the
# whole run at a resolution that halves as it doubles.
LOG_CAPACITY = 4096


class EpisodeHistory:
    """``add`` finished episodes; ``recent()`` the newest ``capacity`` of them in order."""

    def __init__(self, capacity: int = CAPACITY):
        self.capacity = int(capacity)
        self._len = np.zeros(self.capacity, np.float64)
        self._ret = np.zeros(self.capacity, np.float64)
        self.count = 0  # episodes ever added (the ring holds min(count, capacity))
        self.length_sum = 0.0
        self.return_sum = 0.0

    def add(self, lengths: np.ndarray, returns: np.ndarray) -> None:
        lengths = np.asarray(lengths, np.float64)[-self.capacity :]
        returns = np.asarray(returns, np.float64)[-self.capacity :]
        self.length_sum += float(lengths.sum())
        self.return_sum += float(returns.sum())
        n = len(lengths)
        pos = (self.count + np.arange(n)) % self.capacity
        self._len[pos], self._ret[pos] = lengths, returns
        self.count += n

    def recent(self) -> tuple[np.ndarray, np.ndarray]:
        n = min(self.count, self.capacity)
        idx = (self.count - n + np.arange(n)) % self.capacity
        return self._len[idx].copy(), self._ret[idx].copy()

    def totals(self) -> dict[str, Any]:
        return {
            "episodes": self.count,
            "length_sum": self.length_sum,
            "return_sum": self.return_sum,
        }

    @classmethod
    def restore(
        cls,
        lengths: np.ndarray | None,
        returns: np.ndarray | None,
        totals: dict[str, Any] | None,
        capacity: int = CAPACITY,
    ) -> EpisodeHistory:
        """From a checkpoint's curve and totals (older checkpoints have the full curve and
        no totals: the totals are computed from it)."""
        h = cls(capacity)
        lengths = np.asarray(lengths if lengths is not None else [], np.float64)
        returns = np.asarray(returns if returns is not None else [], np.float64)
        if totals and "episodes" in totals:
            total = max(int(totals["episodes"]), len(lengths))
            sums = float(totals.get("length_sum", 0.0)), float(totals.get("return_sum", 0.0))
        else:
            total, sums = len(lengths), (float(lengths.sum()), float(returns.sum()))
        kept = min(len(lengths), h.capacity)
        h.count = total - kept  # the curve holds the run's newest episodes
        h.add(lengths[len(lengths) - kept :], returns[len(returns) - kept :])
        h.length_sum, h.return_sum = sums
        return h


def decimate(log: dict[str, list[float]], capacity: int = LOG_CAPACITY) -> None:
    """Keep every other record of each series once they exceed ``capacity`` (in place)."""
    for k, v in log.items():
        if len(v) > capacity:
            log[k] = v[::2]
