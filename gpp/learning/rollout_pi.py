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
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from gpp.evaluation import table_policy
from gpp.learning.learners import SMDPQ
from gpp.learning.lookahead import BasePolicy, LookaheadPolicy
from gpp.learning.sparse import make_table
from gpp.problems.base import Problem
from gpp.transitions import Transitions


@dataclass
class RolloutPIResult:
    learner: SMDPQ
    episodes: int
    decisions: int
    simulated: int
    wall_time: float
    iterations: int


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
    progress=None,
) -> RolloutPIResult:
    """Learn A(s, a) over ``iterations`` rounds of ``episodes`` training episodes each.

    Round 1 uses the problem's greedy heuristic as base; each later round uses the
    policy learned so far (greedy where it has no preference).
    """
    from gpp.evaluation import greedy_policy

    tab = make_table(table, problem.n_states, problem.n_actions, counts=alpha_d > 0)
    learner = SMDPQ(
        problem.n_states, problem.n_actions, alpha=alpha, alpha_d=alpha_d, gamma=1.0, table=tab
    )
    t0 = time.perf_counter()
    rng = np.random.default_rng([seed, 7])
    decisions = simulated = 0
    row_id = 0
    current = base or greedy_policy
    for it in range(iterations):
        look = LookaheadPolicy([current], seed=seed + 1000 * it)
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
            ref = sc[:, :1]
            ok = np.isfinite(sc) & np.isfinite(ref)
            adv = np.where(ok, (ref - sc) / np.maximum(ref, 1e-9), 0.0)
            r, c = np.nonzero(ok)
            n = len(r)
            if n:
                learner.update(
                    Transitions(
                        episode=np.arange(row_id, row_id + n),
                        step=np.zeros(n),
                        s=s[r],
                        a=c,
                        r=adv[r, c],
                        k=np.zeros(n),
                        s2=s[r],
                        terminated=np.ones(n, bool),
                        truncated=np.zeros(n, bool),
                        greedy=c == 0,
                    )
                )
                row_id += n
            action = np.where(np.isfinite(sc.min(axis=1)), sc.argmin(axis=1), 0)
            full = np.zeros(len(state), np.int64)
            full[idx] = action
            problem.decide(state, full, rng, budget=budget)
            decisions += idx.size
            simulated += idx.size * problem.n_actions
            ended = alive & (problem.done(state) | (state["t"] >= problem.t_max))
            if ended.any():
                # Restart finished episodes while the round still has some to start.
                room = max(episodes - started, 0)
                fresh = np.flatnonzero(ended)[:room]
                if fresh.size:
                    mask = np.zeros(len(state), bool)
                    mask[fresh] = True
                    problem.reset_where(state, mask, rng)
                    started += fresh.size
                alive &= ~(ended & ~np.isin(np.arange(len(state)), fresh))
        if progress is not None:
            progress(it, learner)
        current = table_policy(learner.table.view())
    return RolloutPIResult(
        learner, episodes * iterations, decisions, simulated, time.perf_counter() - t0, iterations
    )
