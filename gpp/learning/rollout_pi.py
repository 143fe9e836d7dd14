"""Rollout policy iteration: learn, per canonical state, which action beats the base policy.

Plain SMDP-Q on an aggregated state learns E[gamma^T] for each action, and the spread of
T between the many instances that share one abstract state is far larger than the
difference the action makes, so the argmax is mostly noise (measured: on vrp-agent 2x3
it loses to the greedy heuristic it was seeded from). Comparing actions on the *same*
instance removes that spread: at every decision each action is simulated on a copy of
the full state and completed by the base policy (``LookaheadPolicy.scores``), and the
table learns the mean relative advantage of each action over the base's own choice,

    A(s, a) <- A(s, a) + alpha(s, a) (adv - A(s, a)),  adv = (T_base - T_a) / T_base,

which is SMDP-Q with a one-step, non-bootstrapping target (``terminated`` rows), so the
learner, its decaying step size and the value-table backends are the ones every other
run uses. The learned policy takes argmax_a A(s, a), keeping action 0 (the base's) on
ties and in unseen states (A = 0 there). Iterating with the learned policy as the next
base is approximate policy iteration with rollouts (Bertsekas and Tsitsiklis 1996;
Lagoudakis and Parr 2003). Experience comes from following the improved (lookahead)
policy, so the table is trained on the states that policy visits.

Two drivers share the advantage computation (``advantages``):

- ``learn_advantages``: rounds in one process with a fixed base per round (greedy, then
  the table of the round before), as ``scripts/scaling.py`` measures it;
- ``AdvantageRollout`` (``learner=rollout_pi``, ``policy=lookahead`` in ``TrainConfig``):
  the ``gpp.rollout.Rollout`` that ``gpp train`` and every fleet actor run through
  ``gpp.loop.RolloutLoop``. Its behaviour (``LookaheadBehaviour``) is the rollout policy
  over {the snapshot's table, greedy}, so the base improves with every snapshot
  (optimistic policy iteration) instead of once per round; each step returns the
  advantage rows of every episode's decision as an ordinary ``Transitions`` batch of
  terminated, zero-duration rows (s2 = s), which the learner applies with SMDP-Q like any
  other batch (target r, no bootstrap). The expensive part, B x K simulations to the end
  of the episode per step, is in the actor; the learner's work per row is one update.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from gpp.evaluation import greedy_policy, table_policy
from gpp.learning.behaviour import KIND_HEURISTIC, KIND_Q, Choice
from gpp.learning.learners import SMDPQ
from gpp.learning.lookahead import BasePolicy, LookaheadPolicy
from gpp.learning.observed_lookahead import ObservedLookahead, hides_state
from gpp.learning.sparse import make_table
from gpp.params import ParamError
from gpp.problems.base import Batch, Problem
from gpp.rollout import Rollout
from gpp.transitions import Transitions


def advantages(scores: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """From the (B, A) completion scores of a lookahead: (ok, adv, action).

    ``ok`` marks the actions whose advantage is defined (finite score, and finite for
    slot 0, the reference); ``adv = (T_0 - T_a) / T_0``, 0 elsewhere; ``action`` is the
    shortest completion (slot 0 when every action timed out).
    """
    ref = scores[:, :1]
    ok = np.isfinite(scores) & np.isfinite(ref)
    with np.errstate(invalid="ignore"):  # inf - inf where an action timed out: not ok
        adv = np.where(ok, (ref - scores) / np.maximum(ref, 1e-9), 0.0)
    action = np.where(np.isfinite(scores.min(axis=1)), scores.argmin(axis=1), 0)
    return ok, adv, action


def advantage_rows(
    episode: np.ndarray, step: np.ndarray, s: np.ndarray, ok: np.ndarray, adv: np.ndarray
) -> Transitions:
    """One terminated, zero-duration row (s, a, adv, s2 = s) per defined advantage."""
    r, c = np.nonzero(ok)
    n = len(r)
    return Transitions(
        episode=episode[r],
        step=step[r],
        s=s[r],
        a=c,
        r=adv[r, c],
        k=np.zeros(n),
        s2=s[r],
        terminated=np.ones(n, bool),
        truncated=np.zeros(n, bool),
        greedy=c == 0,
    )


@dataclass
class ScoredChoice(Choice):
    """A lookahead's decisions with the (B, A) completion scores they came from."""

    scores: np.ndarray | None = None


