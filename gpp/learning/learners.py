"""Tabular TD learners: SMDP-Q (Eq. 4.7), Watkins Q(lambda) and SARSA(lambda).

Every learner has one shape: ``update(batch) -> stats`` consumes a ``Transitions`` batch,
``snapshot() -> PolicySnapshot`` publishes the greedy values with a version that only
increases, and ``state_dict()`` / ``load_state_dict()`` round-trip everything exactly
(table, visit counts, eligibility traces, SARSA's pending rows, version). The three
algorithms differ only in ``_wave`` (the update rule) and in how they keep traces.

Order of updates (the collision semantics). Rows of one episode are applied strictly in
their order. To vectorise across episodes, a batch is cut into *waves*: wave j holds the
j-th row (in this batch) of every episode in it, and waves are applied one after another.
Within a wave, every row reads the table as it was at the start of the wave (as if the
episodes had acted in parallel). With one episode per batch this is exactly the plain
sequential algorithm. When several increments of one wave hit the same (s, a) (two
episodes updating the same pair, or overlapping traces), each ``beta_i * delta_i`` with
step ``beta_i = alpha(s, a) * e_i`` (e_i = 1 for one-step updates), they are combined as

    Q(s, a) += (1 - prod_i (1 - beta_i)) * (sum_i beta_i delta_i) / (sum_i beta_i)

i.e. the effective step of applying the c updates one after another toward their fixed
targets, ``1 - (1 - alpha)^c`` toward the mean target when the steps are equal. A single
increment is applied as ``beta * delta`` exactly. The combined step never exceeds a full
step, so many episodes in one state cannot blow up the step size.

Step size. ``alpha`` is constant when ``alpha_d == 0``. Otherwise it decays with the
visit count of each pair: ``alpha(s, a) = alpha / (1 + alpha_d * n(s, a))`` where
``n(s, a)`` counts the earlier updates in which (s, a) was the decision being updated
(Table 4.4's "learning decay rate" alpha_d in (0, 1]). Trace updates of older pairs use
their own alpha(s, a).

Bootstrapping. A terminated row does not bootstrap; a truncated one does (the timeout is
not part of the MDP). An SMDP row of duration k is discounted by gamma**k, k real (in
units of dt: continuous-time options end between steps), both in the bootstrap and in the
trace decay (gamma**k) * lambda; MDP rows have k = 1, so the same code serves both views.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gpp import kernels
from gpp.learning.human import HumanChannel
from gpp.learning.shaping import Shaper
from gpp.learning.sparse import SparseTable, is_sparse_table
from gpp.learning.tables import DenseTable, ValueTable
from gpp.transitions import Transitions

# Episode keys combine the actor id and the episode id (unique within one actor).
_ACTOR_SHIFT = 40


def episode_keys(episode: np.ndarray, actor: int) -> np.ndarray:
    """Globally unique int64 episode keys: ``actor << 40 | episode``."""
    if not 0 <= actor < (1 << 22):
        raise ValueError(f"actor id {actor} must be in [0, 2**22)")
    return (np.int64(actor) << _ACTOR_SHIFT) | episode.astype(np.int64)


@dataclass
class PolicySnapshot:
    """What actors act on: a version, the Q array (S, A) and metadata."""

    version: int
    q: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)


def stable_order(key: np.ndarray, bound: int) -> tuple[np.ndarray, np.ndarray]:
    """(order, key[order]) of ``np.argsort(key, kind="stable")`` for keys in [0, bound).

    Each key is packed with its row index into one int64 and the packed values sorted
    (they are distinct, so any sort gives the stable order): numpy's plain sort of int64
    is vectorised and took a third of the time of the stable argsort (148 us for 1024
    keys), which was the largest single cost of a batch update.
    """
    n = len(key)
    if n == 0 or bound * n >= 1 << 62:
        order = np.argsort(key, kind="stable")
        return order, key[order]
    packed = np.sort(key.astype(np.int64) * n + np.arange(n))
    ks, order = np.divmod(packed, n)
    return order, ks


def _distinct_small(values: np.ndarray) -> bool:
    """Whether ``values`` (int64) are all distinct, decided without sorting when they
    span a range not much wider than their number (a rollout step's episode ids do)."""
    n = len(values)
    lo, hi = int(values.min()), int(values.max())
    if hi - lo >= 64 * n + 1024:
        return len(np.unique(values)) == n
    return int(np.bincount(values - lo).max()) <= 1


def waves(episode: np.ndarray) -> list[np.ndarray]:
    """Row indices grouped into waves (see the module docstring), each in row order."""
    n = len(episode)
    if n == 0:
        return []
    rows = np.arange(n)
    # One row per episode (a batch of one rollout step): a single wave.
    if _distinct_small(episode):
        return [rows]
    order = np.argsort(episode, kind="stable")
    ek = episode[order]
    new = np.empty(n, dtype=bool)
    new[0] = True
    np.not_equal(ek[1:], ek[:-1], out=new[1:])
    if new.all():  # one row per episode: a single wave
        return [rows]
    start = np.maximum.accumulate(np.where(new, rows, 0))
    rank = np.empty(n, dtype=np.int64)
    rank[order] = rows - start
    o = np.argsort(rank, kind="stable")
    ro = rank[o]
    bounds = np.flatnonzero(ro[1:] != ro[:-1]) + 1
    return np.split(o, bounds)


_BELOW_ONE = np.nextafter(1.0, 0.0)


def _add_distinct(table: ValueTable, key: np.ndarray, value: np.ndarray) -> None:
    """Q += value at distinct flat keys: the table's fast path when it has one (the same
    floats as ``add``, whose ``np.add.at`` costs several times more)."""
    add = getattr(table, "add_unique", None)
    if add is not None:
        add(key, value)
    else:
        table.add(key // table.n_actions, key % table.n_actions, value)


def combined_add(
    table: ValueTable,
    s: np.ndarray,
    a: np.ndarray,
    beta: np.ndarray,
    delta: np.ndarray,
    key: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Add ``beta * delta`` to Q(s, a), combining duplicates as in the module docstring.

    ``key``: the flat keys ``s * n_actions + a`` if the caller has them. Returns the
    distinct keys written and how often each occurred (None: every key once).
    """
    n = len(s)
    if key is None:
        key = np.asarray(s, np.int64) * table.n_actions + a
    if n == 0:
        return key, None
    order, ks = stable_order(key, table.n_states * table.n_actions)
    new = np.empty(n, dtype=bool)
    new[0] = True
    np.not_equal(ks[1:], ks[:-1], out=new[1:])
    if new.all():
        _add_distinct(table, key, beta * delta)
        return key, None
    gid = np.cumsum(new) - 1
    m = int(gid[-1]) + 1
    b, d = beta[order], delta[order]
    value = np.bincount(gid, b * d, minlength=m)  # sum_i beta_i delta_i per key
    cnt = np.bincount(gid, minlength=m)
    # Only keys hit more than once need the combined step: the logarithms of the others'
    # rows (most of them) would be thrown away. Bincounts over the rows of those keys
    # alone add the same terms in the same order.
    dup = cnt > 1
    multi = np.flatnonzero(dup)
    if multi.size:
        rows = dup[gid]
        sub = (np.cumsum(dup) - 1)[gid[rows]]
        bm = b[rows]
        s0 = np.bincount(sub, bm, minlength=multi.size)
        # beta >= 1 means a full step; capping just below 1 keeps log1p finite.
        logs = np.bincount(sub, np.log1p(-np.minimum(bm, _BELOW_ONE)), minlength=multi.size)
        value[multi] = -np.expm1(logs) * value[multi] / s0  # s0 > 0: every beta > 0
    uniq = ks[new]
    _add_distinct(table, uniq, value)
    return uniq, cnt


class Learner:
    """Shared machinery: shaping, step sizes, waves, human input, snapshots, checkpoints."""

    kind = "base"

    def __init__(
        self,
        n_states: int,
        n_actions: int,
        *,
        alpha: float = 0.1,
        alpha_d: float = 0.0,
        gamma: float = 0.99,
        init: float = 0.0,
        table: ValueTable | None = None,
        shaper: Shaper | None = None,
        human: HumanChannel | None = None,
    ):
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"alpha = {alpha} must be in (0, 1]")
        if not 0.0 <= alpha_d <= 1.0:
            raise ValueError(f"alpha_d = {alpha_d} must be in [0, 1]")
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma = {gamma} must be in (0, 1]")
        self.n_states, self.n_actions = int(n_states), int(n_actions)
        self.alpha, self.alpha_d, self.gamma = float(alpha), float(alpha_d), float(gamma)
        self.table: ValueTable = table or DenseTable(n_states, n_actions, init=init)
        self.shaper = shaper or Shaper(gamma)
        self.human = human or HumanChannel(n_states, n_actions)
        # Visit counts exist only when alpha decays (they double the memory); a sparse
        # value table gets sparse counts, so neither grows with the state space.
        self.counts: np.ndarray | SparseTable | None = None
        if alpha_d > 0:
            if is_sparse_table(self.table):
                self.counts = SparseTable(n_states, n_actions)
            else:
                self.counts = np.zeros((n_states, n_actions), dtype=np.int64)
        self.version = 0
        self.total_updates = 0

    # -- step sizes ---------------------------------------------------------------------------
    def _alpha(self, s: np.ndarray, a: np.ndarray) -> np.ndarray | float:
        if self.counts is None:
            return self.alpha
        if isinstance(self.counts, SparseTable):
            # Counts are whole numbers far below 2**53: the same float as the int64 count.
            return self.alpha / (1.0 + self.alpha_d * self.counts.get(s, a))
        return self.alpha / (1.0 + self.alpha_d * self.counts[s, a])

    def _count(self, s: np.ndarray, a: np.ndarray) -> None:
        if isinstance(self.counts, SparseTable):
            self.counts.add(s, a, np.ones(len(s)))
        elif self.counts is not None:
            np.add.at(self.counts, (s, a), 1)

    def _bootstrap_max(self, s2: np.ndarray, k: np.ndarray, terminated: np.ndarray):
        return np.where(terminated, 0.0, np.power(self.gamma, k) * self.table.max(s2))

    # -- the public shape ---------------------------------------------------------------------
    def update(self, batch: Transitions, actor: int = 0) -> dict[str, float]:
        """Apply queued human input, then learn from ``batch`` (rows of one actor).

        Returns ``updates`` (Q updates made), ``td_mean_abs``, ``td_max_abs``, ``version``.
        """
        self.apply_human()
        n = len(batch)
        if n == 0:
            return {"updates": 0, "td_mean_abs": 0.0, "td_max_abs": 0.0, "version": self.version}
        self.human.record(actor, batch.s, batch.a)
        r = self.shaper.shape(batch)
        ep = episode_keys(batch.episode, actor)
        td_sum, td_max, count = 0.0, 0.0, 0
        for idx in waves(ep):
            td = self._wave(idx, batch, r, ep)
            if td.size:
                atd = np.abs(td)
                td_sum += float(atd.sum())
                td_max = max(td_max, float(atd.max()))
                count += td.size
        self.total_updates += count
        self.version += 1
        return {
            "updates": count,
            "td_mean_abs": td_sum / count if count else 0.0,
            "td_max_abs": td_max,
            "version": self.version,
        }

    def apply_human(self) -> int:
        """Apply queued human feedback and advice now; returns the number of Q changes."""
        fb, adv = self.human.drain()
        changed = 0
        for s, a, delta in fb:
            self.table.add(s, a, delta)
            changed += len(s)
        if adv is not None:
            self.shaper.set_advice(*adv)
        if fb or adv is not None:
            self.version += 1
        return changed

    def snapshot(self, copy: bool = True) -> PolicySnapshot:
        """The current values; ``copy=False`` gives a read-only view for in-process actors."""
        q = self.table.snapshot() if copy else self.table.view()
        meta = {
            "learner": self.kind,
            "gamma": self.gamma,
            "updates": self.total_updates,
            "n_states": self.n_states,
            "n_actions": self.n_actions,
        }
        return PolicySnapshot(self.version, q, meta)

    def _wave(self, idx: np.ndarray, b: Transitions, r: np.ndarray, ep: np.ndarray):
        raise NotImplementedError

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, np.ndarray]:
        """Everything needed to resume bit for bit, as numpy arrays (0-d for scalars)."""
        out = {
            "version": np.int64(self.version),
            "total_updates": np.int64(self.total_updates),
        }
        if is_sparse_table(self.table):
            # Only the stored entries: a sparse table's checkpoint grows with what was
            # learned, not with the state space.
            out["q.keys"], out["q.values"] = self.table.items()
        else:
            out["q"] = self.table.snapshot()
        if isinstance(self.counts, SparseTable):
            out["counts.keys"], out["counts.values"] = self.counts.items()
        elif self.counts is not None:
            out["counts"] = self.counts.copy()
        for k, v in self.shaper.state_dict().items():
            out[f"shaper.{k}"] = np.asarray(v)
        return out

    def load_state_dict(self, d: dict[str, np.ndarray]) -> None:
        """Restore from ``state_dict()`` output (of a learner built with the same settings)."""
        if "q.keys" in d:
            if not is_sparse_table(self.table):
                raise ValueError("checkpoint holds a sparse table: build the learner sparse")
            self.table.load_items(d["q.keys"], d["q.values"])
        else:
            self.table.load(d["q"])
        self.version = int(d["version"])
        self.total_updates = int(d["total_updates"])
        if isinstance(self.counts, SparseTable):
            if "counts.keys" in d:
                self.counts.load_items(d["counts.keys"], d["counts.values"])
            else:
                self.counts.load(d["counts"])
        elif self.counts is not None:
            self.counts[...] = d["counts"]
        self.shaper.load_state_dict(
            {k[len("shaper.") :]: v for k, v in d.items() if k.startswith("shaper.")}
        )

    @property
    def nbytes(self) -> int:
        """Memory held by the learner's arrays (table, counts, traces, history)."""
        n = self.table.nbytes + self.human.nbytes
        if self.counts is not None:  # a numpy array or a SparseTable: both have nbytes
            n += self.counts.nbytes
        return int(n)


class SMDPQ(Learner):
    """SMDP Q-learning (Eq. 4.7, Alg. 4.1): ``Q += alpha (r + gamma**k max Q(s2) - Q)``.

    With k = 1 this is one-step Q-learning (Eq. 3.17, Alg. 3.2).
    """

    kind = "smdp_q"

    def _wave(self, idx, b, r, ep):
        if len(idx) == len(b) and (fused := self._fused_wave(b, r)) is not None:
            return fused
        s, a = b.s[idx], b.a[idx]
        delta = r[idx] + self._bootstrap_max(b.s2[idx], b.k[idx], b.terminated[idx])
        delta -= self.table.get(s, a)
        if not isinstance(self.counts, np.ndarray):
            alpha = np.broadcast_to(self._alpha(s, a), delta.shape)
            combined_add(self.table, s, a, alpha, delta)
            self._count(s, a)
            return delta
        # Dense visit counts (the vrp preset's decaying alpha): the flat keys serve the
        # step sizes, the write and the counts, and the counts are raised once per
        # distinct key by its multiplicity (the integers np.add.at would give).
        counts = self.counts.reshape(-1)
        key = s * self.n_actions + a
        alpha = self.alpha / (1.0 + self.alpha_d * counts.take(key))
        uniq, cnt = combined_add(self.table, s, a, alpha, delta, key)
        counts[uniq] += 1 if cnt is None else cnt
        return delta

    def _fused_wave(self, b: Transitions, r: np.ndarray) -> np.ndarray | None:
        """The dense path above in two compiled passes around numpy's sort
        (``gpp.kernels.smdp_targets``, ``smdp_groups``), or None where it does not apply:
        sparse tables or counts, keys too large to pack with a row number, or the
        kernels not loaded in this process (a learner never compiles them itself: that
        took 20-26 s on a fresh machine; ``gpp.train.build_learner`` loads them from
        numba's cache). The same floats as the numpy path (tests/test_fast_paths.py)."""
        q, counts, n = getattr(self.table, "q", None), self.counts, len(b)
        bits = max(n - 1, 1).bit_length()
        if (
            not isinstance(counts, np.ndarray)
            or not isinstance(q, np.ndarray)
            or q.dtype != np.float64
            or not q.flags.c_contiguous
            or self.n_states * self.n_actions >= 1 << (62 - bits)
            or not kernels.ready("smdp_targets", "smdp_groups")
        ):
            return None
        fw, iw, packed = np.empty((n, 5)), np.empty((n, 3), np.int64), np.empty(n, np.int64)
        kernels.smdp_targets(
            q, counts.reshape(-1), np.asarray(b.s, np.int64), np.asarray(b.a, np.int64),
            np.asarray(r, np.float64), np.asarray(b.s2, np.int64),
            np.power(self.gamma, b.k),  # numpy's pow (its last bits), as _bootstrap_max
            np.asarray(b.terminated, np.bool_), float(self.alpha), float(self.alpha_d),
            bits, fw, packed,
        )  # fmt: skip
        packed.sort()
        m, g, t = kernels.smdp_groups(packed, bits, fw, iw)
        uniq, cnt, value = iw[:m, 0], iw[:m, 1], fw[:m, 1].copy()
        if g:  # as combined_add: (1 - prod(1 - beta)) times the betas' weighted mean
            logs = np.bincount(iw[:t, 2], np.log1p(-np.minimum(fw[:t, 3], _BELOW_ONE)), minlength=g)
            multi = np.flatnonzero(cnt > 1)
            value[multi] = -np.expm1(logs) * value[multi] / fw[:g, 2]
        _add_distinct(self.table, uniq, value)
        counts.reshape(-1)[uniq] += cnt
        return fw[:, 0].copy()


class TraceLearner(Learner):
    """Eligibility traces kept per episode in bounded buffers, shared by Q(lambda)/SARSA.

    Each live episode owns a slot: up to ``max_trace`` entries (s, a, e) with distinct
    (s, a). ``replacing`` sets e(s, a) = 1 on a visit, otherwise it is accumulated (+1).
    Other actions of the visited state are left alone. After a decision of duration k the
    traces decay by ``(gamma**k) * lambda``; entries below ``trace_min`` are dropped, and
    when a buffer is full the entry with the smallest |e| is overwritten. Slots are freed
    when an episode ends; at most ``max_episodes`` are live (the least recently used is
    evicted, which only truncates that episode's traces). Memory:
    ``max_episodes * max_trace * 20`` bytes at most.
    """

    def __init__(
        self,
        n_states: int,
        n_actions: int,
        *,
        lambda_: float = 0.8,
        traces: str = "replacing",
        trace_min: float = 1e-4,
        max_trace: int = 128,
        max_episodes: int = 4096,
        **kw,
    ):
        super().__init__(n_states, n_actions, **kw)
        if not 0.0 <= lambda_ <= 1.0:
            raise ValueError(f"lambda = {lambda_} must be in [0, 1]")
        if traces not in ("replacing", "accumulating"):
            raise ValueError(f"traces = {traces!r} must be 'replacing' or 'accumulating'")
        self.lambda_ = float(lambda_)
        self.replacing = traces == "replacing"
        self.trace_min = float(trace_min)
        gl = self.gamma * self.lambda_
        # No point keeping more entries than can stay above trace_min.
        need = 1 if gl == 0 else (max_trace if gl >= 1 else math.log(trace_min) / math.log(gl))
        self.max_trace = int(max(1, min(max_trace, math.ceil(need) + 1)))
        self.max_episodes = int(max_episodes)
        self._slot_of: dict[int, int] = {}
        self._grow(0, min(16, self.max_episodes))
        self._clock = 0

    # -- slots ----------------------------------------------------------------------------------
    def _grow(self, old: int, new: int) -> None:
        L = self.max_trace

        def ext(arr, shape, fill, dtype):
            out = np.full(shape, fill, dtype=dtype)
            if old:
                out[:old] = arr[:old]
            return out

        g = getattr
        self.ts = ext(g(self, "ts", None), (new, L), 0, np.int64)
        self.ta = ext(g(self, "ta", None), (new, L), 0, np.int64)
        self.te = ext(g(self, "te", None), (new, L), 0.0, np.float64)
        self.pdecay = ext(g(self, "pdecay", None), new, 0.0, np.float64)
        self.slot_key = ext(g(self, "slot_key", None), new, -1, np.int64)
        # Free slots, popped from the end: lowest index first, for reproducible layouts.
        self._free = [i for i in range(new - 1, -1, -1) if self.slot_key[i] < 0]
        self.last_used = ext(g(self, "last_used", None), new, -1, np.int64)
        self._grow_extra(old, new, ext)

    def _grow_extra(self, old, new, ext) -> None:
        pass

    def _slots(self, keys: np.ndarray) -> np.ndarray:
        """Slot index of every episode key, opening slots for new episodes."""
        uniq, inv = np.unique(keys, return_inverse=True)
        out = np.empty(len(uniq), dtype=np.int64)
        for i, k in enumerate(uniq.tolist()):
            slot = self._slot_of.get(k)
            if slot is None:
                slot = self._open(k)
            out[i] = slot
        self._clock += 1
        self.last_used[out] = self._clock
        return out[inv]

    def _open(self, key: int) -> int:
        if not self._free:
            n = len(self.slot_key)
            if n < self.max_episodes:
                self._grow(n, min(2 * n, self.max_episodes))
            else:
                self._release(np.array([int(np.argmin(self.last_used))]))
        slot = self._free.pop()
        self.slot_key[slot] = key
        self._slot_of[key] = slot
        return slot

    def _release(self, slots: np.ndarray) -> None:
        for slot, k in zip(slots.tolist(), self.slot_key[slots].tolist(), strict=True):
            if k >= 0:
                del self._slot_of[k]
                self._free.append(slot)
        self.slot_key[slots] = -1
        self.te[slots] = 0.0
        self.pdecay[slots] = 0.0
        self.last_used[slots] = -1

    # -- one trace step for a set of distinct episodes -------------------------------------------
    def _trace_step(self, sl, s, a, delta, factor, k) -> None:
        """Decay by ``factor``, visit (s, a), then Q += alpha e delta over each trace."""
        te = self.te[sl] * factor[:, None]
        te[np.abs(te) < self.trace_min] = 0.0
        ts, ta = self.ts[sl], self.ta[sl]
        match = (ts == s[:, None]) & (ta == a[:, None]) & (te != 0.0)
        found = match.any(axis=1)
        pos = np.where(found, match.argmax(axis=1), np.abs(te).argmin(axis=1))
        rows = np.arange(len(sl))
        old = np.where(found, te[rows, pos], 0.0)
        te[rows, pos] = 1.0 if self.replacing else old + 1.0
        ts[rows, pos] = s
        ta[rows, pos] = a
        self.te[sl], self.ts[sl], self.ta[sl] = te, ts, ta

        live = te != 0.0
        es, ea = ts[live], ta[live]
        beta = self._alpha(es, ea) * te[live]
        d = np.broadcast_to(delta[:, None], te.shape)[live]
        if len(sl) == 1:  # one episode: its entries are distinct pairs
            self.table.add(es, ea, beta * d)
        else:
            combined_add(self.table, es, ea, beta, d)
        self._count(s, a)
        self.pdecay[sl] = np.power(self.gamma, k) * self.lambda_

    # -- checkpoints -----------------------------------------------------------------------------
    _SLOT_ARRAYS = ("ts", "ta", "te", "pdecay", "slot_key", "last_used")

    def state_dict(self) -> dict[str, np.ndarray]:
        out = super().state_dict()
        for name in self._SLOT_ARRAYS:
            out[f"trace.{name}"] = getattr(self, name).copy()
        out["trace.clock"] = np.int64(self._clock)
        out["trace.free"] = np.array(self._free, dtype=np.int64)
        return out

    def load_state_dict(self, d: dict[str, np.ndarray]) -> None:
        super().load_state_dict(d)
        for name in self._SLOT_ARRAYS:
            setattr(self, name, np.array(d[f"trace.{name}"]))
        if "p_k" in self._SLOT_ARRAYS:  # checkpoints before continuous time stored int k
            self.p_k = self.p_k.astype(np.float64)
        self._clock = int(d["trace.clock"])
        self._slot_of = {int(k): i for i, k in enumerate(self.slot_key.tolist()) if k >= 0}
        self._free = [int(i) for i in d["trace.free"]]

    @property
    def nbytes(self) -> int:
        extra = sum(getattr(self, n).nbytes for n in self._SLOT_ARRAYS)
        return int(super().nbytes + extra)

    @property
    def live_episodes(self) -> int:
        return len(self._slot_of)


class QLambda(TraceLearner):
    """Watkins Q(lambda): off-policy traces, cut after an exploratory action.

    ``cut`` says what counts as exploratory for the trace cut before row t+1:
    'actor' - the batch's ``greedy`` flag is false (greedy w.r.t. the snapshot the actor
    acted on); 'learner' - Q(s, a) < max_b Q(s, b) in the learner's own table at the time
    the row is applied (ties count as greedy, as in Sutton and Barto); 'both' (default) -
    either. The TD error always bootstraps on max_a Q(s2, a) (Eq. 3.17).
    """

    kind = "q_lambda"

    def __init__(self, n_states, n_actions, *, cut: str = "both", **kw):
        super().__init__(n_states, n_actions, **kw)
        if cut not in ("actor", "learner", "both"):
            raise ValueError(f"cut = {cut!r} must be 'actor', 'learner' or 'both'")
        self.cut = cut

    def _wave(self, idx, b, r, ep):
        sl = self._slots(ep[idx])
        s, a, k = b.s[idx], b.a[idx], b.k[idx]
        q_sa = self.table.get(s, a)
        explore = np.zeros(len(idx), dtype=bool)
        if self.cut in ("actor", "both"):
            explore |= ~b.greedy[idx]
        if self.cut in ("learner", "both"):
            explore |= q_sa < self.table.max(s)
        factor = np.where(explore, 0.0, self.pdecay[sl])
        delta = r[idx] + self._bootstrap_max(b.s2[idx], k, b.terminated[idx]) - q_sa
        self._trace_step(sl, s, a, delta, factor, k)
        ended = b.terminated[idx] | b.truncated[idx]
        if ended.any():
            self._release(sl[ended])
        return delta


class SarsaLambda(TraceLearner):
    """SARSA(lambda): on-policy, bootstraps on Q(s2, a2) with a2 the episode's next action.

    A row is only applied once its successor arrives (possibly in a later batch); until
    then it waits in the episode's slot (``pending``). A terminated row does not bootstrap;
    a truncated row has no next action, so it bootstraps on max_a Q(s2, a) (the greedy
    action's value).
    """

    kind = "sarsa_lambda"
    _PENDING = ("p_has", "p_s", "p_a", "p_r", "p_k", "p_s2")
    _SLOT_ARRAYS = TraceLearner._SLOT_ARRAYS + _PENDING

    def _grow_extra(self, old, new, ext) -> None:
        g = getattr
        self.p_has = ext(g(self, "p_has", None), new, False, np.bool_)
        self.p_s = ext(g(self, "p_s", None), new, 0, np.int64)
        self.p_a = ext(g(self, "p_a", None), new, 0, np.int64)
        self.p_r = ext(g(self, "p_r", None), new, 0.0, np.float64)
        self.p_k = ext(g(self, "p_k", None), new, 0.0, np.float64)  # real in continuous time
        self.p_s2 = ext(g(self, "p_s2", None), new, 0, np.int64)

    def _release(self, slots: np.ndarray) -> None:
        super()._release(slots)
        self.p_has[slots] = False

    def _wave(self, idx, b, r, ep):
        sl = self._slots(ep[idx])
        s, a, k = b.s[idx], b.a[idx], b.k[idx]
        tds = []
        hp = self.p_has[sl]
        if hp.any():
            ps = sl[hp]
            qs, qa, qk = self.p_s[ps], self.p_a[ps], self.p_k[ps]
            d = self.p_r[ps] + np.power(self.gamma, qk) * self.table.get(self.p_s2[ps], a[hp])
            d -= self.table.get(qs, qa)
            self._trace_step(ps, qs, qa, d, self.pdecay[ps], qk)
            self.p_has[ps] = False
            tds.append(d)
        ended = b.terminated[idx] | b.truncated[idx]
        if ended.any():
            es = sl[ended]
            e_idx = idx[ended]
            se, ae = s[ended], a[ended]
            d = r[e_idx] + self._bootstrap_max(b.s2[e_idx], k[ended], b.terminated[e_idx])
            d -= self.table.get(se, ae)
            self._trace_step(es, se, ae, d, self.pdecay[es], k[ended])
            self._release(es)
            tds.append(d)
        keep = ~ended
        if keep.any():
            ks = sl[keep]
            self.p_has[ks] = True
            self.p_s[ks], self.p_a[ks] = s[keep], a[keep]
            self.p_r[ks], self.p_k[ks] = r[idx[keep]], k[keep]
            self.p_s2[ks] = b.s2[idx[keep]]
        return np.concatenate(tds) if tds else np.empty(0)

    @property
    def pending(self) -> int:
        """Rows waiting for their successor."""
        return int(self.p_has.sum())


LEARNERS = {"q_lambda": QLambda, "sarsa_lambda": SarsaLambda, "smdp_q": SMDPQ}


def make_learner(kind: str, n_states: int, n_actions: int, **kw) -> Learner:
    """Build a learner by name; trace options are ignored by ``smdp_q``."""
    if kind not in LEARNERS:
        raise ValueError(f"unknown learner '{kind}': must be one of {', '.join(LEARNERS)}")
    if kind == "smdp_q":
        for name in ("lambda_", "traces", "trace_min", "max_trace", "max_episodes", "cut"):
            kw.pop(name, None)
    if kind == "sarsa_lambda":
        kw.pop("cut", None)
    return LEARNERS[kind](n_states, n_actions, **kw)
