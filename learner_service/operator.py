"""The learner's side of the operator console: human input and control, re-validated.

The console validates what an operator types, but the learner trusts no sender: every
message on ``human/**`` and ``control/**`` is decoded again here (finite numbers, |value|
within the configured bound, w in [0, 1], known actor, known state ids, known feature),
and a bad one is rejected with a counted reason (``OperatorInput.rejected``, in the
learner's stats under ``operator.rejected``). Nothing an operator sends can raise out of
the learner's loop.

``OperatorState`` is the one copy of the operator settings (w, pause, exploration);
``OperatorInput.handle`` decodes a message with ``fleet_wire.codec`` and dispatches it by
its type through one table.

Semantics (docs/protocol.md, "Operator messages"):

* pair_feedback: ``Q(s, a) += alpha_h * w * value`` for the one (s, a) it names (from
  `gpp run`, with the learner's w).
* feedback: ``value`` is credited to the actor's most recent decisions over the credit
  window (humans react late, TAMER-style), retroactively, with the current autonomy w
  (Eq. 5.3): ``Q(s_i, a_i) += alpha_h * w * value * decay**i`` for the i-th newest
  decision (i = 0 the newest). Applied at once (not at the next batch), so it takes effect
  even while the fleet is paused. w = 0 changes nothing. NOT policy-invariant.
* potential: Phi over abstract states (sparse, or a named feature expanded with
  ``problem.decode_costs``); later updates add ``F = gamma**k Phi(s') - Phi(s)`` weighted
  by w (Eq. 5.3). Policy-invariant (Ng, Harada and Russell) for w < 1.
* control: autonomy (w), pause/resume (the learner records it; actors obey), explore
  (recorded; actors apply it), policy_test (run next, in slices between the learner's
  other work; its result in the stats when done), stop.

Every decoded message spends a token of its sender's bucket and of one shared by all
(``rate_limit.RateLimit``: 10/s with bursts of 20 per sender by default); beyond that it is
refused as ``rate_limited``, so no console, authenticated or not, can drive Q with
thousands of rewards a second.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np

from fleet_wire import messages as m
from fleet_wire.codec import WireError, decode_control, decode_human
from gpp.learning.human import HumanInputError
from gpp.learning.learners import Learner
from gpp.learning.shaping import frobenius_potential, state_table
from gpp.problems.base import Problem
from learner_service.rate_limit import BURST, RATE, RateLimit

# HumanChannel's own reasons, mapped onto the wire's REJECT_REASONS.
_CHANNEL_REASON = {"non_finite": "nonfinite", "bad_shape": "length"}


class OperatorState:
    """The run's operator settings: w, pause and exploration, each kept in one place.

    Everything else reads them from here (feedback and advice crediting, the stats that
    consoles, ``gpp run`` and the recorder read). w is stored in the learner's shaper
    because the shaper applies it on every update (Eq. 5.3): a second copy is what let
    ``--autonomy`` and the shaper disagree until the first control message.
    """

    def __init__(self, learner: Learner, w: float):
        self._shaper = learner.shaper
        self.w = w
        self.paused = False
        self.greedy_prob: float | None = None  # None: the run config's behaviour policy
        self.eta: float | None = None

    @property
    def w(self) -> float:
        return self._shaper.w

    @w.setter
    def w(self, value: float) -> None:
        self._shaper.w = float(value)

    def explore(self) -> dict[str, float | None]:
        return {"greedy_prob": self.greedy_prob, "eta": self.eta}

    def wire(self) -> dict[str, Any]:
        """What a snapshot reply carries (``SnapshotMessage.operator``)."""
        return {"w": self.w, "paused": self.paused, **self.explore()}


class OperatorInput:
    """Validates and applies operator messages for one ``LearnerService``.

    ``actor_index`` maps a wire actor id to the learner's compact actor index (None when
    the actor never sent a batch: such feedback has nothing to credit).
    """

    def __init__(
        self,
        problem: Problem,
        learner: Learner,
        actor_index: Callable[[int], int | None],
        *,
        w: float,
        value_bound: float,
        potential_bound: float,
        alpha_h: float,
        policy_test: Callable[[str, int], None],
        stop: Callable[[str], None],
        rate: float = RATE,
        burst: float = BURST,
        explores: bool = True,
    ):
        self.problem, self.learner = problem, learner
        self.actor_index = actor_index
        self.value_bound, self.potential_bound = float(value_bound), float(potential_bound)
        self.learner.human.value_bound = self.value_bound
        self.learner.human.potential_bound = self.potential_bound
        self.learner.human.alpha_h = float(alpha_h)
        self.state = OperatorState(learner, w)
        self.run_policy_test, self.request_stop = policy_test, stop
        self.accepted: Counter[str] = Counter()  # by kind/command
        self.rejected: Counter[str] = Counter()  # by reason
        self.acks: dict[str, int] = {}  # sender -> last seq handled (accepted or not)
        # sender -> its last refused message (seq, reason, text): an ack alone would tell
        # the console "done" for a command that did nothing.
        self.refused: dict[str, dict[str, Any]] = {}
        # Refused at the cap on tracked senders: how many, and the last one (see handle).
        self.untracked: dict[str, Any] = {"count": 0, "last": None}
        self.explores = explores  # False: the behaviour policy never acts at random
        # Per-sender and overall token buckets (rate_limit.py); the shared bucket is four
        # senders' worth. Acks are kept for the senders the limit tracks, so forged ids
        # cannot grow the stats.
        self.limit = RateLimit(
            rate, burst, total_rate=4 * rate, total_burst=4 * burst,
            on_forget=self._forget,
        )  # fmt: skip
        self.credited = 0  # (s, a) increments applied
        self.reward_sum = 0.0  # sum of accepted feedback values (before w)
        self.last: dict[str, Any] | None = None  # the last accepted message, for the stats
        self.last_test: dict[str, Any] | None = None
        self._costs: np.ndarray | None = None

    # -- dispatch -----------------------------------------------------------------------------
    def handle(self, key: str, payload: bytes, kind: str) -> bool:
        """Handle one message from ``key`` (``kind``: control, or the human/<kind> chunk)."""
        msg = None
        try:
            if kind == m.Control.kind:
                msg = decode_control(payload, key)
            else:
                msg = decode_human(
                    kind,
                    payload,
                    n_states=self.problem.n_states,
                    n_actions=self.problem.n_actions,
                    value_bound=self.value_bound,
                    potential_bound=self.potential_bound,
                )
            allowed = self.limit.allow(msg.sender)
            # Acknowledged once decoded, whatever follows (the sender waits for it), if
            # its sender is tracked: a sender refused at the id cap leaves no trace of its
            # own, only the one last refusal in ``untracked`` (a console finds itself
            # there instead of waiting for an ack; forged ids cannot grow it).
            if msg.sender in self.limit:
                self._ack(msg.sender, msg.seq)
            elif not allowed:
                self.untracked["count"] += 1
                self.untracked["last"] = {"sender": msg.sender, "seq": msg.seq, "t": time.time()}
                raise WireError(
                    "rate_limited",
                    f"sender {msg.sender!r} is new while the learner tracks "
                    f"{self.limit.max_senders} senders and the oldest has sent within the "
                    f"last {self.limit.burst / self.limit.rate:g} s; try again shortly",
                )
            if not allowed:
                raise WireError(
                    "rate_limited",
                    f"sender {msg.sender!r} is over {self.limit.rate:g} messages/s "
                    f"(bursts of {self.limit.burst:g})",
                )
            self._handlers[type(msg)](msg)
            name = msg.command if isinstance(msg, m.Control) else msg.kind
            self.accepted[name] += 1
            if isinstance(msg, m.Control):
                self.last = {"kind": name, "sender": msg.sender, "seq": msg.seq, "t": time.time()}
            return True
        except WireError as exc:
            self._reject(exc.reason, str(exc), key, msg)
        except HumanInputError as exc:
            self._reject(_CHANNEL_REASON.get(exc.reason, exc.reason), str(exc), key, msg)
        except Exception as exc:  # the learner must survive anything an operator sends
            self._reject("apply_error", f"{type(exc).__name__}: {exc}", key, msg)
        return False

    @property
    def _handlers(self) -> dict[type, Callable[[Any], None]]:
        """What each message type does; every type the decoders return is here."""
        return {
            m.Feedback: self._feedback,
            m.PairFeedback: self._pair_feedback,
            m.Advice: self._advice,
            m.Autonomy: self._autonomy,
            m.Pause: self._pause,
            m.Resume: self._resume,
            m.Explore: self._explore,
            m.PolicyTest: self._policy_test,
            m.Stop: self._stop,
            m.OperatorCommand: self._command,
        }

    def _reject(self, reason: str, text: str, key: str, msg: Any = None) -> None:
        self.rejected[reason] += 1
        # Only a decoded message of a tracked sender: forged ids cannot grow the stats.
        if msg is not None and msg.sender in self.limit:
            self.refused[msg.sender] = {"seq": msg.seq, "reason": reason, "text": text}
        total = sum(self.rejected.values())
        if total <= 20 or total % 1000 == 0:  # say so, without flooding the log
            print(f"learner: rejected operator message on {key}: {text}", file=sys.stderr)

    def _forget(self, sender: str) -> None:
        self.acks.pop(sender, None)
        self.refused.pop(sender, None)

    def _ack(self, sender: str, seq: int) -> None:
        self.acks[sender] = max(seq, self.acks.get(sender, -1))

    # -- human input --------------------------------------------------------------------------
    def _feedback(self, fb: m.Feedback) -> None:
        index = self.actor_index(fb.actor)
        if index is None:
            raise WireError("unknown_actor", f"actor {fb.actor} has sent no transitions")
        n = self.learner.human.feedback(
            fb.value,
            actor=index,
            w=self.state.w,
            window=fb.window,
            seconds=fb.seconds,
            decay=fb.decay,
        )
        # Apply now: the operator judged the table as it is, and a paused fleet sends no
        # batches that would otherwise trigger the application.
        self.learner.apply_human()
        self._credited(fb, n, actor=fb.actor, window=fb.window)

    def _pair_feedback(self, fb: m.PairFeedback) -> None:
        self.learner.human.credit(fb.s, fb.a, fb.value, w=self.state.w)
        self.learner.apply_human()
        self._credited(fb, 1, s=fb.s, a=fb.a)

    def _credited(self, fb: m.Feedback | m.PairFeedback, n: int, **what: Any) -> None:
        """Count ``n`` credited pairs of ``fb`` and remember it for the stats."""
        self.credited += n
        self.reward_sum += fb.value
        self.last = {
            "kind": fb.kind,
            "sender": fb.sender,
            "seq": fb.seq,
            **what,
            "value": fb.value,
            "w": self.state.w,
            "credited": n,
            "t": time.time(),
        }

    def _advice(self, adv: m.Advice) -> None:
        if adv.clear:
            phi = None
        elif adv.feature is not None:
            phi = self._feature(adv.feature)
        else:
            phi = np.zeros(self.problem.n_states)
            phi[adv.states] = adv.values
        self.learner.human.advise(phi, w=self.state.w)
        self.learner.apply_human()
        self.last = {
            "kind": "potential",
            "sender": adv.sender,
            "seq": adv.seq,
            "clear": adv.clear,
            "feature": adv.feature,
            "states": 0 if adv.states is None else len(adv.states),
            "w": self.state.w,
            "t": time.time(),
        }

    def costs(self) -> np.ndarray:
        """J(s) of every abstract state (S, n, m), computed once on first use."""
        if self._costs is None:
            try:
                self._costs = state_table(self.problem.decode_costs, self.problem.n_states)
            except NotImplementedError as exc:
                raise WireError("unknown_feature", str(exc)) from None
        return self._costs

    def _feature(self, feature: dict[str, Any]) -> np.ndarray:
        costs, scale = self.costs(), float(feature["scale"])
        if feature["name"] == "frobenius":
            phi = scale * frobenius_potential(costs)
        else:
            i, j = feature["agent"], feature["task"]
            n, m = costs.shape[1:]
            if i >= n or j >= m:
                raise WireError(
                    "unknown_feature", f"agent {i} near task {j}: the problem has {n} x {m}"
                )
            phi = -scale * costs[:, i, j]
        if np.abs(phi).max(initial=0.0) > self.potential_bound:
            raise WireError(
                "out_of_bounds", f"expanded potential exceeds ±{self.potential_bound:g}"
            )
        return phi

    # -- control ------------------------------------------------------------------------------
    def _autonomy(self, msg: m.Autonomy) -> None:
        self.state.w = msg.w  # one w for every human source (Eq. 5.3)

    def _pause(self, msg: m.Pause) -> None:
        self.state.paused = True

    def _resume(self, msg: m.Resume) -> None:
        self.state.paused = False

    def _explore(self, msg: m.Explore) -> None:
        if not self.explores:
            raise WireError(
                "not_applicable",
                "this run's behaviour policy is lookahead, which never acts at random: "
                "explore sets the greedy probability of pi3, egreedy, linear and decay",
            )
        if msg.greedy_prob is not None:
            self.state.greedy_prob = msg.greedy_prob
        if msg.eta is not None:
            self.state.eta = msg.eta

    def _policy_test(self, msg: m.PolicyTest) -> None:
        # Run in slices by the learner's loop: the result replaces last_test when done.
        self.run_policy_test(msg.sender, msg.seq)

    def _stop(self, msg: m.Stop) -> None:
        self.request_stop("control/stop")

    def _command(self, msg: m.OperatorCommand) -> None:
        """For `gpp run`: the learner only acknowledges it."""

    # -- stats --------------------------------------------------------------------------------
    def counts(self) -> dict[str, Any]:
        """The whole-run counts a checkpoint carries (``load_counts`` restores them)."""
        return {
            "accepted": dict(self.accepted),
            "rejected": dict(self.rejected),
            "credited": self.credited,
            "reward_sum": self.reward_sum,
        }

    def load_counts(self, st: dict[str, Any]) -> None:
        self.accepted.update({str(k): int(v) for k, v in st.get("accepted", {}).items()})
        self.rejected.update({str(k): int(v) for k, v in st.get("rejected", {}).items()})
        self.credited = int(st.get("credited", 0))
        self.reward_sum = float(st.get("reward_sum", 0.0))

    def stats(self) -> dict[str, Any]:
        return {
            "w": self.state.w,
            "paused": self.state.paused,
            "explore": self.state.explore(),
            "value_bound": self.value_bound,
            "potential_bound": self.potential_bound,
            "alpha_h": self.learner.human.alpha_h,
            "advice_active": self.learner.shaper.advice is not None,
            "accepted": dict(self.accepted),
            "rejected": dict(self.rejected),
            "acks": dict(self.acks),
            "refused": dict(self.refused),
            "untracked": {**self.untracked, "max_senders": self.limit.max_senders},
            "credited": self.credited,
            "reward_sum": self.reward_sum,
            "last": self.last,
            "policy_test": self.last_test,
        }
