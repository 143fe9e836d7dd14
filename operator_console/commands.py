"""What an operator may ask for, checked before anything is sent (no Zenoh here).

Every check raises ``ConsoleError`` with a one-line message; the CLI prints it and exits
with code 2, the terminal UI shows it on its message line. The learner validates every
message again on arrival (learner_service/operator.py): the console's checks are for the
operator's benefit, not the system's safety.

Which advice is safe (shown by the console next to every send):

* potential advice (``advise``) becomes F = gamma**k Phi(s') - Phi(s): guaranteed not to
  change the optimal policy (Ng, Harada and Russell 1999), only how fast it is learned;
* transition feedback (``reward``) edits Q(s, a) of the watched actor's recent decisions
  directly: NOT guaranteed safe, it can change the learned policy (that is its point).
"""

from __future__ import annotations

import math

from fleet_wire.messages import DEFAULT_HUMAN_BOUND, MAX_WINDOW
from gpp.params import ParamError

SAFE_NOTE = {
    "feedback": "transition feedback is NOT policy-invariant: it can change the learned policy",
    "potential": "potential advice is policy-invariant (Ng, Harada, Russell): safe",
}
DEFAULT_VALUE_BOUND = DEFAULT_HUMAN_BOUND  # until the learner's stats say otherwise


class ConsoleError(ParamError):
    """An operator request that cannot be sent; the message is one line."""


def number(name: str, value: object) -> float:
    """``value`` as a finite float (strings are parsed: the CLI and TUI pass text)."""
    if isinstance(value, bool):
        raise ConsoleError(f"{name} {value!r} is not a number")
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ConsoleError(f"{name} {value!r} is not a number") from None
    if not math.isfinite(x):
        raise ConsoleError(f"{name} {value!r} is not a finite number")
    return x


def check_value(value: object, bound: float) -> float:
    """A reward value: finite and within ±bound (the learner's configured bound)."""
    x = number("reward", value)
    if abs(x) > bound:
        raise ConsoleError(f"reward {x:g} is outside the bound ±{bound:g}; nothing sent")
    return x


def check_unit(name: str, value: object) -> float:
    """A weight or probability in [0, 1] (w, greedy_prob, eta)."""
    x = number(name, value)
    if not 0.0 <= x <= 1.0:
        raise ConsoleError(f"{name} = {x:g} must be in [0, 1]; nothing sent")
    return x


def check_window(window: object) -> int:
    if isinstance(window, bool) or not isinstance(window, int) or not 1 <= window <= MAX_WINDOW:
        raise ConsoleError(f"credit window {window!r} must be an integer in [1, {MAX_WINDOW}]")
    return window


def check_decay(decay: object) -> float:
    x = number("decay", decay)
    if not 0.0 < x <= 1.0:
        raise ConsoleError(f"decay = {x:g} must be in (0, 1]; nothing sent")
    return x


def check_seconds(seconds: object | None) -> float | None:
    if seconds is None:
        return None
    x = number("seconds", seconds)
    if x <= 0:
        raise ConsoleError(f"credit seconds = {x:g} must be > 0; nothing sent")
    return x


def check_actor(actor: object, live: list[int]) -> int:
    """An actor id that is in the fleet right now."""
    if isinstance(actor, bool) or not isinstance(actor, int) or actor < 0:
        raise ConsoleError(f"actor {actor!r} is not an actor id")
    if actor not in live:
        have = ", ".join(map(str, live)) or "none"
        raise ConsoleError(f"unknown actor {actor}: live actors are {have}; nothing sent")
    return actor


def check_states(states: list[int], values: list[float], n_states: int | None, bound: float):
    """Sparse potential advice: state ids in [0, n_states), finite values within ±bound."""
    if len(states) != len(values) or not states:
        raise ConsoleError("advice needs as many values as state ids (and at least one)")
    for s in states:
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise ConsoleError(f"advice state id {s!r} is not a state id")
        if n_states is not None and s >= n_states:
            raise ConsoleError(f"unknown state {s}: the run has {n_states} states; nothing sent")
    out = [number("advice value", v) for v in values]
    for v in out:
        if abs(v) > bound:
            raise ConsoleError(f"advice value {v:g} exceeds ±{bound:g}; nothing sent")
    return states, out
