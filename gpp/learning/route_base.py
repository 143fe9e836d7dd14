"""A route-construction base policy for the agent-centric vrp view (pure numpy).

At every decision it builds open routes for all agents from the current state by
min-makespan insertion and gives the deciding agent the first task of its route:

* an agent already allocated (busy, or decided earlier in this epoch) keeps that task as
  the head of its route; the others start empty at their positions;
* every open unclaimed task is inserted, one per round, where it raises the makespan
  least (then the route's travel time least): ``rule="cheapest"`` inserts the task whose
  best insertion is cheapest, ``rule="regret"`` the one that loses most if it cannot go
  to its best agent (regret-2 over agents), which keeps far tasks from being left to the
  end;
* travel times are the simulator's own cost matrix (agent to task, task to task), the
  done radius and any wind or wandering ignored, as the OR-Tools planner does.

The routes are re-planned from scratch at every decision rather than stored, so the
policy is a function of the state and a lookahead can use it as a base. The deciding
agent may only pick among the view's K candidate slots; when its route's first task is
not one of them it takes slot 0 (greedy's task), and ``missed`` counts how often
(4x6, 100 episodes: 11% of decisions with regret, 17% with cheapest; taking instead the
candidate that comes earliest on its route changed no episode, so it is not kept).
"""

from __future__ import annotations

import numpy as np

from gpp.learning.route_exact import exact_routes
from gpp.problems.agent_view import IDLE, AgentView
from gpp.problems.base import Batch

RULES = ("cheapest", "regret", "exact")
# Ties in makespan are broken by the added travel time, weighted far below a step.
TIE = 1e-6


def plan_routes(
    problem: AgentView, state: Batch, rule: str = "cheapest", first: np.ndarray | None = None
) -> np.ndarray:
    """Open routes (B, n, m) of task indices, -1 padded, by min-makespan insertion.

    ``rule="exact"`` plans them optimally instead (route_exact.py, small instances),
    each agent starting only with a task ``first`` (B, n, m) allows.
    """
    agent_cost = problem.base.cost_matrix(state)  # (B, n, m)
    task_cost = problem.times_from(state, state["task"])  # (B, m, m)
    todo = problem.unclaimed(state)
    if rule == "exact":
        return exact_routes(agent_cost, task_cost, state["alloc"], todo, first=first)
    return insert_routes(agent_cost, task_cost, state["alloc"], todo, rule)


def insert_routes(
    agent_cost: np.ndarray,
    task_cost: np.ndarray,
    alloc: np.ndarray,
    todo: np.ndarray,
    rule: str = "cheapest",
    allowed: np.ndarray | None = None,
    tie: float = TIE,
) -> np.ndarray:
    """Open routes (B, n, m), -1 padded, by min-makespan insertion of the ``todo`` tasks.

    ``agent_cost`` (B, n, m) is the cost of agent i doing task j first, ``task_cost``
    (B, m, m) of doing task k after task j (any service time folded into both); an agent
    with ``alloc`` > 0 keeps task alloc - 1 at the head of its route. ``allowed`` (B, n,
    m), when given, bars task j from agent i's route anywhere (a fare too heavy for a cab).
    An insertion is scored by the makespan it gives plus ``tie`` times the cost it adds.
    """
    B, n, m = agent_cost.shape
    b = np.arange(B)
    todo = todo.copy()
    route = np.full((B, n, m), -1, np.int64)
    length = (alloc > 0).astype(np.int64)
    head = np.maximum(alloc - 1, 0)
    route[:, :, 0] = np.where(alloc > 0, head, -1)
    span = np.where(alloc > 0, np.take_along_axis(agent_cost, head[..., None], 2)[..., 0], 0.0)
    pos = np.arange(m + 1)
    for _ in range(m):
        if not todo.any():
            break
        # Insertion at position p of agent i's route, for every open task u: (B, u, i, p).
        prev = np.concatenate([np.full((B, n, 1), -1), route], axis=2)[:, :, : m + 1]
        nxt = np.concatenate([route, np.full((B, n, 1), -1)], axis=2)
        from_prev = np.where(
            prev[:, None] >= 0,
            task_cost[
                b[:, None, None, None],
                np.maximum(prev, 0)[:, None],
                np.arange(m)[None, :, None, None],
            ],
            agent_cost.transpose(0, 2, 1)[:, :, :, None],
        )
        to_next = task_cost[
            b[:, None, None, None], np.arange(m)[None, :, None, None], np.maximum(nxt, 0)[:, None]
        ]
        skip = np.where(
            prev >= 0,
            task_cost[b[:, None, None], np.maximum(prev, 0), np.maximum(nxt, 0)],
            np.take_along_axis(agent_cost, np.maximum(nxt, 0), 2),
        )[:, None]
        delta = from_prev + np.where(nxt[:, None] >= 0, to_next - skip, 0.0)
        # Position 0 goes before an agent's kept head: not allowed; beyond the end: none.
        ok = (pos[None, None, :] <= length[:, :, None]) & ~(
            (pos[None, None, :] == 0) & (alloc > 0)[:, :, None]
        )
        ok = ok[:, None] & todo[:, :, None, None]
        if allowed is not None:
            ok &= allowed.transpose(0, 2, 1)[:, :, :, None]
        grown = span[:, None, :, None] + delta
        others = _max_excluding(span)  # (B, n)
        make = np.maximum(grown, others[:, None, :, None])
        key = np.where(ok, make + tie * delta, np.inf)  # (B, u, i, p)
        best_p = key.min(axis=3)  # (B, u, i)
        if rule == "regret" and n > 1:
            two = np.sort(best_p, axis=2)[:, :, :2]
            fin = np.isfinite(two)
            with np.errstate(invalid="ignore"):
                # A task with one feasible agent left has infinite regret; a task that
                # cannot be inserted (done or claimed) is never picked.
                regret = np.where(fin[..., 1], two[..., 1] - two[..., 0], np.inf)
            regret = np.where(fin[..., 0], regret, -np.inf)
            u = regret.argmax(axis=1)
        else:
            u = best_p.min(axis=2).argmin(axis=1)
        flat = key[b, u].reshape(B, -1).argmin(axis=1)
        i, p = np.divmod(flat, m + 1)
        go = np.isfinite(key[b, u, i, p])
        # Shift agent i's route right from p and put u there.
        row = route[b, i]  # (B, m)
        shifted = np.concatenate([row[:, :1], row[:, :-1]], axis=1)
        cols = np.arange(m)[None, :]
        new = np.where(cols < p[:, None], row, np.where(cols == p[:, None], u[:, None], shifted))
        route[b[go], i[go]] = new[go]
        length[b[go], i[go]] += 1
        span[b[go], i[go]] += delta[b, u, i, p][go]
        todo[b[go], u[go]] = False
    return route


