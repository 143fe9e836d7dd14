"""Policy snapshots as a chain of deltas with keyframes, dense or sparse.

The learner (``SnapshotDiffer``) sends each broadcast as one link of a chain: the entries
that changed since its previous broadcast (``prev`` -> ``version``), so a link stays the
size of one broadcast period's writes however large the table and however long the run.
(Until 2026-12-15 deltas went against the last keyframe and grew with the visited part of
the table: a third of the learner's time went to packing them.) A keyframe, the whole
table, is sent instead when a link would be over ``delta_share`` of it, and after the
links since the last keyframe carried ``keyframe_ratio`` keyframes' worth of bytes.

A keyframe travels dense (``q``, S*A float64) or sparse (``q_keys``, the packed keys
s * n_actions + a of the entries that differ from ``init``, sorted, and ``q_values``),
whichever is smaller; a sparse table (``gpp.learning.sparse``) always sends its stored
entries, so a table too large to make dense can be broadcast and adopted.

An actor (``SnapshotAssembler``) applies a link only to the table of exactly ``prev``:
one that missed a link (a latest-wins channel dropped it) sets ``needs_resync`` and asks
the learner's queryable, whose reply is a keyframe of the newest version; the learner
broadcasts before it replies, so the reply's version is the chain's head and the next link
applies to it. The assembler holds a dense array up to ``dense_budget`` bytes, else a
``SparseTable`` (its ``view()`` is what the policy reads). Values are copied, never
recomputed, so the rebuilt table is bit for bit the learner's.

The assembler adopts only what is consistent with what it has: messages from the learner
it set up with (``learner_id``, a random id per learner process) and versions at most
``window`` ahead of its own. Before that check one forged snapshot with version 2**62 froze
every actor on the forger's table (no real version was newer again), and a forged
``final`` made actors exit 0. A jump beyond the window is not adopted but sets
``needs_resync``: the caller asks the learner's queryable, whose answer is adopted as the
consistency check (``trusted=True``), so a real jump (an actor that was stopped for a long
time) costs one query and a forged one changes nothing. A forged link that passes both
checks is overwritten at the next real link: its ``prev`` is the real head, not the
forged version, so the actor resynchronises. Refusals are counted by reason.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from fleet_wire.protocol import SnapshotMessage, index_dtype
from gpp.learning.sparse import SparseTable

# A link is sent while it is below this share of the keyframe's bytes.
DELTA_SHARE = 0.5
# A keyframe after the links since the last one carried this many keyframes of bytes: the
# keyframes then cost at most a fifth of the snapshot traffic, and a subscriber that
# cannot query recovers within that much.
KEYFRAME_RATIO = 4.0
# Receivers hold a dense array up to this size (a row lookup is one index), sparse beyond;
# the same default as the learner's table backend (gpp.learning.sparse.DEFAULT_BUDGET_MIB).
DENSE_BUDGET = 512 * 2**20


def is_sparse(q) -> bool:
    """A sparse Q (``SparseQ``: ``items()`` of packed keys and values), not an ndarray."""
    return not isinstance(q, np.ndarray) and hasattr(q, "items")


def take(q, keys: np.ndarray) -> np.ndarray:
    """Values of flat entries ``keys`` (s * A + a) of a dense or sparse Q."""
    if isinstance(q, np.ndarray):
        return q.reshape(-1)[keys]
    A = q.shape[1]
    return q[keys // A][np.arange(len(keys)), keys % A] if len(keys) else np.zeros(0)


class SnapshotDiffer:
    """Learner side: turns the current table into keyframe or link ``SnapshotMessage``s.

    It keeps a reference copy of the table as last broadcast (what the actors hold): a
    dense array, or a ``SparseTable`` for a sparse learner table.
    """

    def __init__(
        self,
        shape: tuple[int, int],
        delta_share: float = DELTA_SHARE,
        *,
        init: float = 0.0,
        keyframe_ratio: float = KEYFRAME_RATIO,
    ):
        self.shape = (int(shape[0]), int(shape[1]))
        self.delta_share, self.keyframe_ratio = float(delta_share), float(keyframe_ratio)
        self.init = float(init)
        self.size = self.shape[0] * self.shape[1]
        self._entry_bytes = index_dtype(self.size).itemsize + 8
        self.head: int | None = None  # version of the last broadcast
        self.key_version: int | None = None  # version of the last keyframe
        self._ref = None  # the table at ``head``
        self.chain_bytes = 0  # bytes of the links since the last keyframe
        self.full_sent = self.delta_sent = 0
        # (flat keys, values) the last broadcast changed against the one before, whether
        # it went out as a link or a keyframe; None when unknown (the first broadcast, a
        # sparse table that lost entries): a replica kept by them must be copied afresh.
        self.changes: tuple[np.ndarray, np.ndarray] | None = None

    def _full_bytes(self) -> int:
        """Bytes of a keyframe now (the dense bound; a sparse table's stored entries)."""
        if isinstance(self._ref, SparseTable):
            return max(self._ref.stored, 1) * self._entry_bytes
        return self.size * 8

    def _changes(self, q, touched: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
        """(keys, values) of the entries that differ from the reference, which is brought
        up to ``q``; None if a keyframe is needed (a sparse table lost entries)."""
        ref = self._ref
        if touched is not None:
            # Only entries written since the last broadcast can differ from it.
            cand = np.unique(np.asarray(touched, dtype=np.int64))
            vals = take(q, cand)
            old = take(ref, cand) if isinstance(ref, np.ndarray) else _sparse_get(ref, cand)
            keep = vals != old
            idx, vals = cand[keep], vals[keep]
        elif isinstance(ref, np.ndarray):
            flat = np.asarray(q).reshape(-1)
            idx = np.flatnonzero(flat != ref.reshape(-1))
            vals = flat[idx].copy()
        else:
            keys, cur = q.items()
            if int((ref.h.find(keys) >= 0).sum()) != ref.stored:
                return None  # entries were removed (a bulk load): start a new chain
            keep = cur != _sparse_get(ref, keys)
            idx, vals = keys[keep], cur[keep]
        if isinstance(ref, np.ndarray):
            ref.reshape(-1)[idx] = vals
        else:
            ref.put_distinct(idx, vals)
        return idx, vals

    def broadcast(
        self, q, version: int, touched: np.ndarray | None = None, **meta
    ) -> SnapshotMessage:
        """The message to broadcast for table ``q`` at ``version`` (keyframe or link).

        ``touched``: flat indices (s * A + a, repeats allowed) of every entry written since
        the previous broadcast, if the caller tracks them (None: the whole table is
        compared with the reference). At the head's own version (nothing new: a final, an
        ack) the message is an empty link from the head to itself.
        """
        version = int(version)
        self.changes = None
        if self._ref is not None and version == self.head:
            self.changes = (np.zeros(0, np.int64), np.zeros(0))
            return SnapshotMessage(
                version, self.key_version, self.shape, None, np.zeros(0, np.int64),
                np.zeros(0), prev=version, **meta,
            )  # fmt: skip
        if self._ref is not None and version > self.head:
            changes = self.changes = self._changes(q, touched)  # brings the ref up to q
            if changes is not None:
                idx, values = changes
                size = len(idx) * self._entry_bytes
                full = self._full_bytes()
                if (
                    size < self.delta_share * full
                    and self.chain_bytes + size < self.keyframe_ratio * full
                ):
                    prev, self.head = self.head, version
                    self.chain_bytes += size
                    self.delta_sent += 1
                    return SnapshotMessage(
                        version, self.key_version, self.shape, None, idx, values,
                        prev=prev, **meta,
                    )  # fmt: skip
        msg, self._ref = self._keyframe(q, version, meta, keep=True)
        self.head = self.key_version = version
        self.chain_bytes = 0
        self.full_sent += 1
        return msg

    def _keyframe(self, q, version: int, meta: dict, keep: bool):
        """(keyframe message of ``q`` at ``version``, a reference copy if ``keep``)."""
        if is_sparse(q):
            keys, vals = q.items()
            keys, vals = np.array(keys, np.int64), np.array(vals, np.float64)
            ref = None
            if keep:
                ref = SparseTable(*self.shape, init=self.init)
                ref.load_items(keys, vals)
            msg = SnapshotMessage(
                version, version, self.shape, q_keys=keys, q_values=vals, init=self.init, **meta
            )
            return msg, ref
        ref = np.array(q, dtype=np.float64, copy=True) if keep else np.asarray(q, np.float64)
        flat = ref.reshape(-1)
        keys = np.flatnonzero(flat != self.init)
        if len(keys) * self._entry_bytes < self.size * 8:
            # Mostly untouched (early in a run): the stored entries are smaller than q.
            msg = SnapshotMessage(
                version, version, self.shape,
                q_keys=keys, q_values=flat[keys].copy(), init=self.init, **meta,
            )  # fmt: skip
        else:
            msg = SnapshotMessage(version, version, self.shape, ref, **meta)
        return msg, (ref if keep else None)

    def reply(self, q, version: int, **meta) -> SnapshotMessage:
        """A query reply: a keyframe of ``q`` at ``version``. The caller broadcasts first,
        so that ``version`` is the chain's head and the next link applies to the reply;
        the chain is not restarted (the other actors keep following it)."""
        return self._keyframe(q, int(version), meta, keep=False)[0]


def _sparse_get(t: SparseTable, keys: np.ndarray) -> np.ndarray:
    A = t.n_actions
    return t.get(keys // A, keys % A)


# How far ahead of the adopted version a broadcast may be and still be adopted directly.
# The learner makes one version per applied batch (and per operator input); between two
# loops of an actor it moves a handful, so 2**16 is only exceeded by an actor that was
# stopped for a long while (then one query resynchronises it) or by a forged message.
VERSION_WINDOW = 1 << 16

REJECT_REASONS = (
    "foreign_learner",  # learner_id differs from the learner this actor set up with
    "version_jump",  # version (or base) beyond the adopted version + window
)


class SnapshotAssembler:
    """Actor side: applies messages in arrival order, returns the rebuilt table."""

    def __init__(
        self, window: int = VERSION_WINDOW, in_place: bool = False, dense_budget=DENSE_BUDGET
    ):
        # in_place: every link is applied to one working table, which is returned each
        # time (the previous result changes with it), at a cost that follows the link: a
        # copy of the table per message was a fifth of an actor's time (32 MB for vrp
        # 2x3). For a caller that acts only on the newest table, as an actor does.
        self.window, self.in_place = int(window), bool(in_place)
        self.dense_budget = int(dense_budget)
        self._work = None  # ndarray or SparseTable: the table of ``version``
        self.learner_id: int | None = None  # pinned by the first message adopted
        self.rejected: Counter[str] = Counter()
        self.last_rejected: str | None = None  # why the last ``apply`` refused, or None
        self.key_version: int | None = None  # version of the last keyframe adopted
        self.version = -1
        self.q = None  # what ``apply`` last returned
        self.missed_links = 0  # links whose ``prev`` was not the table held (resync asked)
        self.keyframes = self.links = 0  # adopted, by kind
        self.needs_resync = False

    @property
    def missed_keyframes(self) -> int:  # the name before chained links (stats readers)
        return self.missed_links

    def vet(self, msg: SnapshotMessage, *, trusted: bool = False) -> str | None:
        """Why ``msg`` must not be adopted (a ``REJECT_REASONS`` word), or None."""
        if self.learner_id is not None and msg.learner_id != self.learner_id:
            return "foreign_learner"
        if not trusted and self.version >= 0:
            if max(msg.version, msg.base) > self.version + self.window:
                return "version_jump"
        return None

    def _table(self, msg: SnapshotMessage):
        """A working table from a keyframe message (at ``msg.base``)."""
        S, A = msg.shape
        if msg.q is not None:
            return np.array(msg.q, dtype=np.float64, copy=True)
        if S * A * 8 <= self.dense_budget:
            q = np.full((S, A), msg.init)
            q.reshape(-1)[msg.q_keys] = msg.q_values
            return q
        t = SparseTable(S, A, init=msg.init)
        t.load_items(msg.q_keys, msg.q_values)
        return t

    def _out(self):
        """What the caller acts on: the working table (in place) or a copy of it."""
        w = self._work
        if isinstance(w, SparseTable):
            return w.view() if self.in_place else w.snapshot()
        return w if self.in_place else w.copy()

    def apply(self, msg: SnapshotMessage, *, trusted: bool = False):
        """The table of ``msg.version`` (an array, or a ``SparseQ`` for large sparse
        tables), or None if it is not newer, a link does not follow the table held (then
        ``needs_resync`` is True and the caller should query the learner) or the message is
        refused (``last_rejected`` says why; a version jump also asks for a resync).
        ``trusted``: a query reply from the learner, exempt from the window."""
        why = self.last_rejected = self.vet(msg, trusted=trusted)
        if why is not None:
            self.rejected[why] += 1
            if why == "version_jump":
                self.needs_resync = True
            return None
        if self.learner_id is None:
            self.learner_id = msg.learner_id
        if msg.version <= self.version:
            if trusted:
                self.needs_resync = False  # asked and answered: nothing newer to adopt
            return None
        if msg.is_delta:
            if self._work is None or msg.prev != self.version:
                self.missed_links += 1
                self.needs_resync = True
                return None
            if not self.in_place:
                self._work = self._work.copy()  # an array or a SparseTable
            self.links += 1
        else:
            self._work = self._table(msg)
            self.key_version = msg.base
            self.keyframes += 1
        if msg.index is not None and len(msg.index):
            w = self._work
            if isinstance(w, SparseTable):
                w.put_distinct(msg.index, msg.values)
            else:
                w.reshape(-1)[msg.index] = msg.values
        self.q, self.version = self._out(), msg.version
        self.needs_resync = False
        return self.q


class SnapshotBudget:
    """Snapshots larger than a configured budget are reported, never silent (issue 12).

    ``note`` returns a one-line warning with what to change the first time a keyframe or
    a link exceeds ``budget_bytes``, then again only once the largest has doubled.
    """

    def __init__(self, budget_bytes: float):
        self.budget = float(budget_bytes)
        self.largest = self.over = 0
        self.largest_kind = ""
        self._warned_at = 0.0
        self.warning: str | None = None  # the last warning given

    def note(self, nbytes: int, msg: SnapshotMessage) -> str | None:
        kind = "link" if msg.is_delta else "keyframe"
        if nbytes > self.largest:
            self.largest, self.largest_kind = int(nbytes), kind
        if self.budget <= 0 or nbytes <= self.budget:
            return None
        self.over += 1
        if nbytes < 2 * self._warned_at:
            return None
        self._warned_at = float(nbytes)
        S, A = msg.shape
        entries = (
            len(msg.index) if msg.is_delta else (S * A if msg.q is not None else len(msg.q_keys))
        )
        fix = (
            "broadcast more often (lower --snapshot-every / --snapshot-ms) so each link "
            "carries fewer writes"
            if msg.is_delta
            # A sparse keyframe is already only the stored entries: sparse is no remedy.
            else ("" if msg.q is None else "use table=sparse or ")
            + "a coarser state (fewer states x actions), or raise "
            "--snapshot-budget-mib if the actors' links can carry it"
        )
        self.warning = (
            f"learner: warning: a snapshot {kind} of {nbytes / 2**20:,.1f} MiB "
            f"({entries:,} entries) exceeds the {self.budget / 2**20:g} MiB snapshot budget: "
            f"every actor stalls while it decodes and adopts it; {fix}"
        )
        return self.warning

    def stats(self) -> dict:
        return {
            "snapshot_budget_bytes": self.budget,
            "snapshot_largest_bytes": self.largest,
            "snapshot_largest_kind": self.largest_kind,
            "snapshot_over_budget": self.over,
            "snapshot_warning": self.warning,
        }
