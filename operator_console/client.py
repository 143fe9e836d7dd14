"""``ConsoleClient``: the operator's commands over Zenoh, used by the CLI, the TUI and scripts.

Every command is validated first (operator_console/commands.py) and checked against the
live run: the console must still have its router, the learner must be present, a reward
must name a live actor. Only then is one message published (reliable, BLOCK). With
``wait`` the call returns after the learner's stats acknowledge the message (its
``operator.acks[sender] >= seq``), so a script knows its input was handled.

Stats and fleet membership are pulled from channels, never handled in callbacks.
"""

from __future__ import annotations

import os
import time
import uuid
from typing import Any

import numpy as np
import zenoh

from fleet_wire.protocol import (
    Advice,
    Autonomy,
    Control,
    Explore,
    Feedback,
    Keys,
    Pause,
    PolicyTest,
    Resume,
    Stats,
    Stop,
    WireError,
    decode_stats,
    encode_advice,
    encode_control,
    encode_feedback,
)
from fleet_wire.zsession import reliable_publisher, undeclare_all
from operator_console import commands as c
from operator_console.commands import ConsoleError

# How long `policy_test(wait=True)` waits for a result after the acknowledgement: a test
# of 2,000 episodes at vrp-agent 10x30 takes seconds, run in slices between ingest.
TEST_WAIT_S = 60.0


