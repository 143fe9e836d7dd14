"""Bounded records of per-event figures for an actor's summary.

An actor that runs for days adopts a snapshot several times a second and sends a batch
more often than that; one float per event in a list grows by tens to hundreds of MB a
day. ``Reservoir`` keeps a uniform random sample of at most ``size`` rows instead
(Vitter's Algorithm R), so percentiles over the whole run come from a fixed amount of
memory: with 4,096 rows a p99 rests on about 41 of them. Rows stay whole, so figures
measured together (a latency and the poll gap it came with) stay paired.
"""

from __future__ import annotations

import numpy as np


class Reservoir:
    """A uniform sample of at most ``size`` rows of ``width`` floats from a stream."""

    def __init__(self, size: int = 4096, width: int = 1, seed: int = 0):
        if size < 1 or width < 1:
            raise ValueError(f"size and width must be >= 1, got {size} and {width}")
        self.rows = np.zeros((size, width))
        self.seen = 0
        # Its own generator: the actor's episode streams must not shift with its traffic.
        self._rng = np.random.default_rng([seed, 0x5A])
        self._u, self._k = np.zeros(0), 0  # uniforms drawn in blocks: a draw per add is slow

    def add(self, *row: float) -> None:
        size = len(self.rows)
        if self.seen < size:
            self.rows[self.seen] = row
        else:
            if self._k == len(self._u):
                self._u, self._k = self._rng.random(1024), 0
            j = int(self._u[self._k] * (self.seen + 1))  # uniform over 0..seen
            self._k += 1
            if j < size:
                self.rows[j] = row
        self.seen += 1

    def array(self) -> np.ndarray:
        """The kept rows (min(seen, size), width); every row seen so far while not full."""
        return self.rows[: min(self.seen, len(self.rows))]

    def __len__(self) -> int:
        return min(self.seen, len(self.rows))
