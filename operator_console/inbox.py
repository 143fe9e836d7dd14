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
- ``handle``: a ring channel polled by a daemon thread of the inbox's own, which calls a
  handler on each sample right there, under ``lock``: what must see every sample and
  whose work should not run on Zenoh's thread (the recorder's batch accounting). Polled
  with ``try_recv``: a blocked ``recv`` cannot be undeclared from another thread in
  zenoh-python 1.x. The ring holds what arrives between two polls.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable
from typing import Any

POLL_S = 0.005  # at 5 ms a ring of 256 holds 51,200 samples/s between polls


class Inbox:
    def __init__(self, poll_s: float = POLL_S):
        self.poll_s = poll_s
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

    def poll(self) -> bool:
        """Empty every polled subscription once; True if anything arrived."""
        busy = False
        for sub, handler in self._handlers.values():
            while (sample := sub.try_recv()) is not None:
                busy = True
                with self.lock:
                    handler(sample)
        return busy

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                if not self.poll():
                    self._stop.wait(self.poll_s)
        except BaseException as exc:  # raised again by the owner's next take()
            self._failure = exc
