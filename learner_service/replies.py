"""Query replies sent from a thread of their own, so that no querier holds the loop.

A reply is sent with congestion control DROP, yet ``query.reply`` held the learner's
loop 4.5 s in a CI run of tests/test_fuzz_fleet.py (loop_watch: service.py, the reply in
``_serve_queries``), with hostile BLOCK traffic through the learner's router. The loop
encodes the reply as before (one encoding for queries that arrive together) and hands it
here; this thread does the sending. At most ``cap`` replies wait: a query beyond them is
dropped unanswered, counted in ``dropped`` and said on stderr (its querier times out and
asks again).
"""

from __future__ import annotations

import collections
import sys
import threading

import zenoh


class Replier:
    def __init__(self, priority, cap: int = 64):
        self.priority, self.cap = priority, cap
        self.dropped = 0  # queries dropped unanswered: the queue was full
        self.failed = 0  # replies Zenoh refused
        self._queue: collections.deque = collections.deque()
        self._ready = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="learner-replies", daemon=True)
        self._thread.start()

    def send(self, query, key: str, payload: bytes) -> None:
        with self._ready:
            if self._closed or len(self._queue) >= self.cap:
                self.dropped += 1
                query.drop()
                if not self._closed:
                    print(
                        f"learner: a policy query dropped unanswered, {self.cap} replies "
                        f"waiting ({self.dropped} so far)",
                        file=sys.stderr,
                    )
                return
            self._queue.append((query, key, payload))
            self._ready.notify()

    def close(self, timeout: float = 2.0) -> None:
        """Send what waits, for up to ``timeout`` s; drop the rest."""
        with self._ready:
            self._closed = True
            self._ready.notify()
        self._thread.join(timeout)
        with self._ready:
            while self._queue:
                self._queue.popleft()[0].drop()
                self.dropped += 1

    def _run(self) -> None:
        while True:
            with self._ready:
                while not self._queue and not self._closed:
                    self._ready.wait()
                if not self._queue:
                    return
                query, key, payload = self._queue.popleft()
            try:
                query.reply(
                    key,
                    payload,
                    congestion_control=zenoh.CongestionControl.DROP,  # a stopped querier
                    priority=self.priority,  # apart from BLOCK senders (zsession.py)
                )
            except zenoh.ZError as exc:
                self.failed += 1
                print(f"learner: query reply failed: {exc}", file=sys.stderr)
            finally:
                query.drop()
