"""Intra-option learning (Sutton, Precup and Singh 1999) for the vrp's joint options.

A vrp option "agent i -> task j, for every i, until a task's status changes" is Markov:
from any full state its execution passes through, running the same option again gives
the rest of the same trajectory, to the same end state, in the remaining time. So every
abstract state s' the option passes through is a valid start of that option, with the
discounted remainder of its reward, and Q(s', o) can be updated from the one executed
option as if o had been chosen in s' (SMDP-Q's target, with the remaining duration):

    Q(s', o) <- Q(s', o) + alpha (r' + gamma^(k - tau) max_a Q(s2, a) - Q(s', o)),

where tau is the time the option reached s', r' its reward from tau on and s2 the state
it ended in. Where agents fly straight in a static world (agent=line, static env and
tasks, p_fail = 0, continuous time: the closed-form options of vrp.py), the full state at
time tau is exact: each allocated agent has moved min(v tau dt, its distance to the
target) along its line, nobody else moved, no task changed (any change ends the option).
The option is sampled at ``samples - 1`` evenly spaced interior times; each distinct
abstract state met (other than the option's start state, which gets the ordinary update)
is updated once, from the first time it was met. Rewards: the vrp's per-step penalties are
constant along an option and the goal reward is paid at its end, so with the start's
reward r = c (1 - gamma^k)/(1 - gamma) + G gamma^k the remainder from tau is
r' = (r - c (1 - gamma^tau)/(1 - gamma)) / gamma^tau.

``IntraOption`` wraps the problem: its ``decide`` runs the wrapped one unchanged (same
random numbers, same result) and queues the extra transitions, which the trainer applies
after the ordinary ones (``pop``). Enabled by TrainConfig ``intra_option`` (default off:
then nothing here runs). One-step learners only (smdp_q): a trace learner would chain
these rows as one episode's steps.
"""

from __future__ import annotations

import numpy as np

from gpp.params import ParamError
from gpp.problems.base import Batch, Decision, Problem
from gpp.problems.fleet import discounted_duration
from gpp.problems.vrp import Vrp
from gpp.transitions import Transitions

SAMPLES = 8  # the option's duration is cut into this many equal parts


def check_supported(problem: Problem, learner: str = "smdp_q") -> None:
    """One-line ParamError unless intra-option updates are exact for ``problem``."""
    p = getattr(problem, "params", None)
    ok = (
        isinstance(problem, Vrp)
        and getattr(problem, "smdp", False)
        and getattr(problem, "continuous", False)
        and problem.can_jump()
    )
    if not ok:
        got = f"{getattr(problem, 'name', '?')}" + (
            f" view={p.view} time={p.time} agent={p.agent} env={p.env} task={p.task} "
            f"p_fail={p.p_fail:g}"
            if p is not None and hasattr(p, "time")
            else ""
        )
        raise ParamError(
            "parameter 'intra_option' = true needs vrp options in continuous time with "
            "straight-line agents in a static world (view=smdp time=continuous agent=line "
            f"env=static task=static p_fail=0 jump=true): got {got}"
        )
    if learner != "smdp_q":
        raise ParamError(
            f"parameter 'intra_option' = true needs the one-step learner smdp_q, not "
            f"{learner!r} (its rows are not steps of one episode)"
        )


