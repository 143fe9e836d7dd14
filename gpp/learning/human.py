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


class HumanChannel:
    """Validates, queues and credits human input for one learner.

    ``history`` bounds the recent-decision ring (actor, s, a, arrival time); memory is
    ``24 * history`` bytes. ``alpha_h`` is the step size of transition feedback,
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
        clock: Callable[[], float] = time.monotonic,
    ):
        self.n_states = int(n_states)
        self.n_actions = int(n_actions)
        self.alpha_h = float(alpha_h)
        self.value_bound = float(value_bound)
        self.potential_bound = float(potential_bound)
        self.clock = clock
        self._lock = threading.Lock()
        self._actor = np.full(history, -1, dtype=np.int64)
        self._s = np.zeros(history, dtype=np.int64)
        self._a = np.zeros(history, dtype=np.int64)
        self._t = np.zeros(history, dtype=np.float64)
        self._seq = np.full(history, -1, dtype=np.int64)  # arrival order, -1 = empty
        self._next = 0  # total decisions recorded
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
        cap = len(self._seq)
        if n > cap:  # only the newest ``cap`` can survive anyway
            s, a = s[-cap:], a[-cap:]
            self._next += n - cap
            n = cap
        with self._lock:
            seq = np.arange(self._next, self._next + n)
            idx = seq % cap
            self._actor[idx] = actor
            self._s[idx] = s
            self._a[idx] = a
            self._t[idx] = self.clock()
            self._seq[idx] = seq
            self._next += n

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
        with self._lock:
            mine = (self._actor == actor) & (self._seq >= 0)
            if seconds is not None:
                mine &= self._t >= self.clock() - seconds
            idx = np.flatnonzero(mine)
            idx = idx[np.argsort(-self._seq[idx], kind="stable")][:window]  # newest first
            s, a = self._s[idx].copy(), self._a[idx].copy()
        if len(idx) == 0:
            raise self._reject("no_history", f"actor {actor} has no recent decisions to credit")
        delta = self.alpha_h * w * value * decay ** np.arange(len(idx), dtype=np.float64)
        with self._lock:
            self._feedback.append((s, a, delta))
            self.accepted += 1
        return len(idx)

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
        return int(
            self._actor.nbytes + self._s.nbytes + self._a.nbytes + self._t.nbytes + self._seq.nbytes
        )
