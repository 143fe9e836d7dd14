"""Repeatable human input: a replayed file of timed commands, or the thesis's simulated human.

Replay files are JSON lines or TOML, one event per line / ``[[event]]`` table, each with
``t`` (seconds from the start) and ``do`` (reward, advise, autonomy, pause, resume, stop,
explore, test) plus that command's arguments::

    {"t": 0.5, "do": "autonomy", "w": 0.3}
    {"t": 1.0, "do": "reward", "actor": 0, "value": 1.0, "window": 5}
    {"t": 2.0, "do": "advise", "near": [0, 1], "scale": 0.5}

The simulated human (Eq. 5.4-5.6) watches one actor's transitions and every ``period``
seconds rewards that actor's newest decision with R_H = ||J(s)||_F - gamma ||J(s')||_F
(clipped to the learner's bound): it values transitions that bring agents closer to tasks
on average, which is suboptimal for pickup and delivery, as a real human would be.
"""

from __future__ import annotations

import json
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from fleet_wire.adapters import fetch_latest
from fleet_wire.protocol import WireError, decode_transitions
from gpp.learning.shaping import frobenius_potential
from gpp.train import make_config, make_problem
from operator_console.client import ConsoleClient
from operator_console.commands import ConsoleError

ACTIONS = ("reward", "advise", "autonomy", "pause", "resume", "stop", "explore", "test")


def load_events(path: str | Path) -> list[dict[str, Any]]:
    """Events of a replay file, sorted by time; a malformed one raises ConsoleError."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConsoleError(f"script '{path}' cannot be read: {exc.strerror}") from None
    events: list[dict[str, Any]] = []
    if path.suffix == ".toml":
        try:
            events = list(tomllib.loads(text).get("event", []))
        except tomllib.TOMLDecodeError as exc:
            raise ConsoleError(f"script '{path}': {exc}") from None
    else:
        for n, line in enumerate(text.splitlines(), 1):
            if line.strip() and not line.lstrip().startswith("#"):
                try:
                    events.append(json.loads(line))
                except json.JSONDecodeError as exc:
                    raise ConsoleError(f"script '{path}' line {n}: {exc.msg}") from None
    for n, ev in enumerate(events, 1):
        if not isinstance(ev, dict) or ev.get("do") not in ACTIONS:
            raise ConsoleError(f"script '{path}' event {n}: 'do' must be one of {ACTIONS}")
        t = ev.get("t", 0)
        if isinstance(t, bool) or not isinstance(t, int | float) or not t >= 0:
            raise ConsoleError(f"script '{path}' event {n}: 't' must be seconds >= 0")
    return sorted(events, key=lambda e: e.get("t", 0))


def perform(client: ConsoleClient, ev: dict[str, Any]) -> dict[str, Any]:
    """Carry out one event through the command layer."""
    do = ev["do"]
    if do == "reward":
        return client.reward(
            int(ev["actor"]),
            ev["value"],
            int(ev.get("window", 1)),
            seconds=ev.get("seconds"),
            decay=ev.get("decay", 1.0),
        )
    if do == "advise":
        near = ev.get("near")
        return client.advise(
            states=ev.get("states"),
            values=ev.get("values"),
            near=None if near is None else (int(near[0]), int(near[1])),
            frobenius=bool(ev.get("frobenius", False)),
            scale=ev.get("scale", 1.0),
            clear=bool(ev.get("clear", False)),
        )
    if do == "autonomy":
        return client.autonomy(ev["w"])
    if do == "explore":
        return client.explore(ev.get("greedy_prob"), ev.get("eta"))
    if do == "test":
        return client.policy_test()
    return getattr(client, do)()


def replay(
    client: ConsoleClient,
    events: list[dict[str, Any]],
    *,
    say: Callable[[str], None] = print,
    should_stop: Callable[[], bool] = lambda: False,
) -> int:
    """Replay events at their times; returns the number of rejected (not sent) events."""
    t0, failed = time.monotonic(), 0
    for ev in events:
        while time.monotonic() - t0 < ev.get("t", 0):
            if should_stop():
                return failed
            time.sleep(0.01)
        try:
            rec = perform(client, ev)
            say(f"t={time.monotonic() - t0:6.2f}s {ev['do']}: sent (acked {rec['acked']})")
        except (ConsoleError, KeyError, ValueError, TypeError) as exc:
            failed += 1
            say(f"t={time.monotonic() - t0:6.2f}s {ev['do']}: {exc}")
    return failed


class SimulatedHuman:
    """The simulated human of Eq. 5.4-5.6, watching one actor over Zenoh."""

    def __init__(self, client: ConsoleClient, actor: int):
        self.client, self.actor = client, int(actor)
        reply = fetch_latest(client.session, client.keys, timeout=2.0, who="simulated human")
        if reply is None or reply.config is None:
            raise ConsoleError(f"no learner answered on {client.keys.policy_latest}")
        config = make_config(reply.config, where=" in the learner's run config")
        self.gamma = config.gamma
        self.problem = make_problem(config.problem, config.overrides)
        self.sub = client.session.declare_subscriber(
            client.keys.transitions(self.actor), zenoh.handlers.RingChannel(4)
        )
        self.newest: tuple[int, int] | None = None  # (s, s2) of the newest decision seen
        self.sent = 0

    def _norm(self, s: np.ndarray) -> np.ndarray:
        """||J(s)||_F of Eq. 5.6."""
        return -frobenius_potential(self.problem.decode_costs(s))

    def reward_of(self, s: int, s2: int) -> float:
        """Eq. 5.5: R_H = F[J(s)] - gamma F[J(s')]."""
        n = self._norm(np.asarray([s, s2]))
        return float(n[0] - self.gamma * n[1])

    def step(self) -> dict[str, Any] | None:
        """Look at the newest decision and reward it (None if nothing new to judge)."""
        while (sample := self.sub.try_recv()) is not None:
            try:
                b = decode_transitions(
                    sample.payload.to_bytes(), self.problem.n_states, self.problem.n_actions
                ).batch
            except WireError:
                continue
            if len(b):
                self.newest = (int(b.s[-1]), int(b.s2[-1]))
        if self.newest is None:
            return None
        value = self.reward_of(*self.newest)
        bound = self.client.value_bound
        self.newest = None
        rec = self.client.reward(self.actor, float(np.clip(value, -bound, bound)), 1, wait=False)
        self.sent += 1
        return rec

    def run(
        self,
        period: float,
        duration: float,
        *,
        say: Callable[[str], None] = print,
        should_stop: Callable[[], bool] = lambda: False,
    ) -> int:
        end = time.monotonic() + duration
        while time.monotonic() < end and not should_stop():
            try:
                rec = self.step()
                if rec is not None:
                    say(f"simulated human: actor {self.actor} reward {rec['value']:+.3f}")
            except ConsoleError as exc:
                say(f"simulated human: {exc}")
            time.sleep(period)
        try:
            self.sub.undeclare()
        except zenoh.ZError:
            pass
        return self.sent