class LookaheadBehaviour:
    """``policy=lookahead``: the rollout policy over {the table it is given, greedy}.

    Every valid action of every episode is simulated to the end with each base; the
    shortest completion is taken (``LookaheadPolicy``). It never explores at random: the
    lookahead itself is the improvement step, and its scores (kept in the ``Choice``) are
    what ``AdvantageRollout`` turns into the table's training rows.
    """

    def __init__(
        self,
        problem: Problem,
        timeout: int | None = None,
        crn: bool = False,
        objective: str = "length",
        follow: str = "lookahead",
    ):
        self.problem, self.timeout = problem, timeout
        if follow not in ("lookahead", "table"):
            raise ValueError(f"follow must be lookahead or table, not {follow!r}")
        # config lookahead_follow: "table" acts on the table's own choice (slot 0 where it
        # has no row, as in the policy test) while the rows still come from the lookahead's
        # scores, so the table is trained where it goes itself (FollowTable, DAgger).
        self.follow = follow
        # Common random numbers (config lookahead_crn): every action of a decision plans
        # on the same draws, so an advantage measures the action, not the draw.
        self.crn = bool(crn)
        # What an observed lookahead scores (config lookahead_objective).
        self.objective = objective
        # Where the problem hides something (a waiting taxi fare's destination), the
        # rollouts plan on draws of it, never on the true value: the behaviour is a policy
        # the cabs could run. One draw per action and decision: the table averages the
        # advantages over its visits anyway, so more draws buy less per CPU second.
        self.observed = hides_state(problem)
        if objective != "length" and not self.observed:
            raise ParamError(
                f"parameter 'lookahead_objective' = {objective!r} applies to problems with "
                "hidden state (taxi) only: this problem's lookahead scores length"
            )

    def lookahead(self, learned) -> LookaheadPolicy:
        """The rollout policy over {``learned``, greedy} that this behaviour follows."""
        bases = [learned, greedy_policy]
        if self.observed:
            return ObservedLookahead(
                bases, timeout=self.timeout, objective=self.objective, crn=self.crn
            )
        return LookaheadPolicy(bases, timeout=self.timeout, crn=self.crn)

    def act(self, q, s, state: Batch, episode, rng) -> ScoredChoice:
        learned = table_policy(q)
        look = self.lookahead(learned)
        sc = look.scores(self.problem, state, s, rng=rng)
        _, _, action = advantages(sc)
        own = learned(self.problem, state, s)
        if self.follow == "table":
            action = own
        greedy = action == own
        kind = np.where(greedy, KIND_Q, KIND_HEURISTIC).astype(np.int8)
        return ScoredChoice(action.astype(np.int64), greedy, kind, scores=sc)

    def greedy_prob(self, episode) -> np.ndarray:
        # No random actions: every decision is the improved (lookahead) policy's.
        return np.ones(np.shape(episode))

    def steer(self, greedy_prob, eta) -> bool:
        return False  # nothing to steer: the learner refuses it to the console


class AdvantageRollout(Rollout):
    """The ``Rollout`` of ``learner=rollout_pi`` (see the module docstring).

    Episodes, restarts, episode ids, durations and finished-episode records are the
    plain rollout's; only what ``step`` returns differs: the advantage rows of the
    decisions made, not the decisions themselves. The behaviour policy must return the
    lookahead's scores (``LookaheadBehaviour``, possibly wrapped by an actor's schedule
    shift, which passes its ``Choice`` through).
    """

    def step(self) -> Transitions:
        p, state = self.problem, self.state
        s = self._s if self._s_of is state else p.observe(state)
        choice = self.policy.act(self.snapshot.q, s, state, self.episode, self.rng)
        scores = getattr(choice, "scores", None)
        if scores is None:
            raise TypeError("learner rollout_pi needs policy=lookahead (a scored behaviour)")
        ok, adv, _ = advantages(scores)
        out = advantage_rows(self.episode, self.steps.astype(np.int32), s, ok, adv)
        self._advance(state, *self._decide(state, choice.action))
        return out


@dataclass
class RolloutPIResult:
    learner: SMDPQ
    episodes: int
    decisions: int
    simulated: int
    wall_time: float
    iterations: int


