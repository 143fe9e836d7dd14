"""Tabular value storage behind one small interface.

Learners, behaviour policies and metrics only use ``ValueTable``; ``DenseTable`` is the
numpy backend. A sparse (hash map) backend can be added later by implementing the same
methods, without touching the algorithms.

Conventions shared by every backend:

* ``argmax`` breaks ties by the lowest action index, so greedy actions are deterministic.
* ``add`` accumulates duplicate ``(s, a)`` indices (it is ``np.add.at``): two increments
  to the same entry in one call both land, in a fixed order, so results are bit for bit
  reproducible.
* ``assign`` with duplicate indices keeps the last value in row order.
* ``version`` counts mutating calls (``add``, ``assign``, ``load``); it only increases.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class ValueTable(Protocol):
    """A table Q(s, a) over ``n_states`` abstract states and ``n_actions`` decisions."""

    n_states: int
    n_actions: int
    version: int

    def get(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Q(s_i, a_i) for every i (float64)."""
        ...

    def rows(self, s: np.ndarray) -> np.ndarray:
        """Q(s_i, :) for every i, shape (len(s), n_actions) (a copy)."""
        ...

    def add(self, s: np.ndarray, a: np.ndarray, delta: np.ndarray) -> None:
        """Q(s_i, a_i) += delta_i, duplicates accumulated in row order."""
        ...

    def assign(self, s: np.ndarray, a: np.ndarray, value: np.ndarray) -> None:
        """Q(s_i, a_i) = value_i; with duplicates the last row wins."""
        ...

    def argmax(self, s: np.ndarray) -> np.ndarray:
        """Greedy action of each state, ties to the lowest index (int64)."""
        ...

    def max(self, s: np.ndarray) -> np.ndarray:
        """max_a Q(s_i, a) for every i (float64)."""
        ...

    def snapshot(self) -> np.ndarray:
        """A dense copy of the whole table, shape (n_states, n_actions)."""
        ...

    def view(self) -> np.ndarray:
        """A read-only dense view (no copy) for in-process readers."""
        ...

    def load(self, array: np.ndarray) -> None:
        """Replace the table by ``array`` (shape (n_states, n_actions))."""
        ...

    @property
    def nbytes(self) -> int:
        """Memory held by the values."""
        ...


class DenseTable:
    """``ValueTable`` backed by one dense numpy array (float64 by default)."""

    def __init__(
        self,
        n_states: int,
        n_actions: int,
        init: float = 0.0,
        dtype: type | np.dtype = np.float64,
    ):
        if n_states <= 0 or n_actions <= 0:
            raise ValueError(f"table shape must be positive, got ({n_states}, {n_actions})")
        self.n_states = int(n_states)
        self.n_actions = int(n_actions)
        self.version = 0
        self.q = np.full((self.n_states, self.n_actions), init, dtype=dtype)
        # The flat view lets (s, a) pairs index with one integer array, which is faster.
        self._flat = self.q.reshape(-1)

    def _key(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        return np.asarray(s, dtype=np.int64) * self.n_actions + np.asarray(a, dtype=np.int64)

    def get(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        return self._flat.take(self._key(s, a)).astype(np.float64, copy=False)

    def rows(self, s: np.ndarray) -> np.ndarray:
        return self.q[np.asarray(s, dtype=np.int64)].astype(np.float64, copy=False)

    def add(self, s: np.ndarray, a: np.ndarray, delta: np.ndarray) -> None:
        np.add.at(self._flat, self._key(s, a), delta)
        self.version += 1

    def add_unique(self, key: np.ndarray, delta: np.ndarray) -> None:
        """Fast path of ``add`` for flat keys ``s * n_actions + a`` known to be distinct."""
        self._flat[key] += delta
        self.version += 1

    def assign(self, s: np.ndarray, a: np.ndarray, value: np.ndarray) -> None:
        key = self._key(s, a)
        value = np.broadcast_to(np.asarray(value, dtype=self.q.dtype), key.shape)
        if key.size:
            # Keep the last occurrence of each key explicitly rather than relying on
            # numpy's unspecified order for duplicate fancy assignment.
            rev_unique, rev_idx = np.unique(key[::-1], return_index=True)
            self._flat[rev_unique] = value[::-1][rev_idx]
        self.version += 1

    def argmax(self, s: np.ndarray) -> np.ndarray:
        return self.q[np.asarray(s, dtype=np.int64)].argmax(axis=1).astype(np.int64)

    def max(self, s: np.ndarray) -> np.ndarray:
        # ``take`` gathers rows at a third of the cost of fancy indexing, and the entry at
        # the argmax is the row's max (the first NaN if any, as max gives) at a fifth of
        # the cost of ``max(axis=1)``, which numpy does not vectorise over short rows
        # (1024 x 16: 250 us against 53 us, measured on the loaded 2-core machine).
        rows = self.q.take(np.asarray(s, dtype=np.int64), axis=0)
        n, a = rows.shape
        best = rows.reshape(-1).take(rows.argmax(axis=1) + np.arange(n) * a)
        return best.astype(np.float64, copy=False)

    def snapshot(self) -> np.ndarray:
        return self.q.copy()

    def view(self) -> np.ndarray:
        v = self.q.view()
        v.setflags(write=False)
        return v

    def load(self, array: np.ndarray) -> None:
        array = np.asarray(array)
        if array.shape != self.q.shape:
            raise ValueError(f"table shape {array.shape} does not match {self.q.shape}")
        self.q[...] = array
        self.version += 1

    @property
    def nbytes(self) -> int:
        return int(self.q.nbytes)

    def __repr__(self) -> str:
        return f"DenseTable({self.n_states}, {self.n_actions}, dtype={self.q.dtype})"
