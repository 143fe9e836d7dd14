"""Says where the learner's loop is when it has not turned for a while.

A stalled loop (a blocking put, a slow disk, a long policy test) stops ingest, snapshots and
stats for everyone; from outside it only shows as silence. A daemon thread looks at the
time of the loop's last turn every quarter second and, once per stall, prints one line
with the loop thread's innermost frames, so the log says where the time went.
"""

from __future__ import annotations

import sys
import threading
import time
import traceback

HELD_S = 1.0  # a turn longer than this is reported (the stats' loop_gap_s has every one)


class LoopWatch:
    def __init__(self, name: str = "learner", held_s: float = HELD_S):
        self.name, self.held_s = name, held_s
        self.turned = time.monotonic()
        self.reports = 0  # stalls reported
        self._loop = threading.get_ident()
        self._reported_for = -1.0  # the turn a report was made for
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="loop-watch", daemon=True)
        self._thread.start()

    def turn(self, now: float) -> None:
        self.turned = now

    def close(self) -> None:
        self._stop.set()

    def _watch(self) -> None:
        while not self._stop.wait(0.25):
            turned = self.turned
            held = time.monotonic() - turned
            if held < self.held_s or turned == self._reported_for:
                continue
            self._reported_for = turned
            frame = sys._current_frames().get(self._loop)
            if frame is None:
                return  # the loop's thread is gone
            where = " <- ".join(
                f"{'/'.join(f.filename.split('/')[-2:])}:{f.lineno} {f.name}"
                for f in reversed(traceback.extract_stack(frame)[-4:])
            )
            self.reports += 1
            print(f"{self.name}: loop held {held:.1f} s so far, in {where}", flush=True)
