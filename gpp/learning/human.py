"""Human reward injected from outside the learning loop (Section 5.5).

Two kinds of input, both validated on arrival (bad input raises ``HumanInputError`` with a
one-line message and is counted by reason in ``HumanChannel.rejections``):

(a) Transition feedback: a scalar ``value`` credited to an actor's most recent decisions.
    The credit window is the last ``window`` decisions of that actor, optionally limited to
    those received within the last ``seconds``. The i-th most recent credited decision
    (i = 0 is the newest) changes, when the learner next applies human input,

        Q(s_i, a_i) += alpha_h * w * value * decay**i

    A pair credited twice in the window receives both increments. With ``w = 0`` nothing
    changes. This edits Q directly, so it is NOT policy-invariant: it can change the learned
    policy for as long as the TD updates have not washed it out.

(b) Potential advice: a potential Phi over abstract states (a full array, or a sparse dict
    {state: value} with 0 elsewhere) that later updates turn into shaping
    ``F = gamma**k * Phi(s2) - Phi(s)`` (Phi = 0 after termination), mixed with the
    intrinsic reward by Eq. 5.3, ``R = (1 - w) R_I + w F``. Potential-based shaping is
    policy-invariant (Theorem 1, Ng et al.) and so is scaling R_I by (1 - w) for w < 1;
    advice therefore changes learning speed, not the optimal policy (w = 1 removes R_I and
    with it every preference between policies).

Thread safety: ``feedback`` and ``advise`` may be called from any thread. They only take
the channel lock to read the recent-history ring and to queue the change; the learner
applies queued changes between updates (``drain``), so no update ever sees a half-applied
edit. The credited pairs are fixed when ``feedback`` is called, not when it is applied.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping

import numpy as np


class HumanInputError(ValueError):
    """Human input was rejected; ``reason`` is the counter it was filed under."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


REASONS = (
    "non_finite",
    "out_of_bounds",
    "bad_weight",
    "unknown_state",
    "bad_window",
    "no_history",
    "bad_shape",
)


class _Ring:
    """One actor's newest decisions (s, a, arrival time), oldest overwritten first."""

    def __init__(self, cap: int):
        self.s = np.zeros(cap, dtype=np.int64)
        self.a = np.zeros(cap, dtype=np.int64)
        self.t = np.zeros(cap, dtype=np.float64)
        self.seq = np.full(cap, -1, dtype=np.int64)  # arrival order, -1 = empty
        self.next = 0  # decisions recorded

    @property
    def nbytes(self) -> int:
        return int(self.s.nbytes + self.a.nbytes + self.t.nbytes + self.seq.nbytes)

    def record(self, s: np.ndarray, a: np.ndarray, now: float) -> None:
        cap, n = len(self.seq), len(s)
        if n > cap:  # only the newest ``cap`` can survive anyway
            s, a = s[-cap:], a[-cap:]
            self.next += n - cap
            n = cap
        seq = np.arange(self.next, self.next + n)
        idx = seq % cap
        self.s[idx], self.a[idx], self.t[idx], self.seq[idx] = s, a, now, seq
        self.next += n

    def newest(self, window: int, since: float | None) -> tuple[np.ndarray, np.ndarray]:
        """The newest ``window`` decisions (arrived at or after ``since``), newest first."""
        mine = self.seq >= 0
        if since is not None:
            mine &= self.t >= since
        idx = np.flatnonzero(mine)
        idx = idx[np.argsort(-self.seq[idx], kind="stable")][:window]
        return self.s[idx].copy(), self.a[idx].copy()