def _stored_states(table, n_actions: int) -> np.ndarray:
    """States with any entry written (sparse) or non-zero (dense), sorted."""
    if hasattr(table, "items"):
        keys, _ = table.items()
        return np.unique(keys // n_actions)
    return np.flatnonzero(np.asarray(table.view()).any(axis=1))


def merge_rounds(new, old, n_actions: int) -> int:
    """Give ``new`` the rows of ``old`` for the states ``new`` never stored; returns how many.

    Round k's table holds advantages over round k-1's policy; where round k never came,
    that policy's own choice is the best known, so its row stays (policy iteration keeps
    the old action where no improvement was measured).
    """
    keep = np.setdiff1d(_stored_states(old, n_actions), _stored_states(new, n_actions))
    if keep.size:
        s = np.repeat(keep, n_actions)
        a = np.tile(np.arange(n_actions), keep.size)
        new.assign(s, a, old.rows(keep).reshape(-1))
    return int(keep.size)


class FollowTable:
    """The policy being learned, read live: the table's argmax, ``base`` where it has no row.

    ``follow="table"`` drives training with it, so the table is trained on the states it
    reaches itself (as in the policy test), not only on those the lookahead reaches
    (DAgger, Ross, Gordon and Bagnell 2011).
    """

    def __init__(self, q, base: BasePolicy):
        self.learned, self.base = table_policy(q, fallback=False), base

    def __call__(self, problem: Problem, state: Batch, s: np.ndarray) -> np.ndarray:
        action = self.learned(problem, state, s)
        unknown = ~(np.asarray(self.learned.q[s]) != 0).any(axis=1)
        if unknown.any():
            action = np.where(unknown, self.base(problem, state, s), action)
        return action


def learn_advantages(
    problem: Problem,
    *,
    episodes: int = 2000,
    batch: int = 256,
    iterations: int = 1,
    seed: int = 0,
    alpha: float = 0.5,
    alpha_d: float = 0.05,
    table: str = "sparse",
    base: BasePolicy | None = None,
    fresh: bool = False,
    follow: str = "lookahead",
    progress=None,
    observed: bool = False,
    objective: str = "length",
    samples: int = 1,
    crn: bool = False,
) -> RolloutPIResult:
    """Learn A(s, a) over ``iterations`` rounds of ``episodes`` training episodes each.

    Round 1 uses the problem's greedy heuristic as base; each later round uses the
    policy learned so far (greedy where it has no preference). With ``fresh`` every round
    averages into a new table (its targets are advantages over that round's base only,
    instead of joining the earlier rounds' averages at a decayed step size) and keeps the
    previous round's rows where it saw nothing (``merge_rounds``). ``follow`` picks the
    policy whose states training visits: ``lookahead`` (the improved policy) or ``table``
    (the table being learned, ``FollowTable``).

    The training rollouts see the full state, hidden parts included, unless ``observed``:
    then they plan on draws of what the policy cannot observe (``ObservedLookahead``,
    scored by ``objective``), ``samples`` futures per action, common to the actions of
    a decision with ``crn``.
    """
    if follow not in ("lookahead", "table"):
        raise ValueError(f"follow must be lookahead or table, not {follow!r}")

    def new_learner():
        tab = make_table(table, problem.n_states, problem.n_actions, counts=alpha_d > 0)
        return SMDPQ(
            problem.n_states, problem.n_actions, alpha=alpha, alpha_d=alpha_d, gamma=1.0, table=tab
        )

    learner = new_learner()
    t0 = time.perf_counter()
    rng = np.random.default_rng([seed, 7])
    decisions = simulated = 0
    row_id = 0
    current = base or greedy_policy
    for it in range(iterations):
        if fresh and it > 0:
            previous, learner = learner, new_learner()
        if observed:
            look = ObservedLookahead(
                [current], seed=seed + 1000 * it, samples=samples, objective=objective, crn=crn
            )
        else:
            look = LookaheadPolicy([current], seed=seed + 1000 * it, samples=samples, crn=crn)
        follower = FollowTable(learner.table.view(), current) if follow == "table" else None
        started = 0
        state = problem.reset(rng, min(batch, episodes))
        started = len(state)
        alive = np.ones(len(state), bool)
        while alive.any():
            budget = np.maximum(problem.t_max - state["t"], 0)
            live = alive & ~problem.done(state) & (budget > 0)
            idx = np.flatnonzero(live)
            if idx.size == 0:
                break
            sub = state.take(idx)
            s = problem.observe(sub)
            sc = look.scores(problem, sub, s)  # (b, A), inf for invalid actions
            ok, adv, action = advantages(sc)
            if follower is not None:
                # Read before this wave's update, as the lookahead's choice is.
                action = follower(problem, sub, s)
            n = int(ok.sum())
            if n:
                # Every row its own episode id: one wave, every row reading the table as
                # it was before the batch.
                rows = advantage_rows(np.zeros(len(s), np.int64), np.zeros(len(s)), s, ok, adv)
                rows.episode = np.arange(row_id, row_id + n)
                learner.update(rows)
                row_id += n
            full = np.zeros(len(state), np.int64)
            full[idx] = action
            problem.decide(state, full, rng, budget=budget)
            decisions += idx.size
            simulated += idx.size * problem.n_actions
            ended = alive & (problem.done(state) | (state["t"] >= problem.t_max))
            if ended.any():
                # Restart finished episodes while the round still has some to start.
                room = max(episodes - started, 0)
                fresh_ids = np.flatnonzero(ended)[:room]
                if fresh_ids.size:
                    mask = np.zeros(len(state), bool)
                    mask[fresh_ids] = True
                    problem.reset_where(state, mask, rng)
                    started += fresh_ids.size
                alive &= ~(ended & ~np.isin(np.arange(len(state)), fresh_ids))
        if fresh and it > 0:
            merge_rounds(learner.table, previous.table, problem.n_actions)
        if progress is not None:
            progress(it, learner)
        current = table_policy(learner.table.view())
    return RolloutPIResult(
        learner, episodes * iterations, decisions, simulated, time.perf_counter() - t0, iterations
    )
