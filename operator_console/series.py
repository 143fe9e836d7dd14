"""Bounded recording: geometric buckets for per-episode series, a logging interval that
grows with the run, and the recording's files within a disk budget (rotation). Pure numpy
and stdlib.

A fleet finishes tens of thousands of episodes a second; one row per episode made run.rrd
grow by about 4 MB a second (77 MB after 20 s of vrp on 2026-12-15) and the recorder's
memory with it. ``Buckets`` keeps every episode of the first ``raw`` ones and then
aggregates consecutive episodes into buckets whose width doubles with each doubling of
the run (min, mean and max per bucket): about ``raw / 2`` points per octave, so a run of
N episodes costs ``raw + raw / 2 * log2(N / raw)`` points per series.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class Points:
    """What a ``Buckets.add`` produced: raw points and completed buckets, by episode index.

    ``raw_index``/``raw`` are single episodes; ``index`` is each bucket's centre episode,
    with the bucket's ``lo``, ``mean``, ``hi`` and ``count`` (episodes in it)."""

    raw_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    raw: np.ndarray = field(default_factory=lambda: np.zeros(0))
    index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    lo: np.ndarray = field(default_factory=lambda: np.zeros(0))
    mean: np.ndarray = field(default_factory=lambda: np.zeros(0))
    hi: np.ndarray = field(default_factory=lambda: np.zeros(0))
    count: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


