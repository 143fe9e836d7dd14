"""Prioritized sweeping as in Algorithm 3.3: choose where episodes start by TD priority.

The priority table pQ (S, A) is set to ``p = |r + gamma**k max_a Q(s2, a) - Q(s, a)|``
(Eq. 3.29, SMDP form) whenever p exceeds ``pq_min`` (a terminated row has no bootstrap
term). With several rows for one (s, a) in a batch the last one wins, as if the rows had
been applied one after another. ``pop_start`` returns the abstract state with the highest
priority and zeroes its row.

Abstract states cannot be simulated, so the sweeper also keeps an archive of concrete full
states seen by the actors: up to ``per_state`` rows per abstract state and ``capacity``
rows in all (a ring: when full, the oldest slot is reused). An episode chosen to start in
abstract state x starts from an archived full state mapping to x (taken round robin);
if the archive has none, it keeps the fresh random start. Per-episode counters of the
archived state (``reset_fields``, default 't' and 'dist') are taken from the fresh start
so that the new episode's length and timeout count from zero.
"""

from __future__ import annotations

import numpy as np

from gpp.learning.tables import ValueTable
from gpp.problems.base import Batch, Problem
from gpp.transitions import Transitions


class Sweeper:
    """Priority table plus full-state archive; a start-state provider for ``Rollout``."""

    def __init__(
        self,
        n_states: int,
        n_actions: int,
        *,
        gamma: float,
        pq_min: float = 0.0,
        per_state: int = 4,
        capacity: int = 8192,
        reset_fields: tuple[str, ...] = ("t", "dist"),
    ):
        self.n_states, self.n_actions = int(n_states), int(n_actions)
        self.gamma = float(gamma)
        self.pq_min = float(pq_min)
        self.per_state = int(per_state)
        self.capacity = int(capacity)
        self.reset_fields = tuple(reset_fields)
        self.pq = np.zeros((n_states, n_actions))
        self.rowmax = np.zeros(n_states)  # max_a pQ(s, a), kept in step with pq
        self.store: Batch | None = None
        self.owner = np.full(self.capacity, -1, dtype=np.int64)
        self._by_state: dict[int, list[int]] = {}
        self._turn: dict[int, int] = {}
        self._ptr = 0
        self.starts_archive = 0
        self.starts_fresh = 0

    # -- priorities --------------------------------------------------------------------------
    def prioritize(self, batch: Transitions, table: ValueTable, r: np.ndarray | None = None):
        """Update pQ from a batch before the learner applies it (Alg. 3.3 UPDATE)."""
        if len(batch) == 0:
            return
        r = batch.r if r is None else r
        boot = np.where(batch.terminated, 0.0, np.power(self.gamma, batch.k) * table.max(batch.s2))
        p = np.abs(r + boot - table.get(batch.s, batch.a))
        keep = p > self.pq_min
        if not keep.any():
            return
        s, a, p = batch.s[keep], batch.a[keep], p[keep]
        key = s * self.n_actions + a
        uniq, last = np.unique(key[::-1], return_index=True)
        flat = self.pq.reshape(-1)
        flat[uniq] = p[::-1][last]
        touched = np.unique(s)
        self.rowmax[touched] = self.pq[touched].max(axis=1)

    def pop_start(self) -> int | None:
        """Alg. 3.3 INITIALIZE: the highest-priority state (zeroing its row), or None."""
        s0 = int(np.argmax(self.rowmax))
        if self.rowmax[s0] <= 0.0:
            return None
        self.pq[s0] = 0.0
        self.rowmax[s0] = 0.0
        return s0

    # -- archive -------------------------------------------------------------------------------
    def observe(self, state: Batch, s: np.ndarray) -> None:
        """Archive full states ``state`` whose abstract states are ``s``."""
        if self.store is None:
            self.store = Batch(
                {
                    k: np.zeros((self.capacity,) + v.shape[1:], dtype=v.dtype)
                    for k, v in state.arrays.items()
                }
            )
        xs, first = np.unique(s, return_index=True)
        slots = np.empty(len(xs), dtype=np.int64)
        for i, x in enumerate(xs.tolist()):
            lst = self._by_state.get(x)
            if lst is None:
                lst = self._by_state[x] = []
            if len(lst) < self.per_state:
                slot = self._ptr
                self._ptr = (self._ptr + 1) % self.capacity
                old = int(self.owner[slot])
                if old >= 0:
                    self._by_state[old].remove(slot)
                    if not self._by_state[old]:
                        del self._by_state[old]
                        self._turn.pop(old, None)
                        self._turn.pop(-1 - old, None)
                if old == x:  # the ring came round to one of x's own slots
                    lst = self._by_state.setdefault(x, [])
                lst.append(slot)
                self.owner[slot] = x
            else:
                t = self._turn.get(x, 0)
                slot = lst[t % len(lst)]
                self._turn[x] = t + 1
            slots[i] = slot
        self.store.put(slots, state.take(first))

    def archived(self, x: int) -> int:
        """How many full states are archived for abstract state x."""
        return len(self._by_state.get(int(x), ()))

    def restart(
        self, problem: Problem, state: Batch, mask: np.ndarray, rng: np.random.Generator
    ) -> None:
        """Start new episodes where ``mask``: fresh, then archived states by priority."""
        problem.reset_where(state, mask, rng)
        for i in np.flatnonzero(mask).tolist():
            x = self.pop_start()
            lst = self._by_state.get(x) if x is not None else None
            if not lst:
                self.starts_fresh += 1
                continue
            t = self._turn.get(-1 - x, 0)  # separate round-robin counter for reading
            self._turn[-1 - x] = t + 1
            row = self.store.take(np.array([lst[t % len(lst)]]))
            for name in self.reset_fields:
                if name in row.arrays:
                    row[name] = state[name][i : i + 1].copy()
            state.put(np.array([i]), row)
            self.starts_archive += 1

    @property
    def nbytes(self) -> int:
        """Memory held: priorities, row maxima, archive and its index arrays."""
        n = self.pq.nbytes + self.rowmax.nbytes + self.owner.nbytes
        if self.store is not None:
            n += sum(v.nbytes for v in self.store.arrays.values())
        return int(n)

    def stats(self) -> dict[str, float]:
        return {
            "sweep/archive_rows": float((self.owner >= 0).sum()),
            "sweep/archive_states": float(len(self._by_state)),
            "sweep/starts_archive": float(self.starts_archive),
            "sweep/starts_fresh": float(self.starts_fresh),
            "sweep/queued": float((self.rowmax > 0).sum()),
            "sweep/nbytes": float(self.nbytes),
        }
