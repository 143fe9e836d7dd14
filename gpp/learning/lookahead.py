"""Decision-time lookahead: a rollout policy over one or more base policies.

At each decision, every valid action is tried on a copy of the full state and each base
policy (the learned table's greedy policy, the hand-coded heuristic, ...) is run from
there to the end of the episode in the problem's own simulator; the action with the
shortest completion (then the least distance) is taken, ties to the lowest action index.
This is the rollout algorithm of approximate dynamic programming (Bertsekas, Tsitsiklis
and Wu 1997) with several base heuristics.

Why it cannot lose to its bases on deterministic instances: the base's own action is one
of the actions tried, so the chosen continuation is never longer than the base's from the
current state; the next decision then starts exactly where that continuation went, and
again one of its candidates is the base's continuation from there. The completion time
the policy commits to therefore never increases along the episode, and the final one is
at most the base's from the start (a test checks this episode by episode against greedy).
With stochastic dynamics it is a sampled estimate and the guarantee holds in expectation
only if the rollouts are averaged; this module simulates each action once.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from gpp.problems.base import Batch, Problem

BasePolicy = Callable[[Problem, Batch, np.ndarray], np.ndarray]


def run_to_end(problem: Problem, state: Batch, policy: BasePolicy, rng, timeout: int) -> None:
    """Run ``policy`` in place until every episode of ``state`` is done or timed out."""
    from gpp.evaluation import greedy_policy

    # The heuristic reads the full state only, so its abstract state need not be built.
    needs_s = policy is not greedy_policy
    while True:
        budget = np.maximum(timeout - state["t"], 0)
        live = ~problem.done(state) & (budget > 0)
        idx = np.flatnonzero(live)
        if idx.size == 0:
            return
        # Finished episodes drop out, so the cost follows the episodes still running.
        sub = state if idx.size == len(state) else state.take(idx)
        s = problem.observe(sub) if needs_s else np.zeros(len(sub), np.int64)
        action = np.asarray(policy(problem, sub, s), dtype=np.int64)
        problem.decide(sub, action, rng, budget=budget[idx])
        if sub is not state:
            state.put(idx, sub)


class LookaheadPolicy:
    """Rollout policy: try each action, finish with each base, keep the best (see module).

    ``decisions`` and ``simulated`` count decisions made and rows simulated, so a caller
    can report the lookahead's cost.
    """

    def __init__(self, bases: Sequence[BasePolicy], timeout: int | None = None, seed: int = 0):
        if not bases:
            raise ValueError("a lookahead needs at least one base policy")
        self.bases = list(bases)
        self.timeout = timeout
        self.seed = seed
        self.decisions = self.simulated = 0

    def scores(
        self, problem: Problem, state: Batch, s: np.ndarray, rng: np.random.Generator | None = None
    ) -> np.ndarray:
        """(B, A) completion score of each action: steps first, then total distance.

        ``rng`` drives the simulated futures (default: one seeded by ``seed`` and the
        decision count); a rollout passes its own so that a seed fixes the whole run.
        """
        B, A = len(state), problem.n_actions
        timeout = problem.t_max if self.timeout is None else self.timeout
        rows = np.repeat(np.arange(B), A)
        acts = np.tile(np.arange(A), B)
        if rng is None:
            rng = np.random.default_rng([self.seed, self.decisions])
        first = state.take(rows)
        problem.decide(first, acts, rng, budget=np.maximum(timeout - first["t"], 0))
        best = np.full(B * A, np.inf)
        for base in self.bases:
            sim = first.copy() if len(self.bases) > 1 else first
            run_to_end(problem, sim, base, rng, timeout)
            m = problem.episode_metrics(sim)
            # Distance only breaks ties of equal makespan: its weight stays below 1e-6 of
            # a step, so it cannot outweigh a real difference in completion time.
            score = m["steps"] + 1e-6 * m["distance"] / (1.0 + m["distance"].max())
            score = np.where(problem.done(sim), score, np.inf)
            best = np.minimum(best, score)
        self.simulated += B * A
        out = best.reshape(B, A)
        valid = getattr(problem, "valid_actions", None)
        if valid is not None:
            out = np.where(valid(s), out, np.inf)
        return out

    def __call__(self, problem: Problem, state: Batch, s: np.ndarray) -> np.ndarray:
        live = ~problem.done(state)
        action = np.zeros(len(state), np.int64)
        idx = np.flatnonzero(live)
        if idx.size:
            sub = state.take(idx)
            sc = self.scores(problem, sub, s[idx])
            pick = sc.argmin(axis=1)
            # Every action timed out: keep the first base's own choice.
            stuck = ~np.isfinite(sc.min(axis=1))
            if stuck.any():
                pick[stuck] = self.bases[0](problem, sub, s[idx])[stuck]
            action[idx] = pick
        self.decisions += 1
        return action