def _max_excluding(x: np.ndarray) -> np.ndarray:
    """For every column i, the row maximum over the other columns (B, n); 0 if none."""
    n = x.shape[1]
    if n == 1:
        return np.zeros_like(x)
    top2 = np.sort(x, axis=1)[:, -2:]
    is_top = x == top2[:, 1:2]
    # Only one column holds the top value when it is unique: it sees the second.
    unique = is_top.sum(axis=1, keepdims=True) == 1
    return np.where(is_top & unique, top2[:, :1], top2[:, 1:2])


class RouteBase:
    """Base policy: the deciding agent's slot for the head of its insertion route."""

    def __init__(self, rule: str = "regret"):
        if rule not in RULES:
            raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
        self.rule = rule
        self.calls = self.missed = 0

    def __call__(self, problem: AgentView, state: Batch, s: np.ndarray) -> np.ndarray:
        del s
        b = np.arange(len(state))
        agent = problem.decider(state)
        cand = problem.candidates(state, agent)
        if self.rule == "exact":
            route = self._exact(problem, state, agent, cand)
        else:
            route = plan_routes(problem, state, self.rule)
        mine = route[b, np.maximum(agent, 0)]  # (B, m)
        want = np.where(mine[:, 0] >= 0, mine[:, 0], IDLE)
        hit = cand == want[:, None]
        found = hit.any(axis=1)
        self.calls += int((agent >= 0).sum())
        self.missed += int(((agent >= 0) & ~found).sum())
        return np.where(found, hit.argmax(axis=1), 0).astype(np.int64)

    @staticmethod
    def _exact(problem: AgentView, state: Batch, agent: np.ndarray, cand: np.ndarray):
        """The best routes in which the deciding agent starts with one of its candidate
        tasks or has none. A best route the view cannot express would send the agent to
        slot 0 instead (1.1% of decisions at 3x5, K = 3). An empty route still sends it
        to slot 0: barring that (idling only where the view offers it) was worse, 0.6144
        against 0.6102 at 3x5 over 200 episodes, since an agent heading for greedy's
        task is better placed at the next re-plan than one standing still."""
        B, n, m = len(state), problem.n_agents, problem.n_tasks
        b = np.flatnonzero(agent >= 0)
        first = np.ones((B, n, m), bool)
        # IDLE and MISSING slots are negative and match no task.
        first[b, agent[b]] = (cand[b, :, None] == np.arange(m)).any(axis=1)
        return plan_routes(problem, state, "exact", first=first)
