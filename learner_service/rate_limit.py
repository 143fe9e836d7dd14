"""Token buckets for operator input: per sender id, and one shared by all senders.

Access control decides who may send operator messages (the console identity); this
decides how many. An authenticated console that misbehaves (a script in a loop, a stuck
key) sent 4,000 rewards of +10 in a second in issue 10 and drove max |Q| to 1.27M; a human
clicks a few times per second at most. So every decoded control and human message spends
one token of its sender's bucket (``sender``, the console's id) and one of the shared
bucket; a message with either bucket empty is refused (``rate_limited``, counted, not
applied). The shared bucket bounds a sender that rotates ids; the number of ids tracked
is capped, so rotating ids cannot grow the learner's memory or its stats (acks per sender).

Defaults (docs/protocol.md, "Validation and rejection"): 10 messages/s per sender with
bursts of 20, and 40/s with bursts of 80 over all senders. The simulated human of
operator_console/scripted.py sends one reward per ``--period`` (0.5 s by default: 2/s);
`gpp run` one pair feedback per completed operator command; a key held down in the TUI
repeats at about 30/s and is cut to 10/s after its first 20.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable

RATE = 10.0  # messages per second per sender
BURST = 20.0  # bucket size per sender
TOTAL_RATE = 40.0  # over all senders
TOTAL_BURST = 80.0
MAX_SENDERS = 64  # sender ids tracked at once


class RateLimit:
    """``allow(sender)``: True if the message may be applied (and a token was spent)."""

    def __init__(
        self,
        rate: float = RATE,
        burst: float = BURST,
        *,
        total_rate: float = TOTAL_RATE,
        total_burst: float = TOTAL_BURST,
        max_senders: int = MAX_SENDERS,
        clock: Callable[[], float] = time.monotonic,
        on_forget: Callable[[str], None] | None = None,
    ):
        # rate <= 0 (or inf) switches the limit off: every message is allowed.
        self.rate, self.burst = float(rate), max(1.0, float(burst))
        self.total_rate, self.total_burst = float(total_rate), max(1.0, float(total_burst))
        self.max_senders = max(1, int(max_senders))
        self.clock, self.on_forget = clock, on_forget
        self._buckets: OrderedDict[str, list[float]] = OrderedDict()  # id -> [tokens, t]
        self._total = [self.total_burst, clock()]

    @property
    def enabled(self) -> bool:
        return 0 < self.rate < float("inf")

    def __contains__(self, sender: str) -> bool:
        return not self.enabled or sender in self._buckets

    def __len__(self) -> int:
        return len(self._buckets)

    @staticmethod
    def _refill(b: list[float], rate: float, cap: float, now: float) -> None:
        b[0] = min(cap, b[0] + max(0.0, now - b[1]) * rate)
        b[1] = now

    def allow(self, sender: str) -> bool:
        if not self.enabled:
            return True
        now = self.clock()
        b = self._buckets.get(sender)
        if b is None:
            if len(self._buckets) >= self.max_senders and not self._forget_oldest(now):
                return False  # every tracked id is busy: a newcomer waits
            b = self._buckets[sender] = [self.burst, now]
        else:
            self._buckets.move_to_end(sender)
            self._refill(b, self.rate, self.burst, now)
        self._refill(self._total, self.total_rate, self.total_burst, now)
        if b[0] < 1.0 or self._total[0] < 1.0:
            return False
        b[0] -= 1.0
        self._total[0] -= 1.0
        return True

    def _forget_oldest(self, now: float) -> bool:
        """Drop the least recently seen id if its bucket has refilled (a full bucket is
        what a new id gets, so nothing is lost); False if it has not."""
        sender, b = next(iter(self._buckets.items()))
        self._refill(b, self.rate, self.burst, now)
        if b[0] < self.burst:
            return False
        del self._buckets[sender]
        if self.on_forget is not None:
            self.on_forget(sender)
        return True