class Buckets:
    """Per-episode values in, a log-bounded series out.

    Episode e < raw is kept as is. Beyond, octave k covers [raw 2^k, raw 2^(k+1)) in
    buckets of 2^(k+1) episodes, so bucket edges never move and the same episodes always
    land in the same bucket (a reader can recompute any bucket from the full curve).
    """

    def __init__(self, raw: int = 2048, start: int = 0):
        if raw < 1 or raw & (raw - 1):
            raise ValueError(f"raw must be a power of two, not {raw}")
        self.raw = int(raw)
        self.next = int(start)  # index of the next episode to arrive
        self._start = self._width = None  # the bucket being filled
        self._n, self._sum, self._lo, self._hi = 0, 0.0, math.inf, -math.inf

    def width(self, e: int) -> int:
        """Bucket width at episode index ``e`` (1 in the raw part)."""
        e = int(e)
        if e < self.raw:
            return 1
        return 2 << ((e // self.raw).bit_length() - 1)

    def bucket_start(self, e: int) -> int:
        e = int(e)
        w = self.width(e)
        return e if w == 1 else e - (e - self.raw * (w // 2)) % w

    def add(self, values: np.ndarray) -> Points:
        v = np.asarray(values, np.float64).ravel()
        out = Points()
        if not len(v):
            return out
        e0 = self.next
        self.next += len(v)
        n_raw = max(0, min(len(v), self.raw - e0))
        if n_raw:
            out.raw_index = np.arange(e0, e0 + n_raw, dtype=np.int64)
            out.raw = v[:n_raw].copy()
        done: list[tuple[int, float, float, float, int]] = []  # (centre, lo, mean, hi, n)
        i, e = n_raw, e0 + n_raw
        while i < len(v):
            w = self.width(e)
            start = self.bucket_start(e)
            if self._start != start:  # a new bucket (the previous one was completed)
                self._start, self._width = start, w
                self._n, self._sum, self._lo, self._hi = 0, 0.0, math.inf, -math.inf
            end = start + w
            octave_end = 2 * self.raw * (w // 2)  # next width change
            if self._n == 0 and e == start:
                # Whole buckets of this width at once (the common case at high rates).
                full = min((len(v) - i) // w, (octave_end - e) // w)
                if full:
                    blk = v[i : i + full * w].reshape(full, w)
                    starts = e + w * np.arange(full)
                    for row in zip(
                        starts + w // 2, blk.min(1), blk.mean(1), blk.max(1), strict=True
                    ):
                        done.append((int(row[0]), float(row[1]), float(row[2]), float(row[3]), w))
                    i += full * w
                    e += full * w
                    continue
            take = min(len(v) - i, end - e)
            part = v[i : i + take]
            self._n += take
            self._sum += float(part.sum())
            self._lo = min(self._lo, float(part.min()))
            self._hi = max(self._hi, float(part.max()))
            i += take
            e += take
            if e == end:
                done.append(self._close())
        if done:
            a = np.array(done, dtype=np.float64)
            out.index, out.count = a[:, 0].astype(np.int64), a[:, 4].astype(np.int64)
            out.lo, out.mean, out.hi = a[:, 1], a[:, 2], a[:, 3]
        return out

    def _close(self) -> tuple[int, float, float, float, int]:
        row = (self._start + self._width // 2, self._lo, self._sum / self._n, self._hi, self._n)
        self._start = self._width = None
        self._n = 0
        return row

    def flush(self) -> Points:
        """The bucket being filled, as it is (at the end of a recording)."""
        out = Points()
        if self._start is not None and self._n:
            centre = self._start + (self._n - 1) // 2
            row = self._close()
            out.index = np.array([centre], np.int64)
            out.lo, out.mean, out.hi = (np.array([x]) for x in row[1:4])
            out.count = np.array([row[4]], np.int64)
        return out


class Interval:
    """When to log again: every ``base_s`` at first, then every ``elapsed / per_elapsed``
    seconds, so a run of T seconds costs about ``per_elapsed * (1 + ln(T / T0))`` points
    (T0 = base_s * per_elapsed) instead of T / base_s."""

    def __init__(self, base_s: float, per_elapsed: float, t0: float = 0.0, cap_s: float = math.inf):
        self.base_s, self.per_elapsed, self.t0 = float(base_s), float(per_elapsed), float(t0)
        self.cap_s = float(cap_s)
        self.next = float(t0)

    def period(self, now: float) -> float:
        return min(self.cap_s, max(self.base_s, (now - self.t0) / self.per_elapsed))

    def due(self, now: float) -> bool:
        """True (and schedules the next time) when it is time to log."""
        if now < self.next:
            return False
        self.next = now + self.period(now)
        return True


class Segments:
    """The recording's files within a disk budget of ``max_bytes``, checked against the
    disk at most once every ``every_s``.

    The first file (the head) keeps the run's start in full detail up to half the budget
    and is never removed. After it the recording goes on in tail segments of
    ``max_bytes / (2 keep)`` each, and opening a new one removes the oldest beyond the
    ``keep`` newest. A file's share includes its preamble (what the recorder logs at the
    start of a file: in the head the layout, about 80 KB in Rerun 0.41, and in every file
    the static entities and, in a tail, the removed stretch of the learning curve).

    Data reaches the file in steps (the recorder's flushes), so a file is full when the
    next step, estimated as the largest of the last ``STEPS`` it grew by, would take it
    past its share (a run's first flushes, with the raw curve, are its largest). It always
    keeps at least one step past its preamble, so a preamble larger than a share cannot
    make it rotate at every check. Rerun appends a manifest when it closes a file (the
    chunks' metadata, 0.1-0.2 MB for a file of a few flushes); the estimate adds the last
    closed file's. On disk there are then at most the head and ``keep`` tails, each within
    its share unless a step or a manifest was larger than the recent ones, or a single step
    larger than the share.

    ``next_path(path)`` names the file after ``path`` (gpp.runs.next_segment: run.N.rrd).
    Only files this object opened are ever removed."""

    STEPS = 4

    def __init__(
        self,
        head: Path | None,
        max_bytes: int,
        next_path: Callable[[Path], Path],
        keep: int = 4,
        every_s: float = 1.0,
    ):
        if keep < 1:
            raise ValueError(f"keep must be >= 1, not {keep}")
        self.head = self.current = head
        self.max_bytes, self.keep, self.every_s = int(max_bytes), int(keep), every_s
        self.next_path = next_path
        self.tails: list[Path] = []  # oldest first, the current one last
        self.removed = 0  # files removed so far (a count: a list would grow for days)
        self.base = 0  # the current file's size once its preamble was written
        self.size = 0
        self.steps: deque[int] = deque(maxlen=self.STEPS)  # the current file's last growths
        self.manifest = 0  # what the last closed file grew by when it was closed
        self._closing: tuple[Path, int] | None = None
        self._next = 0.0

    @property
    def tail_bytes(self) -> int:
        return max(1, self.max_bytes // (2 * self.keep))

    @property
    def share(self) -> int:
        """The current file's share of the budget, its preamble included."""
        return self.max_bytes // 2 if not self.tails else self.tail_bytes

    def check(self, now: float) -> bool:
        """True when the current file is full: the caller then calls ``rotate``."""
        if self.current is None or now < self._next:
            return False
        self._next = now + self.every_s
        self._closed()
        try:
            size = self.current.stat().st_size
        except OSError:
            return False
        if size > self.size:
            self.steps.append(size - self.size)
        self.size = size
        ahead = max(self.steps, default=0) + self.manifest
        return size > self.base and size + ahead >= self.share

    def _closed(self) -> None:
        """The manifest of the file rotated away, once Rerun has closed it."""
        if self._closing is None:
            return
        path, before = self._closing
        try:
            after = path.stat().st_size
        except OSError:  # removed already
            self._closing = None
            return
        if after != before:
            self.manifest, self._closing = max(0, after - before), None

    def rotate(self) -> tuple[Path, list[Path]]:
        """The next file to record to, and the files to remove once it is in use."""
        new = self.next_path(self.current)
        self._closing = (self.current, self.size)
        self.tails.append(new)
        self.current = new
        gone, self.tails = self.tails[: -self.keep], self.tails[-self.keep :]
        self.removed += len(gone)
        self.base = self.size = 0
        self.steps.clear()
        return new, gone

    def started(self, size: int) -> None:
        """The current file's size once its preamble is written."""
        self.base = self.size = int(size)

    def files(self) -> list[Path]:
        """What is on disk of this recording, the head first."""
        return [p for p in ([self.head] if self.head else []) + self.tails if p.exists()]