class ConsoleClient:
    """One console's connection to run ``run``."""

    def __init__(
        self,
        zenoh_config: zenoh.Config,
        run: str,
        *,
        sender: str | None = None,
        value_bound: float | None = None,
        ack_timeout: float = 5.0,
    ):
        self.keys = Keys(run)
        self.sender = sender or f"console-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        self._bound = value_bound
        self.ack_timeout = ack_timeout
        self.seq = 0
        self.sent: dict[str, Any] = {"messages": 0, "rewards": 0, "reward_sum": 0.0}
        self.history: list[dict[str, Any]] = []  # what this console sent, newest last
        self.stats: dict[str, Stats] = {}  # "role/id" -> newest stats
        self.bad_stats = 0  # stats messages that did not decode (not the operator's problem)
        self._pubs: dict[str, zenoh.Publisher] = {}
        try:
            self.session = zenoh.open(zenoh_config)
        except zenoh.ZError as exc:
            from fleet_wire.zsession import refusal

            text = refusal(zenoh_config) or str(exc).split(" at /")[0].strip()
            raise ConsoleError(f"console cannot reach its router: {text}") from None
        self.stats_sub = self.session.declare_subscriber(
            self.keys.stats_all, zenoh.handlers.FifoChannel(1024)
        )

    # -- lifecycle ----------------------------------------------------------------------------
    def close(self) -> None:
        for pub in self._pubs.values():
            try:
                pub.undeclare()
            except zenoh.ZError:
                pass
        undeclare_all(self, ("stats_sub",))
        self.session.close()

    def __enter__(self) -> ConsoleClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- what the console sees ----------------------------------------------------------------
    def poll(self) -> None:
        """Take every stats message that arrived since the last call."""
        while (sample := self.stats_sub.try_recv()) is not None:
            try:
                msg = decode_stats(sample.payload.to_bytes())
            except WireError:
                self.bad_stats += 1
                continue
            self.stats[f"{msg.role}/{msg.ident}"] = msg

    @property
    def learner(self) -> Stats | dict[str, Any]:
        """The learner's newest stats (an empty map before the first arrives)."""
        self.poll()
        return self.stats.get("learner/0", {})

    def has_router(self) -> bool:
        try:
            return bool(list(self.session.info.routers_zid()))
        except zenoh.ZError:
            return False

    def fleet(self, timeout: float = 1.0) -> dict[str, list[int]]:
        """Liveliness: {"learner": [...], "actor": [...]} present now."""
        out: dict[str, list[int]] = {"learner": [], "actor": []}
        for reply in self.session.liveliness().get(self.keys.alive_all, timeout=timeout):
            if reply.ok is None:
                continue
            role, ident = str(reply.ok.key_expr).split("/")[-2:]
            if role in out and ident.isdigit():
                out[role].append(int(ident))
        return {k: sorted(v) for k, v in out.items()}

    @property
    def value_bound(self) -> float:
        """The learner's configured bound (from its stats), else the console's own."""
        op = self.learner.get("operator") or {}
        if self._bound is not None:
            return min(self._bound, op.get("value_bound", self._bound))
        return float(op.get("value_bound", c.DEFAULT_VALUE_BOUND))

    def status(self) -> dict[str, Any]:
        """The operator's dashboard as a dict (see README.md for the fields)."""
        st = self.learner
        op = st.get("operator") or {}
        actors = {k: v for k, v in self.stats.items() if k.startswith("actor/")}
        return {
            "fleet": self.fleet(),
            "router": self.has_router(),
            "version": st.get("version"),
            "episodes": st.get("episodes"),
            "transitions": st.get("transitions"),
            "transitions_per_s": st.get("transitions_per_s"),
            "worst_lag": st.get("worst_lag"),
            "test_gap_to_greedy": st.get("test_gap_to_greedy"),
            "policy_test": op.get("policy_test"),
            "w": op.get("w"),
            "paused": op.get("paused"),
            "explore": op.get("explore"),  # the console's greedy_prob/eta (None: the config's)
            "human_accepted": op.get("accepted", {}),
            "human_rejected": op.get("rejected", {}),
            "refused": op.get("refused", {}),  # sender -> its last refused message, and why
            "rejected": st.get("rejected", {}),
            "stats_rejected": self.bad_stats,  # stats messages this console could not decode
            "sent": dict(self.sent),
            "actors": {
                k.split("/")[1]: {
                    "paused": v.get("paused"),
                    "greedy_prob": v.get("greedy_prob"),
                    "eta": v.get("eta"),
                    "lag": v.get("lag"),
                    "sent_transitions": v.get("sent_transitions"),
                }
                for k, v in sorted(actors.items())
            },
        }

    # -- sending ------------------------------------------------------------------------------
    def _ready(self) -> dict[str, list[int]]:
        """Refuse to send into the void: router connected and a learner present."""
        if not self.has_router():
            raise ConsoleError("console has lost its router; nothing sent")
        fleet = self.fleet()
        if not fleet["learner"]:  # a loaded machine can answer late: ask once more, longer
            fleet = self.fleet(timeout=3.0)
        if not fleet["learner"]:
            raise ConsoleError(f"no learner is running in run '{self.keys.run}'; nothing sent")
        return fleet

    def _send(self, key: str, payload: bytes, record: dict[str, Any], wait: bool) -> dict:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = reliable_publisher(self.session, key)
        pub.put(payload)
        seq, self.seq = self.seq, self.seq + 1
        self.sent["messages"] += 1
        record = {**record, "seq": seq, "t": time.time(), "acked": None}
        self.history.append(record)
        del self.history[:-200]
        if wait:
            record["acked"] = self.wait_ack(seq)
            refused = ((self.learner.get("operator") or {}).get("refused") or {}).get(self.sender)
            if record["acked"] and isinstance(refused, dict) and refused.get("seq") == seq:
                record["refused"] = str(refused.get("text", refused.get("reason", "")))
            elif not record["acked"] and (why := self._untracked(seq)) is not None:
                record["refused"] = why
        return record

    def wait_ack(self, seq: int, timeout: float | None = None) -> bool:
        """True once the learner's stats show it handled this console's message ``seq``;
        False after the timeout, or at once if it was refused untracked (``_untracked``)."""
        deadline = time.monotonic() + (self.ack_timeout if timeout is None else timeout)
        while time.monotonic() < deadline:
            acks = (self.learner.get("operator") or {}).get("acks", {})
            if acks.get(self.sender, -1) >= seq:
                return True
            if self._untracked(seq) is not None:
                return False
            time.sleep(0.02)
        return False

    def _untracked(self, seq: int) -> str | None:
        """Why the learner refused this console's message ``seq`` without tracking it (its
        sender table was full), if its stats' one last such refusal is this message."""
        untracked = (self.learner.get("operator") or {}).get("untracked") or {}
        last = untracked.get("last") or {}
        if last.get("sender") != self.sender or int(last.get("seq", -1)) < seq:
            return None
        return (
            f"the learner tracks {untracked.get('max_senders', '?')} senders, all heard from "
            "within the last 2 s, and takes a new one once the oldest is quiet (a flood of "
            "sender ids, or that many consoles); try again shortly"
        )

    def reward(
        self,
        actor: int,
        value: float,
        window: int = 1,
        *,
        seconds: float | None = None,
        decay: float = 1.0,
        wait: bool = True,
    ) -> dict[str, Any]:
        """Transition feedback for ``actor``'s last ``window`` decisions (NOT safe)."""
        value = c.check_value(value, self.value_bound)
        window = c.check_window(window)
        seconds, decay = c.check_seconds(seconds), c.check_decay(decay)
        actor = c.check_actor(actor, self._ready()["actor"])
        fb = Feedback(actor, value, window, seconds, decay, self.seq, self.sender)
        rec = self._send(
            self.keys.human("feedback"),
            encode_feedback(fb),
            {"kind": "feedback", "actor": actor, "value": value, "window": window},
            wait,
        )
        self.sent["rewards"] += 1
        self.sent["reward_sum"] += value
        return rec

    def advise(
        self,
        *,
        states: list[int] | None = None,
        values: list[float] | None = None,
        near: tuple[int, int] | None = None,
        frobenius: bool = False,
        scale: float = 1.0,
        clear: bool = False,
        wait: bool = True,
    ) -> dict[str, Any]:
        """Potential advice (safe): sparse Phi, 'agent i near task j', the Frobenius
        potential of Eq. 5.4, or clear."""
        bound = float((self.learner.get("operator") or {}).get("potential_bound", 1e6))
        feature = None
        if clear:
            pass
        elif states is not None:
            states, values = c.check_states(list(states), list(values or []), None, bound)
        elif near is not None or frobenius:
            scale = c.number("scale", scale)
            if abs(scale) > bound:
                raise ConsoleError(f"advice scale {scale:g} exceeds ±{bound:g}; nothing sent")
            feature = {"name": "frobenius", "scale": scale}
            if near is not None:
                i, j = near
                if min(i, j) < 0:
                    raise ConsoleError(f"agent {i} / task {j} must be >= 0; nothing sent")
                feature = {"name": "near", "agent": i, "task": j, "scale": scale}
        else:
            raise ConsoleError("advice needs states and values, a feature, or clear")
        self._ready()
        adv = Advice(
            states=None if states is None else np.asarray(states, np.int64),
            values=None if values is None else np.asarray(values, np.float64),
            feature=feature,
            clear=clear,
            seq=self.seq,
            sender=self.sender,
        )
        what = {"kind": "potential", "feature": feature, "clear": clear}
        return self._send(self.keys.human("potential"), encode_advice(adv), what, wait)

    def _control(self, kind: type[Control], wait: bool, **args: Any) -> dict[str, Any]:
        self._ready()
        payload = encode_control(kind(seq=self.seq, sender=self.sender, **args))
        record = {"kind": kind.command, **args}
        return self._send(self.keys.control(kind.command), payload, record, wait)

    def autonomy(self, w: float, wait: bool = True) -> dict[str, Any]:
        """Set the human weight w of Eq. 5.3 (0 = autonomous, 1 = manual)."""
        return self._control(Autonomy, wait, w=c.check_unit("w", w))

    def pause(self, wait: bool = True) -> dict[str, Any]:
        return self._control(Pause, wait)

    def resume(self, wait: bool = True) -> dict[str, Any]:
        return self._control(Resume, wait)

    def stop(self, wait: bool = True) -> dict[str, Any]:
        return self._control(Stop, wait)

    def explore(
        self, greedy_prob: float | None = None, eta: float | None = None, wait: bool = True
    ) -> dict[str, Any]:
        """Set the actors' greedy probability (the thesis's epsilon) and/or pi_3's eta."""
        if greedy_prob is None and eta is None:
            raise ConsoleError("explore needs --greedy-prob and/or --eta")
        args = {
            "greedy_prob": None
            if greedy_prob is None
            else c.check_unit("greedy_prob", greedy_prob),
            "eta": None if eta is None else c.check_unit("eta", eta),
        }
        return self._control(Explore, wait, **args)

    def policy_test(self, wait: bool = True, timeout: float = TEST_WAIT_S) -> dict[str, Any]:
        """Ask the learner for a policy test. It runs in slices between the learner's other
        work, after the acknowledgement; with ``wait``, this waits up to ``timeout`` s more
        for its result (``result``: also ``status()["policy_test"]``; None if it did not
        come)."""
        rec = self._control(PolicyTest, wait)
        if wait and rec["acked"] and not rec.get("refused"):
            rec["result"] = self.wait_test(rec["seq"], timeout)
        return rec

    def wait_test(self, seq: int, timeout: float = TEST_WAIT_S) -> dict[str, Any] | None:
        """The learner's answer to this console's test request ``seq`` (or a later one)."""
        deadline = time.monotonic() + timeout
        while True:
            test = (self.learner.get("operator") or {}).get("policy_test") or {}
            if test.get("sender") == self.sender and int(test.get("seq", -1)) >= seq:
                return test
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.02)
