"""A sparse ``ValueTable``: only the (s, a) entries ever written are stored.

Keys are packed into one int64, ``s * n_actions + a``, and kept in an open-addressing
hash table (linear probing) of two flat numpy arrays, keys and values; there is no Python
object per entry. Look-ups and insertions are one compiled pass over the keys
(``gpp.kernels.hash_find``, ``hash_place``); probes stay short because the load factor is
kept below ``MAX_LOAD``.

An entry that was never written reads as the table's ``init`` value, exactly as the dense
table would hold it, and ``add`` accumulates duplicates with ``np.add.at`` in row order
starting from that value. So a learner sees the same floating-point numbers whichever
backend it runs on (tests check Q is bit for bit identical on vrp 2x3).

Layout: a key's home slot is the Fibonacci hash of its state (key // n_actions) plus its
action, so one state's actions sit in consecutive slots. A row (``rows``, ``max``: every
bootstrap and every greedy choice) then reads a few adjacent cache lines; hashed one by
one, its A keys were A scattered misses in a table of hundreds of MB, and ``rows`` is one
compiled pass from one home (``gpp.kernels.hash_rows``). On a 10M-entry table of 9.8M
states x 25 actions, ``max`` over 1,024 rows took 942 -> 610 us (bench/sparse_rows.py;
docs/benchmarks/adoption_large.md, 2026-12-25, with the fleet's 1.4x at that size).

Memory: 16 bytes per slot (8 key, 8 value). Once past its initial 2048 slots the load
factor stays between MAX_LOAD / 2 and MAX_LOAD, i.e. 32-64 bytes per stored entry;
``bytes_per_entry`` reports the actual figure.
"""

from __future__ import annotations

import numpy as np

from gpp import kernels

