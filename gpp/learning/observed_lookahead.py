"""Lookahead that plans only on what the policy can observe: hidden taxi destinations are
sampled, never read.

``LookaheadPolicy`` simulates every action on a copy of the full state, which in taxi
includes each waiting fare's true destination D_j: a rollout policy built on it would
know where fares go before pickup, which no cab, greedy or planner does (C5). Here every
waiting fare's destination in the copy is replaced by a fresh draw from what the policy
knows about it before the rollouts run. Given the pickup P_j, D_j ~ N(P_j, sigma^2 I)
clipped to the world, independent of the estimate E_j (taxi.py draws both independently
around P_j), so that is the draw. With ``samples`` > 1 each action's completion is
averaged over that many independent draws (and the simulator's own randomness), which
is what the rollout guarantee needs once the future is uncertain.

``objective`` says what a completion is scored by: "length" (the makespan, then total
distance, as ``LookaheadPolicy``) or "distance" (total distance, then the makespan: the
thesis's metric for taxi loiter, where a parked cab adds none).

Problems without hidden state (vrp) are passed through unchanged.
"""

from __future__ import annotations

import numpy as np

from gpp.learning.lookahead import LookaheadPolicy, run_to_end
from gpp.problems.base import Batch, Problem


def resample_hidden(problem: Problem, state: Batch, rng: np.random.Generator) -> None:
    """What the policy could not observe (a waiting taxi fare's destination), re-drawn."""
    problem.resample_hidden(state, rng)


OBJECTIVES = ("length", "distance")


class ObservedLookahead(LookaheadPolicy):
    """Rollout policy over ``bases`` on copies whose hidden parts are sampled; acts as
    ``LookaheadPolicy`` does, on these scores."""

    def __init__(
        self,
        bases,
        samples: int = 1,
        seed: int = 0,
        timeout: int | None = None,
        objective: str = "length",
    ):
        super().__init__(bases, timeout=timeout, seed=seed)
        if samples < 1:
            raise ValueError(f"samples must be >= 1, got {samples}")
        if objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
        self.samples, self.objective = samples, objective
        self.rng = np.random.default_rng([seed, 11])

    def _score(self, problem: Problem, sim: Batch) -> np.ndarray:
        m = problem.episode_metrics(sim)
        main, tie = (
            (m["steps"], m["distance"])
            if self.objective == "length"
            else (m["distance"], m["steps"])
        )
        # The tie-breaker's weight stays below 1e-6 of the main score's unit.
        score = main + 1e-6 * tie / (1.0 + tie.max())
        return np.where(problem.done(sim), score, np.inf)

    def scores(self, problem: Problem, state: Batch, s: np.ndarray, rng=None) -> np.ndarray:
        """(B, A) mean completion score over ``samples`` draws of the hidden state (inf
        where any draw timed out, and for invalid actions). ``rng`` is not used: each draw
        is seeded by (seed, decision, draw), so a run reproduces on its own."""
        B, A = len(state), problem.n_actions
        timeout = problem.t_max if self.timeout is None else self.timeout
        rows = np.repeat(np.arange(B), A)
        acts = np.tile(np.arange(A), B)
        total = np.zeros(B * A)
        for k in range(self.samples):
            rng = np.random.default_rng([self.seed, self.decisions, k])
            first = state.take(rows)
            resample_hidden(problem, first, self.rng)
            problem.decide(first, acts, rng, budget=np.maximum(timeout - first["t"], 0))
            best = np.full(B * A, np.inf)
            for base in self.bases:
                sim = first.copy() if len(self.bases) > 1 else first
                run_to_end(problem, sim, base, rng, timeout)
                best = np.minimum(best, self._score(problem, sim))
            total += best
            self.simulated += B * A
        out = (total / self.samples).reshape(B, A)
        valid = getattr(problem, "valid_actions", None)
        if valid is not None:
            out = np.where(valid(s), out, np.inf)
        return out
