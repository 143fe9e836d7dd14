"""Subscriptions read as fast as Zenoh delivers, whatever the owner's loop is doing.

An observer that stops reading its subscriptions does not only lose its own data: a Zenoh
FIFO handler that is full blocks the session's receive path, its link stops reading, the
router's queue to it fills, and every BLOCK message the router forwards to it (batches,
operator input) waits there up to wait_before_close (5 s) together with what the same
message was to deliver to the learner. The recorder's own loop pauses for seconds at a
time (a Rerun flush, a policy test, a rotation, a starved process), so it cannot be the
one that reads.

``Inbox`` reads in two ways, neither of which waits on the owner's loop:
- ``keep``: a Zenoh callback that puts each sample in a bounded queue for ``take``; a
  full queue drops its oldest sample and counts it in ``dropped``, by name. Exact counts,
  for messages that are few and small (stats, operator input, snapshots, liveliness).
- ``handle``: a ring channel whose samples a handler takes one by one, under ``lock``:
  what must see every sample and whose work should not run on Zenoh's thread (the
  recorder's batch accounting). The owner's loop polls it (``poll``) at every turn; when
  the loop has not polled for ``takeover_s`` (a flush, a policy test), a daemon thread of
  the inbox's own polls it instead, until the loop is back. Not the thread all the time:
  with every batch handled on it, two threads contended for the GIL and a recorder at
  load 5 dropped 2,475-2,795 batches in 180 s, against 609 with the loop alone and 279
  with the loop and this takeover (bench/recording_size.py,
  docs/benchmarks/recording.md). Polled with ``try_recv``: a blocked ``recv`` cannot be
  undeclared from another thread in zenoh-python 1.x. The ring holds what arrives
  between two polls.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from typing import Any

TAKEOVER_S = 0.05  # the loop's pause after which the thread polls (a ring of 256 then
# holds 5,120 batches/s; two vrp actors send about 600)


class Inbox:
    def __init__(self, takeover_s: float = TAKEOVER_S):
        self.takeover_s = takeover_s
        self._polled_at = time.monotonic()  # the owner's last poll
        self.lock = threading.Lock()  # held while a handler runs on the thread
        self.dropped: collections.Counter[str] = collections.Counter()
        self._queues: dict[str, collections.deque] = {}
        self._qlock = threading.Lock()  # a queue's callback against take()
        self._handlers: dict[str, tuple[Any, Callable[[Any], None]]] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._failure: BaseException | None = None

    def keep(self, name: str, capacity: int) -> Callable[[Any], None]:
        """A Zenoh callback that keeps samples for ``take(name)``, at most ``capacity``."""
        q: collections.deque = collections.deque()
        self._queues[name] = q

        def kept(sample: Any) -> None:
            with self._qlock:
                if len(q) >= capacity:
                    q.popleft()
                    self.dropped[name] += 1
                q.append(sample)

        return kept

    def handle(self, name: str, sub: Any, handler: Callable[[Any], None]) -> None:
        """Call ``handler(sample)`` on the thread, under ``lock``, for each of ``sub``'s."""
        self._handlers[name] = (sub, handler)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="recorder-inbox", daemon=True)
        self._thread.start()

    def stop(self, drain: bool = True) -> None:
        """Stop the thread, then (``drain``) empty every polled subscription once more.
        Before the subscriptions are undeclared: one cannot be undeclared while it is
        polled."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if drain:
            self.poll()
            self.check()

    def take(self, name: str) -> list[Any]:
        """What arrived for ``name`` since the last take, oldest first."""
        self.check()
        q = self._queues[name]
        with self._qlock:
            out = list(q)
            q.clear()
        return out

    def check(self) -> None:
        """Raise here, in the owner's thread, what a handler raised on the inbox's."""
        if self._failure is not None:
            failure, self._failure = self._failure, None
            raise failure

    def poll(self, limit: int | None = None) -> bool:
        """Handle what the polled subscriptions hold (at most ``limit`` samples of each);
        True if anything arrived. The owner's loop calls it at every turn."""
        busy = False
        for sub, handler in self._handlers.values():
            n = 0
            while limit is None or n < limit:
                with self.lock:  # the loop and the thread never read the ring at once
                    sample = sub.try_recv()
                    if sample is None:
                        break
                    handler(sample)
                busy = True
                n += 1
        if threading.current_thread() is not self._thread:
            self._polled_at = time.monotonic()
        return busy

    def _run(self) -> None:
        try:
            while not self._stop.wait(self.takeover_s / 2):
                if time.monotonic() - self._polled_at > self.takeover_s:
                    while self.poll() and time.monotonic() - self._polled_at > self.takeover_s:
                        pass
        except BaseException as exc:  # raised again by the owner's next take()
            self._failure = exc
