"""A route-planning base policy for taxi's joint view (pure numpy).

The vrp route base (gpp/learning/route_base.py) re-planned for pickup-and-delivery fares
whose destinations are hidden until pickup (C5). At every decision it plans open routes
for all cabs and gives every cab that is not carrying the first fare of its route; a
carrier keeps its fare at the head (C3). A plan is scored by its makespan plus ``weight``
times its total cost, both under the cost model below: ``search="enumerate"`` (the
default) tries every assignment and order of the waiting fares when there are at most
``MAX_PLANS`` of them (120; 2 cabs x 3 fares have 24) and falls back to regret-2
insertion above that; ``"regret"`` and ``"cheapest"`` are the insertion rules of the vrp
route base. The plans are optimal for the model only, not for the simulator.

What it may read is what a cab observes: pickups P_j, the revealed destinations of carried
fares, positions. A waiting fare's destination D_j ~ N(P_j, sigma^2 I) is priced by its
expectation given the pickup, not by the estimate E_j that greedy and the OR-Tools planner
use: E_j is drawn independently of D_j around P_j (taxi.py), so given P_j it carries no
information about D_j and only adds noise. So

* serving fare u takes its expected trip, s = E|N(0, sigma^2 I)| in the cab's metric
  (sigma sqrt(pi/2) straight, 2 sigma sqrt(2/pi) on a grid), the same for every fare;
* going on from waiting fare k to the pickup of u costs sqrt(|P_k - P_u|^2 + s^2): exact
  when the pickups coincide, and |P_k - P_u| plus a vanishing term when they are far
  apart, the shape of E|D_k - P_u|; from a carried fare it is the known |D_k - P_u|;
* a carrier starts where it will deliver, after its remaining trip (C2, C3).

Clipping to the world, the done radius, turning (noloiter) and traffic speeds
(cost_model=nyc) are ignored: costs are distances at one speed.
"""

from __future__ import annotations

import itertools
import math
from functools import lru_cache

import numpy as np

from gpp.learning.route_base import RULES, insert_routes
from gpp.learning.route_exact import exact_routes
from gpp.problems.base import Batch
from gpp.problems.taxi import CARRIED, WAITING


def expected_trip(problem) -> float:
    """E|X| for X ~ N(0, sigma^2 I) in the cab's metric (the mean trip, clipping aside)."""
    sigma = problem.params.sigma
    if problem.params.agent in ("grid", "taxi"):
        return 2.0 * sigma * math.sqrt(2.0 / math.pi)
    return sigma * math.sqrt(math.pi / 2.0)


def taxi_costs(problem, state: Batch):
    """agent_cost (B, n, m), task_cost (B, m, m), head alloc (B, n), todo (B, m) and
    allowed (B, n, m) for ``insert_routes``, in metres (see the module docstring)."""
    lead, approach, trip, carry, infeasible = problem._legs(state)
    status = state["status"]
    waiting = status == WAITING
    s = expected_trip(problem)
    agent_cost = np.where(waiting[:, None, :], lead + approach + s, np.where(carry, trip, np.inf))
    agent_cost = np.where(infeasible, np.inf, agent_cost)
    pick = state["task"]
    gap = problem._metric(pick[:, :, None, :] - pick[:, None, :, :])  # (B, k, u)
    known = problem._metric(state["dest"][:, :, None, :] - pick[:, None, :, :])
    after = np.where((status == CARRIED)[:, :, None], known, np.sqrt(gap**2 + s**2))
    task_cost = after + s
    carrying = carry.any(axis=2)
    head = np.where(carrying, carry.argmax(axis=2) + 1, 0)
    return agent_cost, task_cost, head, waiting, ~infeasible


SEARCHES = ("enumerate", *RULES)
# Plans tried per row by "enumerate": (n + m - 1)! / (n - 1)! orders of fares and cab
# separators. 120 is 2 cabs x 4 fares (3 x 3 has 60). The actors' rollouts call the plan
# on every simulated decision, so its cost is paid many times: per 1,024 rows, 21 ms at
# 2x3, 60 ms at 2x4, 271 ms at 3x4 (360 plans), 2.2 s at 3x5, against 8-25 ms for
# regret-2 insertion at all of these (2026-12-22, load about 2).
MAX_PLANS = 120
# Rows evaluated at once, so that rows x plans x cabs floats stay near 16 MB.
_CHUNK_FLOATS = 2_000_000


@lru_cache(maxsize=16)
def plans(n: int, m: int) -> np.ndarray:
    """Every order of the m fares with n - 1 separators (-1) between cabs (S, n + m - 1)."""
    tokens = list(range(m)) + [-1] * (n - 1)
    return np.array(sorted(set(itertools.permutations(tokens))), np.int64).reshape(-1, n + m - 1)


def plan_count(n: int, m: int) -> int:
    return math.perm(n + m - 1, m)