class HumanChannel:
    """Validates, queues and credits human input for one learner.

    ``history`` bounds each actor's recent-decision ring (s, a, arrival time), kept for
    the ``max_actors`` actors that recorded most recently; memory is ``32 * history``
    bytes per actor. One ring shared by all actors lost a slow actor's decisions to a
    fast one's next batches (4,096 decisions: a few batches), so feedback for it was
    refused as ``no_history``. ``alpha_h`` is the step size of transition feedback,
    ``value_bound`` the largest accepted |value| and ``potential_bound`` the largest |Phi|.
    """

    def __init__(
        self,
        n_states: int,
        n_actions: int,
        *,
        alpha_h: float = 1.0,
        value_bound: float = 10.0,
        potential_bound: float = 1e6,
        history: int = 4096,
        max_actors: int = 64,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.n_states = int(n_states)
        self.n_actions = int(n_actions)
        self.alpha_h = float(alpha_h)
        self.value_bound = float(value_bound)
        self.potential_bound = float(potential_bound)
        self.clock = clock
        self._lock = threading.Lock()
        self.history, self.max_actors = int(history), max(1, int(max_actors))
        self._rings: OrderedDict[int, _Ring] = OrderedDict()  # least recently recorded first
        self._feedback: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._advice: tuple[np.ndarray | None, float] | None = None
        self.rejections: dict[str, int] = {r: 0 for r in REASONS}
        self.accepted = 0

    # -- the learner side -------------------------------------------------------------------
    def record(self, actor: int, s: np.ndarray, a: np.ndarray) -> None:
        """Append decisions (in order) to the recent-history ring."""
        n = len(s)
        if n == 0:
            return
        with self._lock:
            ring = self._rings.get(actor)
            if ring is None:
                if len(self._rings) >= self.max_actors:
                    self._rings.popitem(last=False)
                ring = self._rings[actor] = _Ring(self.history)
            else:
                self._rings.move_to_end(actor)
            ring.record(s, a, self.clock())

    def drain(self) -> tuple[list[tuple[np.ndarray, np.ndarray, np.ndarray]], tuple | None]:
        """Take the queued feedback increments and the latest advice (None if no news)."""
        with self._lock:
            fb, self._feedback = self._feedback, []
            adv, self._advice = self._advice, None
        return fb, adv

    # -- the human side -----------------------------------------------------------------------
    def _reject(self, reason: str, message: str) -> HumanInputError:
        with self._lock:
            self.rejections[reason] += 1
        return HumanInputError(reason, message)

    def _check_value(self, value: float) -> float:
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise self._reject("non_finite", f"feedback value {value!r} is not a number") from None
        if not math.isfinite(value):
            raise self._reject("non_finite", f"feedback value {value!r} is not finite")
        if abs(value) > self.value_bound:
            raise self._reject(
                "out_of_bounds", f"feedback value {value!r} is outside ±{self.value_bound:g}"
            )
        return value

    def _check_w(self, w: float) -> float:
        try:
            w = float(w)
        except (TypeError, ValueError):
            raise self._reject("bad_weight", f"human weight w = {w!r} is not a number") from None
        if not math.isfinite(w) or not 0.0 <= w <= 1.0:
            raise self._reject("bad_weight", f"human weight w = {w!r} must be in [0, 1]")
        return w

    def feedback(
        self,
        value: float,
        *,
        actor: int = 0,
        w: float = 1.0,
        window: int = 1,
        seconds: float | None = None,
        decay: float = 1.0,
    ) -> int:
        """Credit ``value`` to ``actor``'s last ``window`` decisions; returns how many.

        See the module docstring for the exact increment. Raises ``HumanInputError``.
        """
        value = self._check_value(value)
        w = self._check_w(w)
        if not isinstance(window, (int, np.integer)) or window < 1:
            raise self._reject("bad_window", f"credit window {window!r} must be an integer >= 1")
        if seconds is not None and not (math.isfinite(seconds) and seconds > 0):
            raise self._reject("bad_window", f"credit seconds {seconds!r} must be positive")
        if not (math.isfinite(decay) and 0.0 < decay <= 1.0):
            raise self._reject("bad_window", f"credit decay {decay!r} must be in (0, 1]")
        since = None if seconds is None else self.clock() - seconds
        with self._lock:
            ring = self._rings.get(actor)
            s, a = ring.newest(window, since) if ring is not None else ((), ())
        if len(s) == 0:
            raise self._reject("no_history", f"actor {actor} has no recent decisions to credit")
        delta = self.alpha_h * w * value * decay ** np.arange(len(s), dtype=np.float64)
        with self._lock:
            self._feedback.append((s, a, delta))
            self.accepted += 1
        return len(s)

    def credit(self, s: int, a: int, value: float, *, w: float = 1.0) -> None:
        """Credit ``value`` to one explicit pair: Q(s, a) += alpha_h * w * value (queued
        like ``feedback``). Used for operator commands, whose (s, a) the sender knows."""
        value = self._check_value(value)
        w = self._check_w(w)
        if not (0 <= int(s) < self.n_states and 0 <= int(a) < self.n_actions):
            raise self._reject("unknown_state", f"pair ({s}, {a}) is outside the table")
        with self._lock:
            self._feedback.append(
                (
                    np.array([s], np.int64),
                    np.array([a], np.int64),
                    np.array([self.alpha_h * w * value]),
                )
            )
            self.accepted += 1

    def advise(self, potential: np.ndarray | Mapping[int, float] | None, *, w: float) -> None:
        """Install potential advice Phi (array (n_states,) or {state: value}); None clears it."""
        w = self._check_w(w)
        if potential is None:
            phi = None
        elif isinstance(potential, Mapping):
            phi = np.zeros(self.n_states)
            for key, val in potential.items():
                if isinstance(key, bool) or not isinstance(key, (int, np.integer)):
                    raise self._reject("unknown_state", f"advice state id {key!r} is not an int")
                if not 0 <= key < self.n_states:
                    raise self._reject(
                        "unknown_state",
                        f"advice state id {key} is outside [0, {self.n_states})",
                    )
                phi[key] = self._check_potential_value(val)
        else:
            phi = np.asarray(potential, dtype=np.float64)
            if phi.shape != (self.n_states,):
                raise self._reject(
                    "bad_shape",
                    f"advice potential has shape {phi.shape}, expected ({self.n_states},)",
                )
            if not np.isfinite(phi).all():
                raise self._reject("non_finite", "advice potential has non-finite values")
            if np.abs(phi).max(initial=0.0) > self.potential_bound:
                raise self._reject(
                    "out_of_bounds", f"advice potential exceeds ±{self.potential_bound:g}"
                )
            phi = phi.copy()
        with self._lock:
            self._advice = (phi, w)
            self.accepted += 1

    def _check_potential_value(self, val: float) -> float:
        try:
            val = float(val)
        except (TypeError, ValueError):
            raise self._reject("non_finite", f"advice value {val!r} is not a number") from None
        if not math.isfinite(val):
            raise self._reject("non_finite", f"advice value {val!r} is not finite")
        if abs(val) > self.potential_bound:
            raise self._reject(
                "out_of_bounds", f"advice value {val!r} exceeds ±{self.potential_bound:g}"
            )
        return val

    @property
    def nbytes(self) -> int:
        with self._lock:
            return sum(r.nbytes for r in self._rings.values())
