"""The table the learner's periodic policy tests read, for sparse tables.

A test needs the table frozen at one version while it runs in slices of the learner's
loop. For a dense table that is a copy (a memcpy). For a sparse one, ``snapshot()`` sorts
every stored entry: 0.50 s for 10M entries, during which the loop applied nothing, the
actors' puts blocked on the full learner, and the link published just before waited that
long to be adopted (docs/benchmarks/adoption_large.md). ``TestTable`` keeps a second sparse
table instead, brought up to each broadcast by that broadcast's own changes (what the
snapshot differ sent the actors, so the cost per broadcast is that of its link). A test
reads it as it stands; while a test runs, the changes wait and are applied when it ends.
It is copied from the learner's table, slot for slot, only the first time and after a
write the differ could not follow (a bulk load). Memory: one more copy of the table.
"""

from __future__ import annotations

import numpy as np

from gpp.learning.sparse import SparseQ, SparseTable


class TestTable:
    """A replica of a sparse learner table at its last broadcast, for policy tests."""

    __test__ = False  # not a pytest class

    def __init__(self) -> None:
        self.table: SparseTable | None = None
        self.version = -1
        self.frozen = False
        self._pending: list[tuple[tuple[np.ndarray, np.ndarray], int]] = []
        self.copies = 0  # times the learner's table was copied whole

    def note(self, changes: tuple[np.ndarray, np.ndarray] | None, version: int) -> None:
        """After a broadcast at ``version`` that changed ``changes`` (None: unknown)."""
        if self.table is None:
            return
        if changes is None:  # copied afresh at the next test
            self.table, self._pending = None, []
        elif self.frozen:
            self._pending.append((changes, version))
        else:
            self._apply(changes, version)

    def take(self, learner_table: SparseTable, version: int) -> tuple[SparseQ, int]:
        """The table to test and its version, frozen until ``release``. ``learner_table``
        at ``version`` is copied only when no replica is held."""
        if self.table is None:
            inner = getattr(learner_table, "inner", learner_table)  # the guard's table
            self.table, self.version = inner.copy(), int(version)
            self.copies += 1
        self.frozen = True
        return self.table.view(), self.version

    def release(self) -> None:
        """The test has ended: apply what the broadcasts changed meanwhile."""
        self.frozen = False
        pending, self._pending = self._pending, []
        for changes, version in pending:
            if self.table is None:
                break
            self._apply(changes, version)

    def _apply(self, changes: tuple[np.ndarray, np.ndarray], version: int) -> None:
        idx, values = changes
        if len(idx):
            self.table.put_distinct(idx, values)
        self.version = max(self.version, int(version))
