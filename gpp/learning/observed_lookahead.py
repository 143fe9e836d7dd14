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
distance, as ``LookaheadPolicy``), "distance" (total distance, then the makespan: the
thesis's metric for taxi loiter, where a parked cab adds none) or "sum" (normalised
length plus ``distance_weight`` (default 1) times normalised distance, both in world
widths, then the makespan).

Problems without hidden state (vrp) are passed through unchanged.
"""

from __future__ import annotations

import numpy as np

from gpp.keyed_noise import KeyedNoise
from gpp.learning.lookahead import LookaheadPolicy, tie_break
from gpp.problems.base import Batch, Problem


def resample_hidden(problem: Problem, state: Batch, rng: np.random.Generator) -> None:
    """What the policy could not observe (a waiting taxi fare's destination), re-drawn."""
    problem.resample_hidden(state, rng)


OBJECTIVES = ("length", "distance", "sum")


class ObservedLookahead(LookaheadPolicy):
    """Rollout policy over ``bases`` on copies whose hidden parts are sampled; acts as
    ``LookaheadPolicy`` does, on these scores.

    Without ``crn`` (the default, how docs/results/taxi.md was measured) every future is
    seeded by (seed, decision, draw) and the hidden parts come from one stream of their
    own; with ``crn`` they are drawn from each row's noise key (gpp/keyed_noise.py), so
    every action of a row plans on the same destinations and the same simulated noise.
    """

    one_future_batch = False

    def __init__(
        self,
        bases,
        samples: int = 1,
        seed: int = 0,
        timeout: int | None = None,
        objective: str = "length",
        crn: bool = False,
        protect: float = 0.0,
        distance_weight: float = 1.0,
    ):
        super().__init__(
            bases, timeout=timeout, seed=seed, samples=samples, crn=crn, protect=protect
        )
        if objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
        if not (np.isfinite(distance_weight) and distance_weight >= 0):
            raise ValueError(
                f"distance_weight must be a finite number >= 0, got {distance_weight!r}"
            )
        self.objective = objective
        self.distance_weight = float(distance_weight)
        self.rng = np.random.default_rng([seed, 11])
        self._given = False  # a caller's rng drives this decision (see scores)

    def _hide(self, problem: Problem, batch: Batch, rng: np.random.Generator) -> None:
        if self.crn:  # the row's key: every action of a row plans on the same destinations
            resample_hidden(problem, batch, KeyedNoise(batch))
            return
        resample_hidden(problem, batch, rng if self._given else self.rng)

    def _score(self, problem: Problem, sim: Batch) -> np.ndarray:
        m = problem.episode_metrics(sim)
        main, tie = {
            "length": lambda: (m["steps"], m["distance"]),
            "distance": lambda: (m["distance"], m["steps"]),
            "sum": lambda: (m["length"] + self.distance_weight * m["distance"], m["steps"]),
        }[self.objective]()
        return tie_break(problem, sim, main, tie, self.crn)

    def scores(self, problem: Problem, state: Batch, s: np.ndarray, rng=None) -> np.ndarray:
        """(B, A) mean completion score over ``samples`` draws of the hidden state (inf
        where any draw timed out, and for invalid actions). Without ``rng`` (a policy
        test) each draw is seeded by (seed, decision, draw), so a test reproduces on its
        own; a rollout passes its own ``rng``, which then drives the futures and the
        hidden draws, so that each actor's seed gives it its own."""
        self._given = rng is not None
        try:
            return super().scores(problem, state, s, rng)
        finally:
            self._given = False


def hides_state(problem: Problem) -> bool:
    """The problem has something a policy may not read (its ``resample_hidden`` does
    something): a lookahead on it must be an ``ObservedLookahead``."""
    # The bound method's function: a wrapper (GreedyFirst) hands on its problem's.
    own = getattr(getattr(problem, "resample_hidden", None), "__func__", None)
    return own is not None and own is not Problem.resample_hidden