class IntraOption:
    """``problem`` whose decisions also queue intra-option transitions (see module)."""

    def __init__(self, problem: Problem, samples: int = SAMPLES):
        check_supported(problem)
        if samples < 2:
            raise ValueError(f"samples must be >= 2, got {samples}")
        self.base = problem
        self.samples = int(samples)
        self.pending: list[Transitions] = []
        self.extra_rows = 0

    def __getattr__(self, name):
        return getattr(self.base, name)

    def executed_allocation(self, state: Batch, action: np.ndarray) -> np.ndarray:
        """(B, n) allocation the option runs: unavailable tasks mean unallocated, as in
        FleetProblem._run_option (vrp locks nobody)."""
        alloc = self.base.options.decode(np.asarray(action, np.int64))
        free = self.base.free_task_mask(state)
        pad = np.concatenate([np.zeros((len(state), 1), bool), free], axis=1)
        ok = pad[np.arange(len(alloc))[:, None], alloc]
        return np.where(ok, alloc, 0)

    def along(self, start: Batch, alloc: np.ndarray, tau: np.ndarray) -> Batch:
        """Full states ``tau`` (dt units) into the options ``alloc`` from ``start`` (one row
        per row of ``start``): agents moved along their straight lines."""
        p = self.base.params
        mid = start.copy()
        mid["alloc"] = alloc.copy()
        target, has = self.base.targets(mid)
        delta = target - mid["pos"]
        length = np.sqrt(delta[..., 0] ** 2 + delta[..., 1] ** 2)
        inv = 1.0 / np.maximum(length, 1e-300)
        travelled = np.minimum(tau[:, None] * self.base.step_length, length) * has
        mid["pos"] = mid["pos"] + delta * (inv * travelled)[..., None]
        mid["dist"] = mid["dist"] + travelled
        mid["t"] = mid["t"] + tau
        mid["hour"] = (mid["hour"] + tau * (p.dt / 3600.0)) % 24.0
        return mid

    def passed(self, pre: Batch, s: np.ndarray, action: np.ndarray, dec: Decision):
        """The distinct abstract states the options of one decision passed through:
        (row of the decision, time tau, abstract state, full state) for each."""
        k = np.asarray(dec.duration, np.float64)
        live = np.flatnonzero(k > 0)
        Q = self.samples - 1
        rows = np.repeat(live, Q)
        tau = k[rows] * np.tile(np.arange(1, Q + 1) / self.samples, live.size)
        alloc = self.executed_allocation(pre, action)[rows]
        mid = self.along(pre.take(rows), alloc, tau)
        s_mid = self.base.observe(mid)
        # Per decision, each distinct state once, at the first time it was met (rows are
        # in time order within a decision; np.unique returns first occurrences).
        _, first = np.unique(np.stack([rows, s_mid], axis=1), axis=0, return_index=True)
        first = np.sort(first)
        first = first[s_mid[first] != s[rows[first]]]
        return rows[first], tau[first], s_mid[first], mid.take(first)

    def transitions(
        self,
        pre: Batch,
        s: np.ndarray,
        action: np.ndarray,
        dec: Decision,
        s2: np.ndarray,
        gamma: float,
    ) -> Transitions:
        """The intra-option rows of one decision made from full states ``pre``."""
        rows, tau, s_mid, mid = self.passed(pre, s, action, dec)
        k = np.asarray(dec.duration, np.float64)
        rate = self.base.constraint_reward(mid)  # the option's (constant) penalty rate
        r = np.asarray(dec.reward, np.float64)[rows]
        rest = (r - rate * discounted_duration(tau, gamma)) / np.power(gamma, tau)
        n = len(rows)
        return Transitions(
            episode=np.arange(n),
            step=np.zeros(n),
            s=s_mid,
            a=np.asarray(action)[rows],
            r=rest,
            k=k[rows] - tau,
            s2=np.asarray(s2)[rows],
            terminated=np.asarray(dec.terminated, bool)[rows],
            truncated=np.asarray(dec.truncated, bool)[rows],
            greedy=np.zeros(n, bool),
        )

    def decide(self, state, action, rng, gamma=1.0, budget=None) -> Decision:
        pre = state.copy()
        s = self.base.observe(pre)
        dec = self.base.decide(state, action, rng, gamma, budget)
        extra = self.transitions(pre, s, action, dec, self.base.observe(state), gamma)
        self.pending.append(extra)
        self.extra_rows += len(extra)
        return dec

    def pop(self) -> Transitions | None:
        """The queued intra-option rows (None if there are none), in decision order."""
        if not self.pending:
            return None
        parts, self.pending = self.pending, []
        fields = {
            f: np.concatenate([getattr(t, f) for t in parts])
            for f in ("step", "s", "a", "r", "k", "s2", "terminated", "truncated", "greedy")
        }
        n = len(fields["s"])
        return Transitions(episode=np.arange(n), **fields)