EMPTY = np.int64(-1)
MAX_LOAD = 0.5
# Fibonacci hashing: multiply by 2^64 / golden ratio, keep the top bits.
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _hash(keys: np.ndarray, bits: int, group: int = 1) -> np.ndarray:
    """Home slots, as ``gpp.kernels._home`` computes them (for tests and readers)."""
    keys = np.asarray(keys, dtype=np.int64)
    with np.errstate(over="ignore"):
        h = (keys // group).astype(np.uint64) * _GOLDEN
    home = (h >> np.uint64(64 - bits)).astype(np.int64)
    return home if group == 1 else (home + keys % group) & ((1 << bits) - 1)


class PackedHash:
    """int64 key -> float64 value map in two numpy arrays (keys >= 0)."""

    def __init__(self, init: float = 0.0, capacity: int = 1024, dtype=np.float64, group: int = 1):
        if group < 1:
            raise ValueError(f"group must be at least 1, got {group}")
        self.init = init
        self.dtype = np.dtype(dtype)
        self.group = int(group)  # keys k share a home with k // group (see the module doc)
        bits = max(4, int(np.ceil(np.log2(max(capacity, 16) / MAX_LOAD))))
        self._alloc(bits)
        self.size = 0

    def _alloc(self, bits: int) -> None:
        self.bits = bits
        self.keys = np.full(1 << bits, EMPTY, dtype=np.int64)
        self.vals = np.full(1 << bits, self.init, dtype=self.dtype)

    @property
    def capacity(self) -> int:
        return len(self.keys)

    def copy(self) -> PackedHash:
        """An independent copy, slot for slot (two array copies: no sort, no rehash)."""
        out = PackedHash.__new__(PackedHash)
        out.init, out.dtype, out.bits, out.size = self.init, self.dtype, self.bits, self.size
        out.group = self.group
        out.keys, out.vals = self.keys.copy(), self.vals.copy()
        return out

    def find(self, keys: np.ndarray) -> np.ndarray:
        """Slot of every key, -1 where it is absent. Compiled (gpp.kernels.hash_find): the
        vectorised probe rounds cost 1.26 ms for 25,000 keys in a 10M-entry table against
        0.34 ms for one pass per key (the rounds' temporaries are the cost, not the probes)."""
        keys = np.ascontiguousarray(keys, dtype=np.int64).reshape(-1)
        return kernels.hash_find(self.keys, keys, self.bits, self.group)

    def insert(self, keys: np.ndarray) -> np.ndarray:
        """Slots of ``keys``, creating absent ones (value ``init``)."""
        keys = np.asarray(keys, dtype=np.int64).reshape(-1)
        slots = self.find(keys)
        missing = slots < 0
        if missing.any():
            new = np.unique(keys[missing])
            grow = (self.size + new.size) > MAX_LOAD * self.capacity
            if grow:
                need = (self.size + new.size) / MAX_LOAD
                self._rehash(max(self.bits + 1, int(np.ceil(np.log2(need)))))
            self._place(new, np.full(new.size, self.init, dtype=self.dtype))
            # A rehash moves every entry, so then all slots are looked up again.
            if grow:
                slots = self.find(keys)
            else:
                slots[missing] = self.find(keys[missing])
        return slots

    def _place(self, keys: np.ndarray, vals: np.ndarray) -> None:
        """Put distinct keys known to be absent into empty slots (compiled:
        gpp.kernels.hash_place)."""
        keys = np.ascontiguousarray(keys, dtype=np.int64).reshape(-1)
        vals = np.ascontiguousarray(vals, dtype=self.dtype).reshape(-1)
        kernels.hash_place(self.keys, self.vals, keys, vals, self.bits, self.group)
        self.size += keys.size

    def _rehash(self, bits: int) -> None:
        live = self.keys != EMPTY
        keys, vals = self.keys[live], self.vals[live]
        self._alloc(bits)
        self.size = 0
        self._place(keys, vals)

    def items(self) -> tuple[np.ndarray, np.ndarray]:
        """(keys, values) of every stored entry, sorted by key.

        Keys and slots packed into one int64 (key above, slot below) and sorted by value
        where they fit: 0.50 s for 10M entries against 2.59 s for argsort, which a learner
        paid at every keyframe and policy-test snapshot of a large sparse table."""
        slots = np.flatnonzero(self.keys != EMPTY)
        keys = self.keys[slots]
        if not keys.size or int(keys.max()) >= 1 << (63 - self.bits):
            order = np.argsort(keys, kind="stable")  # keys too large to pack with a slot
            return keys[order], self.vals[slots[order]]
        packed = (keys << self.bits) | slots
        packed.sort()
        return packed >> self.bits, self.vals[packed & (self.capacity - 1)]

    def clear(self) -> None:
        self._alloc(4)
        self.size = 0

    @property
    def nbytes(self) -> int:
        return int(self.keys.nbytes + self.vals.nbytes)


class SparseTable:
    """``ValueTable`` over ``n_states x n_actions`` storing only written entries.

    ``snapshot``/``view`` give a ``SparseQ``: it is indexed like the dense array
    (``q[s]`` -> rows) by policies and the policy test without materialising the table,
    and turns into a dense array (``np.asarray``) only when asked, for the wire snapshots
    of tables small enough to send whole.
    """

    def __init__(self, n_states: int, n_actions: int, init: float = 0.0, dtype=np.float64):
        if n_states <= 0 or n_actions <= 0:
            raise ValueError(f"table shape must be positive, got ({n_states}, {n_actions})")
        if n_states * n_actions >= 2**63:
            raise ValueError(f"{n_states} x {n_actions} entries do not fit in int64 keys")
        self.n_states, self.n_actions = int(n_states), int(n_actions)
        self.init = float(init)
        self.version = 0
        self.h = PackedHash(init=self.init, dtype=dtype, group=self.n_actions)
        self._arange = np.arange(self.n_actions, dtype=np.int64)

    def _key(self, s, a) -> np.ndarray:
        return np.asarray(s, dtype=np.int64) * self.n_actions + np.asarray(a, dtype=np.int64)

    def _read(self, key: np.ndarray) -> np.ndarray:
        slot = self.h.find(key)
        out = np.full(key.shape, self.init, dtype=np.float64)
        ok = slot >= 0
        out[ok] = self.h.vals[slot[ok]]
        return out

    def get(self, s, a) -> np.ndarray:
        key = self._key(s, a)
        return self._read(key.reshape(-1)).reshape(key.shape)

    def rows(self, s) -> np.ndarray:
        s = np.ascontiguousarray(s, dtype=np.int64).reshape(-1)
        h = self.h  # grouped by n_actions, as every SparseTable builds it
        if h.vals.dtype == np.float64:
            out = np.empty((len(s), self.n_actions))
            kernels.hash_rows(h.keys, h.vals, s, self.n_actions, h.bits, self.init, out)
            return out
        key = (s[:, None] * self.n_actions + self._arange[None, :]).reshape(-1)
        return self._read(key).reshape(len(s), self.n_actions)

    def add(self, s, a, delta) -> None:
        key = self._key(s, a).reshape(-1)
        slots = self.h.insert(key)
        np.add.at(self.h.vals, slots, np.broadcast_to(delta, key.shape))
        self.version += 1

    def add_unique(self, key: np.ndarray, delta: np.ndarray) -> None:
        slots = self.h.insert(np.asarray(key, dtype=np.int64))
        self.h.vals[slots] += delta
        self.version += 1

    def put_distinct(self, key: np.ndarray, value: np.ndarray) -> None:
        """Set the entries at distinct packed keys ``s * n_actions + a`` to ``value``: a
        snapshot link applied to a replica (actors, the learner's differ and test table)."""
        slots = self.h.insert(np.asarray(key, dtype=np.int64))  # may grow the arrays
        self.h.vals[slots] = value
        self.version += 1

    def assign(self, s, a, value) -> None:
        key = self._key(s, a).reshape(-1)
        value = np.broadcast_to(np.asarray(value, dtype=np.float64), key.shape)
        if key.size:
            rev_unique, rev_idx = np.unique(key[::-1], return_index=True)
            slots = self.h.insert(rev_unique)
            self.h.vals[slots] = value[::-1][rev_idx]
        self.version += 1

    def argmax(self, s) -> np.ndarray:
        return self.rows(s).argmax(axis=1).astype(np.int64)

    def max(self, s) -> np.ndarray:
        return self.rows(s).max(axis=1)

    # -- whole-table access ----------------------------------------------------------------
    def items(self) -> tuple[np.ndarray, np.ndarray]:
        """(packed keys s * n_actions + a, values) of every stored entry, by key."""
        return self.h.items()

    def load_items(self, keys: np.ndarray, values: np.ndarray) -> None:
        """Replace the table by the given entries."""
        keys = np.asarray(keys, dtype=np.int64)
        if keys.size and (keys.min() < 0 or keys.max() >= self.n_states * self.n_actions):
            raise ValueError("sparse table keys outside the table")
        self.h = PackedHash(
            init=self.init, capacity=max(16, keys.size), dtype=self.h.dtype, group=self.n_actions
        )
        if keys.size:
            self.h._place(keys, np.asarray(values, dtype=self.h.dtype))
        self.version += 1

    def copy(self) -> SparseTable:
        """An independent copy of the same entries in the same slots: for 10M entries two
        array copies instead of ``items()``'s sort and a reload's hashing."""
        out = SparseTable(self.n_states, self.n_actions, init=self.init, dtype=self.h.dtype)
        out.h, out.version = self.h.copy(), self.version
        return out

    def dense(self) -> np.ndarray:
        """The whole table as a dense array (memory n_states x n_actions x 8 bytes)."""
        q = np.full((self.n_states, self.n_actions), self.init)
        keys, vals = self.items()
        q.reshape(-1)[keys] = vals
        return q

    def snapshot(self) -> SparseQ:
        keys, vals = self.items()
        return SparseQ(self.n_states, self.n_actions, self.init, keys, vals)

    def view(self) -> SparseQ:
        return SparseQ.live(self)

    def load(self, array) -> None:
        if isinstance(array, SparseQ):
            self.load_items(*array.items())
            return
        array = np.asarray(array)
        if array.shape != (self.n_states, self.n_actions):
            raise ValueError(
                f"table shape {array.shape} does not match {(self.n_states, self.n_actions)}"
            )
        flat = array.reshape(-1)
        keys = np.flatnonzero(flat != self.init)
        self.load_items(keys, flat[keys])

    @property
    def stored(self) -> int:
        """Entries stored."""
        return self.h.size

    @property
    def nbytes(self) -> int:
        return self.h.nbytes

    @property
    def bytes_per_entry(self) -> float:
        return self.nbytes / max(self.stored, 1)

    def __repr__(self) -> str:
        return f"SparseTable({self.n_states}, {self.n_actions}, stored={self.stored})"


def is_sparse_table(table) -> bool:
    """A ``SparseTable``, also behind a wrapper that forwards to its ``inner`` table (the
    learner service's GuardedTable): taken for dense, a checkpoint densified it (2.1 GB
    for vrp-agent's order view)."""
    return isinstance(getattr(table, "inner", table), SparseTable)


class SparseQ:
    """Read-only Q of a sparse table, indexed like the dense (S, A) array by state rows.

    A frozen snapshot holds its own sorted (keys, values); a live view reads the table.
    """

    def __init__(self, n_states, n_actions, init, keys, vals, table: SparseTable | None = None):
        self.shape = (int(n_states), int(n_actions))
        self.init = float(init)
        self._keys, self._vals = keys, vals
        self._table = table
        self.ndim = 2
        self.dtype = np.dtype(np.float64)

    @classmethod
    def live(cls, table: SparseTable) -> SparseQ:
        return cls(table.n_states, table.n_actions, table.init, None, None, table)

    def items(self) -> tuple[np.ndarray, np.ndarray]:
        if self._table is not None:
            return self._table.items()
        return self._keys, self._vals

    def __getitem__(self, s) -> np.ndarray:
        if self._table is not None:
            if np.ndim(s) == 0:
                return self._table.rows(np.array([s]))[0]
            return self._table.rows(s)
        scalar = np.ndim(s) == 0
        s = np.atleast_1d(np.asarray(s, dtype=np.int64))
        A = self.shape[1]
        key = (s[:, None] * A + np.arange(A)[None, :]).reshape(-1)
        pos = np.searchsorted(self._keys, key)
        pos = np.minimum(pos, max(len(self._keys) - 1, 0))
        out = np.full(key.shape, self.init)
        if len(self._keys):
            hit = self._keys[pos] == key
            out[hit] = self._vals[pos[hit]]
        out = out.reshape(len(s), A)
        return out[0] if scalar else out

    def __array__(self, dtype=None, copy=None):
        keys, vals = self.items()
        q = np.full(self.shape, self.init)
        q.reshape(-1)[keys] = vals
        return q if dtype is None else q.astype(dtype)

    def reshape(self, *shape):
        return np.asarray(self).reshape(*shape)

    def copy(self) -> np.ndarray:
        return np.asarray(self)

    def max(self, axis=None):
        return np.asarray(self).max(axis=axis)

    def __len__(self) -> int:
        return self.shape[0]


def dense_bytes(n_states: int, n_actions: int, counts: bool = False) -> int:
    """Bytes a dense table (plus its visit counts when alpha decays) would take."""
    return int(n_states) * int(n_actions) * (16 if counts else 8)


class SparseVisitCounter:
    """``VisitCounter`` for state spaces too large for a dense count array.

    ``utility`` and ``coverage`` only need visited states (P(s) = 0 elsewhere), so it
    keeps counts of those alone; ``counts`` is the sorted (states, counts) pair.
    """

    def __init__(self, n_states: int):
        self.n_states = int(n_states)
        self.h = PackedHash(init=0.0)
        self.seen_h = PackedHash(init=0.0)
        self.total = 0

    def add(self, s: np.ndarray, s2: np.ndarray | None = None) -> None:
        s = np.asarray(s, dtype=np.int64)
        slots = self.h.insert(s)  # may grow the arrays: index them afterwards
        np.add.at(self.h.vals, slots, 1.0)
        self.seen_h.insert(s)
        if s2 is not None:
            self.seen_h.insert(np.asarray(s2, dtype=np.int64))
        self.total += len(s)

    def utility(self, table) -> float:
        """Eq. 3.18 over the visited states (the only ones with P(s) > 0)."""
        states, counts = self.h.items()
        if self.total == 0 or states.size == 0:
            return 0.0
        return float(table.max(states) @ (counts / self.total))

    def coverage(self) -> float:
        return self.seen_h.size / self.n_states

    @property
    def counts(self) -> np.ndarray:
        states, counts = self.h.items()
        return np.stack([states, counts.astype(np.int64)])


# Dense tables above this many bytes are built sparse when the backend is 'auto'.
DEFAULT_BUDGET_MIB = 512.0


def make_table(
    kind: str,
    n_states: int,
    n_actions: int,
    *,
    init: float = 0.0,
    counts: bool = False,
    budget_mib: float = DEFAULT_BUDGET_MIB,
):
    """The value table of backend ``kind`` (dense, sparse or auto), refused up front with
    the estimated memory and the alternative when it cannot be built."""
    from gpp.learning.tables import DenseTable
    from gpp.params import ParamError

    entries = int(n_states) * int(n_actions)
    need = dense_bytes(n_states, n_actions, counts)
    budget = budget_mib * 2**20
    if kind == "auto":
        kind = "dense" if need <= budget else "sparse"
    if kind == "dense":
        if need > budget:
            raise ParamError(
                f"a dense table of {n_states:.4g} states x {n_actions} actions needs "
                f"{need / 2**20:.4g} MiB (budget {budget_mib:g} MiB): use table=sparse "
                "(or table_budget to raise the budget)"
            )
        return DenseTable(n_states, n_actions, init=init)
    if kind == "sparse":
        if entries >= 2**63:
            raise ParamError(
                f"{n_states:.4g} states x {n_actions} actions do not fit in int64 sparse "
                "keys: use the agent-centric view (problem vrp-agent) or lower c, n or m"
            )
        return SparseTable(n_states, n_actions, init=init)
    raise ParamError(f"parameter 'table' = {kind!r} must be one of dense, sparse, auto")
