"""One clean-shutdown flag for every service: SIGTERM/SIGINT set it, loops poll it.

Work never happens in the signal handler: it only records the request, and the service's
own loop finishes its step, flushes and exits 0. A child started by ``gpp up`` also stops
when its parent disappears (``GPP_PARENT_PID``), so a SIGKILLed launcher leaves no orphans.
"""

from __future__ import annotations

import os
import signal
import threading

PARENT_ENV = "GPP_PARENT_PID"


class StopFlag:
    """Set by SIGTERM/SIGINT (or ``set()``); ``reason`` says which."""

    def __init__(self, install: bool = True):
        self._event = threading.Event()
        self.reason = ""
        parent = os.environ.get(PARENT_ENV)
        self._parent = int(parent) if parent and parent.isdigit() else None
        if install and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, self._handle)

    def _handle(self, signum, frame) -> None:
        self.set(signal.Signals(signum).name)

    def set(self, reason: str) -> None:
        if not self._event.is_set():
            self.reason = reason
        self._event.set()

    def __bool__(self) -> bool:
        if not self._event.is_set() and self._parent is not None:
            if os.getppid() != self._parent:
                self.set("parent exited")
        return self._event.is_set()

    def wait(self, timeout: float) -> bool:
        """Sleep up to ``timeout`` seconds, waking early when the flag is set."""
        return self._event.wait(timeout) or bool(self)