def enumerate_routes(agent_cost, task_cost, head, todo, allowed, weight: float) -> np.ndarray:
    """(B, n) fare + 1 each cab goes for first in the best plan, 0 for none: every
    assignment and order of the ``todo`` fares tried, scored by makespan + ``weight`` x
    total cost; a cab with ``head`` > 0 does that fare first (its carried fare)."""
    B, n, m = agent_cost.shape
    seq = plans(n, m)
    S = len(seq)
    out = np.zeros((B, n), np.int64)
    step = max(1, _CHUNK_FLOATS // (S * n))
    for lo in range(0, B, step):
        sl = slice(lo, min(B, lo + step))
        out[sl] = _best_plan(
            agent_cost[sl], task_cost[sl], head[sl], todo[sl], allowed[sl], seq, weight
        )
    return np.where(head > 0, head, out)


def _best_plan(agent_cost, task_cost, head, todo, allowed, seq, weight):
    B, n, m = agent_cost.shape
    S, L = seq.shape
    b = np.arange(B)[:, None]
    plan = np.arange(S)[None, :]
    own = head - 1  # (B, n): a carrier's fare, -1 for none
    own_cost = np.take_along_axis(agent_cost, np.maximum(own, 0)[..., None], 2)[..., 0]
    span = np.broadcast_to(np.where(head > 0, own_cost, 0.0)[:, None, :], (B, S, n)).copy()
    first = np.full((B, S, n), -1, np.int64)
    cab = np.zeros((B, S), np.int64)
    last = np.broadcast_to(own[:, :1], (B, S)).copy()  # where the current cab ends up
    for pos in range(L):
        tok = np.broadcast_to(seq[:, pos][None, :], (B, S))
        sep = tok < 0
        cab = np.where(sep, np.minimum(cab + 1, n - 1), cab)
        last = np.where(sep, own[b, cab], last)
        j = np.maximum(tok, 0)
        live = ~sep & todo[b, j]
        c = np.where(last >= 0, task_cost[b, np.maximum(last, 0), j], agent_cost[b, cab, j])
        # A fare the cab cannot carry makes the whole plan infeasible, wherever it sits.
        c = np.where(live, np.where(allowed[b, cab, j], c, np.inf), 0.0)
        span[b, plan, cab] += c
        had = first[b, plan, cab]
        first[b, plan, cab] = np.where(live & (had < 0) & (own[b, cab] < 0), j, had)
        last = np.where(live, j, last)
    with np.errstate(invalid="ignore"):
        key = span.max(axis=2) + weight * span.sum(axis=2)
    best = np.where(np.isnan(key), np.inf, key).argmin(axis=1)
    pick = first[np.arange(B), best]
    return np.where(pick >= 0, pick + 1, 0)


class TaxiRouteBase:
    """Base policy: every free cab to the first fare of its planned route (module).

    ``weight`` trades the plan's makespan against its total cost (0: makespan only, ties
    aside). The default 1.2 gave the largest smaller-of-the-two gain over greedy (length
    and distance) on 500 validation episodes of loiter 2x3 (seed 777, never the test
    seed; docs/results/taxi.md).
    """

    name = "route"

    def __init__(self, search: str = "enumerate", weight: float = 1.2):
        if search not in SEARCHES:
            raise ValueError(f"search must be one of {SEARCHES}, got {search!r}")
        if not (math.isfinite(weight) and weight >= 0):
            raise ValueError(f"weight must be a finite number >= 0, got {weight!r}")
        self.search, self.weight = search, float(weight)

    def costs(self, problem, state: Batch):
        """The cost model the plans are scored on (``taxi_costs``)."""
        return taxi_costs(problem, state)

    def allocation(self, problem, state: Batch) -> np.ndarray:
        """(B, n): fare + 1 each cab goes for now, 0 for none."""
        agent_cost, task_cost, head, todo, allowed = self.costs(problem, state)
        n, m = agent_cost.shape[1:]
        if self.search == "enumerate" and plan_count(n, m) <= MAX_PLANS:
            return enumerate_routes(agent_cost, task_cost, head, todo, allowed, self.weight)
        if self.search == "exact":  # the same best plan by dynamic programming
            first = exact_routes(agent_cost, task_cost, head, todo, allowed, self.weight)[:, :, 0]
            return np.where(first >= 0, first + 1, 0)
        rule = "regret" if self.search == "enumerate" else self.search
        # The insertion's tie weight is the same trade, per inserted fare.
        tie = max(self.weight, 1e-6)
        first = insert_routes(agent_cost, task_cost, head, todo, rule, allowed, tie)[:, :, 0]
        return np.where(first >= 0, first + 1, 0)

    def __call__(self, problem, state: Batch, s: np.ndarray) -> np.ndarray:
        del s
        return problem.options.encode(self.allocation(problem, state))
