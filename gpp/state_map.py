"""Mixed-radix indexing of the abstract cost state S (Section 4.4, Table 4.5).

An abstract state of an n-agent m-task problem is each agent's allocation (0 = none,
j + 1 = task j) together with the discretised cost level of every agent-task pair (0 =
task done, 1..c-1 = cost bins). With c = 3 and n = 2 this gives the thesis's Table 4.5
sizes: (m + 1)^n * c^(n m) = 36, 729, 11664, 164025 for m = 1..4.
"""

from __future__ import annotations

import numpy as np


class CostStateIndex:
    """Bijection between (allocation (B, n), levels (B, n, m)) and int64 state ids.

    ``extra`` further cost entries (e.g. task-task costs) may follow the agent-task ones;
    they are passed flattened after the (n, m) levels and returned by ``decode_extra``.
    """

    def __init__(
        self, n_agents: int, n_tasks: int, levels: int, extra: int = 0, first: int | None = None
    ):
        # ``first``: values of the per-agent component (allocations: m + 1).
        self.n, self.m, self.c, self.extra = n_agents, n_tasks, levels, extra
        self.first = n_tasks + 1 if first is None else first
        self.n_alloc = self.first**n_agents
        self.n_levels = levels ** (n_agents * n_tasks + extra)
        self.size = self.n_alloc * self.n_levels
        if self.size >= 2**62:
            raise ValueError(
                f"abstract state space of {n_agents} agents x {n_tasks} tasks at resolution "
                f"{levels} does not fit in int64 ids"
            )
        # Place values: levels vary fastest (row-major over (i, j)), allocations slowest.
        entries = n_agents * n_tasks + extra
        self._level_place = levels ** np.arange(entries - 1, -1, -1, dtype=np.int64)
        self._alloc_place = self.first ** np.arange(n_agents - 1, -1, -1, dtype=np.int64)

    def encode(self, alloc: np.ndarray, levels: np.ndarray) -> np.ndarray:
        lv = levels.reshape(len(levels), -1).astype(np.int64) @ self._level_place
        al = alloc.astype(np.int64) @ self._alloc_place
        return al * self.n_levels + lv

    def decode(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = np.asarray(s, dtype=np.int64)
        if np.any((s < 0) | (s >= self.size)):
            raise ValueError(f"abstract state id outside [0, {self.size})")
        al, lv = np.divmod(s, self.n_levels)
        alloc = (al[:, None] // self._alloc_place) % self.first
        levels = (lv[:, None] // self._level_place) % self.c
        return alloc, levels[:, : self.n * self.m].reshape(len(s), self.n, self.m)

    def decode_extra(self, s: np.ndarray) -> np.ndarray:
        """The extra cost levels (len(s), extra) of state ids ``s``."""
        lv = np.asarray(s, dtype=np.int64) % self.n_levels
        return ((lv[:, None] // self._level_place) % self.c)[:, self.n * self.m :]


class JointIndex:
    """Bijection between per-agent choices (B, n) with ``k`` values each and joint ids."""

    def __init__(self, n_agents: int, per_agent: int):
        self.n, self.k = n_agents, per_agent
        self.size = per_agent**n_agents
        self._place = per_agent ** np.arange(n_agents - 1, -1, -1, dtype=np.int64)

    def encode(self, choice: np.ndarray) -> np.ndarray:
        return choice.astype(np.int64) @ self._place

    def decode(self, joint: np.ndarray) -> np.ndarray:
        joint = np.asarray(joint, dtype=np.int64)
        return (joint[:, None] // self._place) % self.k
