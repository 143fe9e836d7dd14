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
"""

from __future__ import annotations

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

    def _diff(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        flat = q.reshape(-1)
        idx = np.flatnonzero(flat != self.key_q.reshape(-1))
        return idx, flat[idx].copy()

    def broadcast(self, q: np.ndarray, version: int, **meta) -> SnapshotMessage:
        """The message to broadcast for table ``q`` at ``version`` (full or delta)."""
        if self.key_q is not None and version > self.key_version:
            idx, values = self._diff(q)
            if len(idx) * self._entry_bytes < self.delta_share * self._full_bytes:
                self.delta_sent += 1
                return SnapshotMessage(
                    version, self.key_version, self.shape, None, idx, values, **meta
                )
        self.key_q, self.key_version = np.array(q, dtype=np.float64, copy=True), int(version)
        self.full_sent += 1
        return SnapshotMessage(version, version, self.shape, self.key_q, **meta)

    def reply(self, q: np.ndarray, version: int, **meta) -> SnapshotMessage:
        """A query reply: the keyframe plus the delta to ``q`` (a new keyframe if none)."""
        if self.key_q is None:
            self.key_q, self.key_version = np.array(q, dtype=np.float64, copy=True), int(version)
        idx, values = self._diff(q)
        return SnapshotMessage(
            version, self.key_version, self.shape, self.key_q, idx, values, **meta
        )


class SnapshotAssembler:
    """Actor side: applies messages in arrival order, returns the rebuilt table."""

    def __init__(self):
        self.key_version: int | None = None
        self.key_q: np.ndarray | None = None
        self.version = -1
        self.q: np.ndarray | None = None
        self.missed_keyframes = 0
        self.needs_resync = False

    def apply(self, msg: SnapshotMessage) -> np.ndarray | None:
        """The table of ``msg.version``, or None if it is not newer or the keyframe is
        unknown (then ``needs_resync`` is True and the caller should query the learner)."""
        if msg.q is not None and (self.key_version is None or msg.base >= self.key_version):
            self.key_q, self.key_version = msg.q, msg.base
        if msg.version <= self.version:
            return None
        if self.key_version != msg.base:
            self.missed_keyframes += 1
            self.needs_resync = True
            return None
        if msg.index is None or len(msg.index) == 0:
            q = self.key_q
        else:
            q = self.key_q.copy()
            q.reshape(-1)[msg.index] = msg.values
        self.q, self.version = q, msg.version
        self.needs_resync = False
        return q
