"""Full and delta policy snapshots over one keyframe.

The learner (``SnapshotDiffer``) keeps a copy of the last full table it broadcast, the
keyframe. Each broadcast is either a delta against that keyframe (the flat entries that
differ, when that is smaller than half the full table) or a new full keyframe. Deltas go
against the keyframe rather than the previous broadcast so that any single message can be
applied on its own: an actor reading a latest-wins channel may skip messages, and only
needs the keyframe. Query replies carry the keyframe plus the delta to the newest table,
so a late joiner can apply the broadcast deltas that follow.

The actor (``SnapshotAssembler``) rebuilds the exact float64 table (values are copied, not
recomputed), which is what lets a synchronous actor reproduce the single-process trainer.

The assembler adopts only what is consistent with what it has: messages from the learner
it set up with (``learner_id``, a random id per learner process) and versions at most
``window`` ahead of its own. Before that check one forged snapshot with version 2**62 froze
every actor on the forger's table (no real version was newer again), and a forged
``final`` made actors exit 0. A jump beyond the window is not adopted but sets
``needs_resync``: the caller asks the learner's queryable, whose answer is adopted as the
consistency check (``trusted=True``), so a real jump (an actor that was stopped for a long
time) costs one query and a forged one changes nothing. Refusals are counted by reason.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from fleet_wire.protocol import SnapshotMessage, index_dtype

# A delta is sent while it is below this share of the full table's bytes.
DELTA_SHARE = 0.5


class SnapshotDiffer:
    """Learner side: turns the current table into full or delta ``SnapshotMessage``s."""

    def __init__(self, shape: tuple[int, int], delta_share: float = DELTA_SHARE):
        self.shape = (int(shape[0]), int(shape[1]))
        self.delta_share = float(delta_share)
        self.key_version: int | None = None
        self.key_q: np.ndarray | None = None
        size = self.shape[0] * self.shape[1]
        self._entry_bytes = index_dtype(size).itemsize + 8
        self._full_bytes = size * 8
        self.full_sent = self.delta_sent = 0
        # Flat entries that may differ from the keyframe (None: unknown, compare all).
        self._dirty: np.ndarray | None = None

    def _diff(
        self, q: np.ndarray, touched: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        flat, key = q.reshape(-1), self.key_q.reshape(-1)
        if touched is None or self._dirty is None:
            idx = np.flatnonzero(flat != key)
            self._dirty = np.zeros(flat.size, bool)
            self._dirty[idx] = True
        else:
            # Only entries written since the keyframe can differ from it: a scan of a bool
            # mask and a comparison of those entries, instead of comparing two float
            # tables (64 MB for vrp 2x3), which was a third of the learner's time.
            self._dirty[touched] = True
            cand = np.flatnonzero(self._dirty)
            idx = cand[flat[cand] != key[cand]]
        return idx, flat[idx].copy()

    def broadcast(
        self, q: np.ndarray, version: int, touched: np.ndarray | None = None, **meta
    ) -> SnapshotMessage:
        """The message to broadcast for table ``q`` at ``version`` (full or delta).

        ``touched``: flat indices (s * A + a, repeats allowed) of every entry written since
        the previous broadcast, if the caller tracks them (None: the whole table is
        compared with the keyframe).
        """
        if self.key_q is not None and version > self.key_version:
            idx, values = self._diff(q, touched)
            if len(idx) * self._entry_bytes < self.delta_share * self._full_bytes:
                self.delta_sent += 1
                return SnapshotMessage(
                    version, self.key_version, self.shape, None, idx, values, **meta
                )
        self.key_q, self.key_version = np.array(q, dtype=np.float64, copy=True), int(version)
        self._dirty = np.zeros(self.key_q.size, bool)
        self.full_sent += 1
        return SnapshotMessage(version, version, self.shape, self.key_q, **meta)

    def reply(self, q: np.ndarray, version: int, **meta) -> SnapshotMessage:
        """A query reply: the keyframe plus the delta to ``q`` (a new keyframe if none)."""
        if self.key_q is None:
            self.key_q, self.key_version = np.array(q, dtype=np.float64, copy=True), int(version)
        # A full comparison: writes since the last broadcast are not known here (they come
        # with the next one), and queries are rare.
        idx, values = self._diff(q)
        return SnapshotMessage(
            version, self.key_version, self.shape, self.key_q, idx, values, **meta
        )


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

    def __init__(self, window: int = VERSION_WINDOW, in_place: bool = False):
        # in_place: every delta is applied to one working table, which is returned each
        # time (the previous result changes with it), at a cost that follows the deltas:
        # a copy of the keyframe per message was a fifth of an actor's time (32 MB for
        # vrp 2x3). For a caller that acts only on the newest table, as an actor does.
        self.window, self.in_place = int(window), bool(in_place)
        self._work: np.ndarray | None = None  # keyframe + the last delta applied
        self._work_key: np.ndarray | None = None  # the keyframe it was copied from
        self._work_idx = np.zeros(0, np.int64)
        self.learner_id: int | None = None  # pinned by the first message adopted
        self.rejected: Counter[str] = Counter()
        self.last_rejected: str | None = None  # why the last ``apply`` refused, or None
        self.key_version: int | None = None
        self.key_q: np.ndarray | None = None
        self.version = -1
        self.q: np.ndarray | None = None
        self.missed_keyframes = 0
        self.needs_resync = False

    def vet(self, msg: SnapshotMessage, *, trusted: bool = False) -> str | None:
        """Why ``msg`` must not be adopted (a ``REJECT_REASONS`` word), or None."""
        if self.learner_id is not None and msg.learner_id != self.learner_id:
            return "foreign_learner"
        if not trusted and self.version >= 0:
            if max(msg.version, msg.base) > self.version + self.window:
                return "version_jump"
        return None

    def apply(self, msg: SnapshotMessage, *, trusted: bool = False) -> np.ndarray | None:
        """The table of ``msg.version``, or None if it is not newer, the keyframe is
        unknown (then ``needs_resync`` is True and the caller should query the learner) or
        the message is refused (``last_rejected`` says why; a version jump also asks for a
        resync). ``trusted``: a query reply from the learner, exempt from the window."""
        why = self.last_rejected = self.vet(msg, trusted=trusted)
        if why is not None:
            self.rejected[why] += 1
            if why == "version_jump":
                self.needs_resync = True
            return None
        if self.learner_id is None:
            self.learner_id = msg.learner_id
        if msg.q is not None and (self.key_version is None or msg.base >= self.key_version):
            self.key_q, self.key_version = msg.q, msg.base
        if msg.version <= self.version:
            if trusted and self.key_version == msg.base:
                self.needs_resync = False  # asked and answered: nothing newer to adopt
            return None
        if self.key_version != msg.base:
            self.missed_keyframes += 1
            self.needs_resync = True
            return None
        if msg.index is None or len(msg.index) == 0:
            q = self.key_q
        elif self.in_place:
            if self._work is None or self._work_key is not self.key_q:
                self._work, self._work_key = self.key_q.copy(), self.key_q
                self._work_idx = np.zeros(0, np.int64)
            # Deltas go against the keyframe: undo the last one, then apply this one.
            w, key = self._work.reshape(-1), self.key_q.reshape(-1)
            w[self._work_idx] = key[self._work_idx]
            w[msg.index] = msg.values
            self._work_idx = np.asarray(msg.index, dtype=np.int64)
            q = self._work
        else:
            q = self.key_q.copy()
            q.reshape(-1)[msg.index] = msg.values
        self.q, self.version = q, msg.version
        self.needs_resync = False
        return q
