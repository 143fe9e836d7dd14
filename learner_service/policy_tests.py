"""The learner's policy tests, run in slices between the loop's other work.

A test of the learned table against greedy on the fixed test episodes takes from a few ms
(vrp 2x2, 100 episodes) to many seconds (vrp-agent 10x30, 2,000 episodes). Run whole on
the loop, it held ingest, snapshots, stats and operator acknowledgements for that long: a
fleet looked stalled every ``test_every_s``. Here a test advances one batched decision at
a time (``gpp.evaluation.policy_steps``) for at most ``SLICE_S`` per turn of the loop, on a
frozen copy of the table (the loop keeps updating the live one), over at most ``CHUNK``
test episodes at a time; up to ``CHUNK`` episodes its figures are bit for bit those of
the whole test. On the loop's own thread, not beside it: a test thread
would compete with the loop for the interpreter and the cores, and its results would
arrive at a time nobody chose.

The final test of a run is whole (``run``): the loop is over by then.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Generator
from dataclasses import dataclass
from typing import Any

import numpy as np

from gpp import evaluation as ev
from gpp.problems.base import Batch, Problem

# Time a test may take from one turn of the loop. One batched decision is the smallest
# slice, so the test episodes run in chunks of at most CHUNK: one decision of all 2,000
# test episodes at vrp-agent 10x30 took 0.2-0.5 s here, of 256 about a tenth of that.
SLICE_S = 0.02
CHUNK = 256


@dataclass
class Outcome:
    """One finished test. ``learned`` is None when a stop request cut it short."""

    version: int
    seconds: float  # the loop's time spent on it, summed over its slices
    learned: ev.PolicyTest | None
    greedy: ev.PolicyTest | None
    tag: Any = None  # who asked: None for the periodic test, else the operator's request
    stopped: bool = False  # cut short by the service's stop request

    @property
    def gap(self) -> float | None:
        """Learned over greedy mean length, minus 1, on episodes both completed."""
        if self.learned is None or self.greedy is None:
            return None
        both = self.learned.completed & self.greedy.completed
        if not both.any():
            return None
        return float(self.learned.length[both].mean() / self.greedy.length[both].mean() - 1.0)

    @property
    def learned_length(self) -> float | None:
        return _mean_length(self.learned)

    @property
    def greedy_length(self) -> float | None:
        return _mean_length(self.greedy)


def _mean_length(test: ev.PolicyTest | None) -> float | None:
    if test is None or not test.completed.any():
        return None
    return float(test.length[test.completed].mean())


class PolicyTests:
    """At most one test under way; greedy's figures are computed once, with the first."""

    def __init__(
        self,
        problem: Problem,
        start: Batch,
        seed: int,
        should_stop: Callable[[], bool],
        slice_s: float = SLICE_S,
    ):
        self.problem, self.start_states, self.seed = problem, start, seed
        self.should_stop, self.slice_s = should_stop, slice_s
        self.greedy: ev.PolicyTest | None = None
        self._steps: Generator[None, None, ev.PolicyTest] | None = None
        self._version, self._tag, self._spent = -1, None, 0.0
        self.longest_slice_s = 0.0  # the longest single slice (one decision can exceed SLICE_S)

    @property
    def busy(self) -> bool:
        return self._steps is not None

    def start(self, q, version: int, tag: Any = None) -> bool:
        """Begin testing ``q`` (a frozen table) unless a test is under way."""
        if self.busy:
            return False
        self._steps = self._test(q)
        self._version, self._tag, self._spent = version, tag, 0.0
        return True

    def advance(self, budget_s: float | None = None) -> Outcome | None:
        """Run the test under way for up to ``budget_s`` (default ``slice_s``); its Outcome
        once it is done or a stop request cut it short, else None."""
        if self._steps is None:
            return None
        t0 = time.monotonic()
        end = t0 + (self.slice_s if budget_s is None else budget_s)
        learned, stopped = None, False
        try:
            with ev.stop_hook(self.should_stop):
                while True:
                    next(self._steps)
                    if time.monotonic() >= end:
                        return None
        except StopIteration as done:
            learned = done.value
        except ev.CutShort:
            stopped = True
        finally:
            took = time.monotonic() - t0
            self._spent += took
            self.longest_slice_s = max(self.longest_slice_s, took)
        self._steps = None
        return Outcome(self._version, self._spent, learned, self.greedy, self._tag, stopped)

    def abandon(self, stopped: bool = False) -> Outcome | None:
        """Give up the test under way (the run is ending; ``stopped``: on a stop request);
        its Outcome has no figures."""
        if self._steps is None:
            return None
        self._steps.close()
        self._steps = None
        return Outcome(self._version, self._spent, None, self.greedy, self._tag, stopped)

    def run(self, q, version: int, tag: Any = None) -> Outcome:
        """A whole test now (a test under way is given up first)."""
        self.abandon()
        self.start(q, version, tag)
        return self.advance(float("inf"))

    def _test(self, q) -> Generator[None, None, ev.PolicyTest]:
        if self.greedy is None:
            self.greedy = yield from self._chunked(lambda: ev.greedy_policy, "greedy")
        return (yield from self._chunked(lambda: ev.table_policy(q), "learned"))

    def _chunked(self, policy, name: str) -> Generator[None, None, ev.PolicyTest]:
        """The policy on the test episodes, CHUNK at a time: chunk k draws its randomness
        from seed + k, so up to CHUNK episodes (the default 100) it is exactly
        ``run_policy``'s test, and beyond it the same chunks every time."""
        n, parts = len(self.start_states), []
        for k, first in enumerate(range(0, n, CHUNK)):
            part = self.start_states.take(np.arange(first, min(n, first + CHUNK)))
            steps = ev.policy_steps(self.problem, policy(), part, name=name, seed=self.seed + k)
            parts.append((yield from steps))
        return parts[0] if len(parts) == 1 else _joined(parts)


def _joined(parts: list[ev.PolicyTest]) -> ev.PolicyTest:
    def cat(field: str) -> np.ndarray:
        return np.concatenate([getattr(p, field) for p in parts])

    first = parts[0]
    return ev.PolicyTest(
        policy=first.policy,
        steps=cat("steps"),
        length=cat("length"),
        distance=cat("distance"),
        completed=cat("completed"),
        timeout=first.timeout,
        extra={"chunks": len(parts)},
    )
