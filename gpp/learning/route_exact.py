"""Optimal open routes for the route base on small instances (pure numpy).

The route base (route_base.py) re-plans every agent's route at every decision by regret
insertion, a heuristic: on static 3x5 instances it ends 5.2% above the exact optimum,
where OR-Tools with 1 s of guided local search ends 0.4% above it, and a rollout over a
base inherits the base's gap. At the sizes where the exact optimum is cheap (3x5 is
3**5 = 243 assignments and 2**5 task subsets per agent), this plans the same routes
optimally instead: Held-Karp over task subsets per agent and the best partition of the
tasks over agents (gpp/baselines/exact.py), on the cost matrices the insertion uses
(travel times; done radius, wind and wander ignored), with what the insertion keeps:

* an agent already allocated keeps its task at the head of its route (it may only start
  there, and a plan that leaves it without that task is infeasible);
* ``allowed`` (B, n, m) bars a task from an agent's route (a fare too heavy for a cab);
* the score is makespan then total travel time, or makespan + ``weight`` x total.

Sizes beyond ``MAX_ASSIGNMENTS`` are refused up front with the estimate and what to use.
"""

from __future__ import annotations

import numpy as np

from gpp.baselines.exact import assignments, best_partition, held_karp, rebuild_routes
from gpp.params import ParamError

# n**m assignments are enumerated per row: 4x6 is 4,096 and costs about 5 ms per row.
MAX_ASSIGNMENTS = 5_000
MAX_TASKS = 10  # 2**m subsets x m**2 relaxations per agent and row
_ASSIGN: dict[tuple[int, int], np.ndarray] = {}


def check_size(n: int, m: int) -> None:
    """Refuse an instance the per-decision exact plan cannot afford, in one line."""
    if n**m > MAX_ASSIGNMENTS or m > MAX_TASKS:
        raise ParamError(
            f"exact routes for {n} agents x {m} tasks would enumerate {float(n) ** m:.3g} "
            f"assignments and {2**m:,} subsets per agent at every decision (limits "
            f"{MAX_ASSIGNMENTS:,} and {2**MAX_TASKS:,}): use the route base's regret rule"
        )


def exact_routes(
    agent_cost: np.ndarray,
    task_cost: np.ndarray,
    alloc: np.ndarray,
    todo: np.ndarray,
    allowed: np.ndarray | None = None,
    weight: float | None = None,
    first: np.ndarray | None = None,
    idle: np.ndarray | None = None,
) -> np.ndarray:
    """Optimal open routes (B, n, m), -1 padded; arguments as ``insert_routes``.

    ``first`` (B, n, m) restricts the task each agent's route may start with and ``idle``
    (B, n) whether its route may be empty (both default to anything): the route base
    uses them to plan only routes whose head the deciding agent can actually pick.
    """
    B, n, m = agent_cost.shape
    check_size(n, m)
    if (n, m) not in _ASSIGN:
        _ASSIGN[n, m] = assignments(n, m)
    bit = 1 << np.arange(m)
    has_head = alloc > 0
    head = np.maximum(alloc - 1, 0)
    # An agent with a head may only start there and may not idle.
    start = np.ones((B, n, m), bool) if first is None else first.copy()
    start = np.where(has_head[..., None], np.arange(m) == head[..., None], start)
    may_idle = ~has_head & (True if idle is None else idle)
    path, value, pred = held_karp(np.where(start, agent_cost, np.inf), task_cost)
    path[:, :, 0] = np.where(may_idle, 0.0, np.inf)
    own = np.where(has_head, bit[head], 0)  # (B, n) each agent's kept head as a subset
    if allowed is not None:
        barred = ((~allowed) * bit).sum(axis=2) & ~own  # a kept head is never barred
        path = np.where((np.arange(2**m) & barred[..., None]) != 0, np.inf, path)
    heads = own.sum(axis=1)
    open_mask = (todo * bit).sum(axis=1) | heads
    _, _, masks = best_partition(path, open_mask, _ASSIGN[n, m], weight)
    return rebuild_routes(value, pred, masks)
