"""Exact optimum of small deterministic fleet instances by exhaustive plan search.

A plan gives every agent an ordered route over the tasks (a task assigned to nobody is
impossible: every task is on exactly one route). Executed as options, each agent is
allocated to the first task of its route that is not yet done, so a task done by
someone else on the way (C2/C3) is skipped. With deterministic straight-line agents any
allocation sequence is equivalent to some plan (re-targeting mid-way or waiting never
shortens a makespan), so the best plan is the optimal makespan of the simulated problem.
Every plan is run in the real simulator, batched, so the optimum is exact for the same
dynamics and time model (stepped or continuous, ``time``) the policies are tested on.
In continuous time it is the best plan of options aimed at task centres; see
gpp.baselines.exact for the continuous optimum itself (Held-Karp) and its bounds.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from math import comb, factorial

import numpy as np

from gpp.params import ParamError
from gpp.problems.base import Batch
from gpp.problems.fleet import FleetProblem

MAX_ROWS = 4_000_000  # episodes x plans simulated at once


def count_plans(n: int, m: int) -> int:
    """Ordered routes of m tasks over n agents: m! * C(m + n - 1, n - 1)."""
    return factorial(m) * comb(m + n - 1, n - 1)


def allocation_plans(n: int, m: int) -> np.ndarray:
    """All plans as an int64 array (P, n, m): route of each agent, padded with -1."""
    seen: set[tuple[tuple[int, ...], ...]] = set()
    plans = []
    for perm in itertools.permutations(range(m)):
        for owner in itertools.product(range(n), repeat=m):
            routes = tuple(
                tuple(t for t, o in zip(perm, owner, strict=True) if o == i) for i in range(n)
            )
            if routes in seen:
                continue
            seen.add(routes)
            arr = np.full((n, m), -1, np.int64)
            for i, r in enumerate(routes):
                arr[i, : len(r)] = r
            plans.append(arr)
    return np.stack(plans)


@dataclass
class OptimalResult:
    """Per-episode optimum: primitive steps, metrics of the best plan, and that plan."""

    steps: np.ndarray  # (B,) time in dt units (whole numbers when stepped)
    metrics: dict[str, np.ndarray]
    plan: np.ndarray  # (B, n, m) routes of the best plan
    completed: np.ndarray  # (B,) bool: some plan finished within t_max


def _check_deterministic(problem: FleetProblem) -> None:
    p = problem.params
    if not problem.smdp:
        raise ParamError("the exact optimum needs the SMDP view: set view=smdp")
    if p.p_fail != 0 or p.env != "static" or p.task != "static":
        raise ParamError(
            "the exact optimum is defined for deterministic instances only: "
            "needs p_fail=0, env=static, task=static"
        )
    if not hasattr(problem, "_task_ids"):
        raise ParamError(f"the exact optimum is implemented for vrp, not {problem.name}")


def _execute(problem: FleetProblem, state: Batch, routes: np.ndarray, t_max: float) -> None:
    """Run every row of ``state`` (in place) on its plan ``routes`` (R, n, m) as options."""
    n = problem.n_agents
    rng = np.random.default_rng(0)  # deterministic instance: never drawn from meaningfully
    # Each decision ends at an event (a task done) or after a one-step loiter, so a plan
    # needs at most m + t_max decisions; the loop ends as soon as every row is done.
    while True:
        live = ~problem.done(state) & (state["t"] < t_max)
        if not live.any():
            break
        # First task on each route that is still open.
        pending = (routes >= 0) & ~np.take_along_axis(
            state["done"][:, None, :].repeat(n, 1), np.maximum(routes, 0), 2
        )
        has = pending.any(axis=2)
        pos = pending.argmax(axis=2)
        nxt = np.take_along_axis(routes, pos[..., None], 2)[..., 0]
        alloc = np.where(has, nxt + 1, 0)
        action = problem.options.encode(alloc)
        problem.decide(state, action, rng, budget=np.maximum(t_max - state["t"], 0))


def run_plans(
    problem: FleetProblem, start: Batch, routes: np.ndarray, t_max: float | None = None
) -> dict[str, np.ndarray]:
    """Metrics of running plan ``routes[b]`` (B, n, m) from ``start[b]`` in the simulator,
    plus ``completed``; episodes that time out report inf steps and length."""
    _check_deterministic(problem)
    t_max = problem.t_max if t_max is None else t_max
    state = start.copy()
    _execute(problem, state, np.asarray(routes, dtype=np.int64), t_max)
    metrics = problem.episode_metrics(state)
    done = problem.done(state)
    timed = ("steps", "length")
    out = {k: np.where(done, v, np.inf) if k in timed else v for k, v in metrics.items()}
    out["completed"] = done
    return out


def solve_optimal(problem: FleetProblem, start: Batch, t_max: int | None = None) -> OptimalResult:
    """Best plan for every episode of ``start`` (not modified); minimises steps, then
    total distance."""
    _check_deterministic(problem)
    n, m = problem.n_agents, problem.n_tasks
    n_plans = count_plans(n, m)
    batch = len(start)
    if n_plans * batch > MAX_ROWS:
        raise ParamError(
            f"exact optimum of {n} agents x {m} tasks needs {n_plans} plans per episode; "
            f"{n_plans * batch} simulations exceed the limit of {MAX_ROWS}: use fewer "
            "episodes, agents or tasks"
        )
    plans = allocation_plans(n, m)
    t_max = problem.t_max if t_max is None else t_max
    rows = np.repeat(np.arange(batch), n_plans)
    state = start.take(rows)
    routes = plans[np.tile(np.arange(n_plans), batch)]  # (R, n, m)
    _execute(problem, state, routes, t_max)
    done = problem.done(state)
    steps = np.where(done, state["t"], np.inf).reshape(batch, n_plans)
    dist = state["dist"].sum(axis=1).reshape(batch, n_plans)
    # Minimise steps, break ties by distance (steps are real in continuous time).
    best = np.lexsort((dist, steps), axis=1)[:, 0]
    pick = np.arange(batch) * n_plans + best
    metrics = problem.episode_metrics(state.take(pick))
    completed = done.reshape(batch, n_plans).any(axis=1)
    return OptimalResult(
        steps=state["t"][pick].copy(),
        metrics=metrics,
        plan=plans[best],
        completed=completed,
    )
