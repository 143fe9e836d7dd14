"""Exact routes for the route base (gpp/learning/route_exact.py): the best plan of every
assignment and order written out, kept heads and barred tasks obeyed, the size refused
up front, and the route base's decider only ever sent to a task it can pick."""

import itertools

import numpy as np
import pytest

from gpp import evaluation as ev
from gpp.learning.route_base import RouteBase, insert_routes
from gpp.learning.route_exact import check_size, exact_routes
from gpp.params import ParamError
from gpp.problems import make


def spans(routes, agent_cost, task_cost):
    """Each agent's route time, leg by leg (routes: lists of task indices)."""
    out = []
    for i, route in enumerate(routes):
        t, at = 0.0, None
        for j in route:
            t += agent_cost[i, j] if at is None else task_cost[at, j]
            at = j
        out.append(t)
    return out


def every_plan(n, tasks, heads, allowed):
    """Every assignment of ``tasks`` to agents in every order, heads kept first."""
    free = [j for j in tasks if j not in heads.values()]
    for owner in itertools.product(range(n), repeat=len(free)):
        if any(not allowed[i, j] for i, j in zip(owner, free, strict=True)):
            continue
        per = [[j for j, i in zip(free, owner, strict=True) if i == a] for a in range(n)]
        for orders in itertools.product(*(itertools.permutations(r) for r in per)):
            yield [([heads[a]] if a in heads else []) + list(o) for a, o in enumerate(orders)]


def best(n, tasks, heads, allowed, agent_cost, task_cost, weight):
    scores = []
    for plan in every_plan(n, tasks, heads, allowed):
        s = spans(plan, agent_cost, task_cost)
        scores.append(max(s) + weight * sum(s))
    return min(scores)


def routes_of(row):
    return [[int(j) for j in r if j >= 0] for r in row]


@pytest.mark.parametrize("n,m", [(2, 3), (3, 4), (2, 5)])
def test_exact_routes_are_the_best_written_out_plan(n, m):
    rng = np.random.default_rng(n * 10 + m)
    B = 25
    pts = rng.uniform(0, 1, (B, m, 2))
    start = rng.uniform(0, 1, (B, n, 2))
    agent_cost = np.linalg.norm(start[:, :, None] - pts[:, None], axis=-1)
    task_cost = np.linalg.norm(pts[:, :, None] - pts[:, None], axis=-1)
    weight = 0.3
    for b in range(B):
        done = rng.random(m) < 0.2
        alloc = np.zeros(n, np.int64)
        open_tasks = [j for j in range(m) if not done[j]]
        heads = {}
        for a in range(n):  # some agents keep a task
            if open_tasks and rng.random() < 0.4:
                j = open_tasks.pop(rng.integers(len(open_tasks)))
                heads[a], alloc[a] = j, j + 1
        todo = np.zeros(m, bool)
        todo[open_tasks] = True
        allowed = rng.random((n, m)) < 0.85
        allowed[0] = True  # every task fits somewhere
        got = exact_routes(
            agent_cost[b : b + 1],
            task_cost[b : b + 1],
            alloc[None],
            todo[None],
            allowed=allowed[None],
            weight=weight,
        )[0]
        plan = routes_of(got)
        # A kept head stays first; barred tasks are nowhere; every open task once.
        for a, j in heads.items():
            assert plan[a][0] == j
        assert all(allowed[a, j] or heads.get(a) == j for a in range(n) for j in plan[a])
        served = sorted(j for r in plan for j in r)
        assert served == sorted(open_tasks + list(heads.values()))
        s = spans(plan, agent_cost[b], task_cost[b])
        want = best(
            n,
            open_tasks + list(heads.values()),
            heads,
            allowed,
            agent_cost[b],
            task_cost[b],
            weight,
        )
        assert max(s) + weight * sum(s) == pytest.approx(want, rel=1e-12)


def test_exact_routes_never_worse_than_insertion_on_makespan():
    rng = np.random.default_rng(4)
    B, n, m = 200, 3, 5
    pts = rng.uniform(0, 1, (B, m, 2))
    start = rng.uniform(0, 1, (B, n, 2))
    agent_cost = np.linalg.norm(start[:, :, None] - pts[:, None], axis=-1)
    task_cost = np.linalg.norm(pts[:, :, None] - pts[:, None], axis=-1)
    alloc = np.zeros((B, n), np.int64)
    todo = np.ones((B, m), bool)

    def makespan(routes):
        return np.array(
            [max(spans(routes_of(r), agent_cost[b], task_cost[b])) for b, r in enumerate(routes)]
        )

    exact = makespan(exact_routes(agent_cost, task_cost, alloc, todo))
    regret = makespan(insert_routes(agent_cost, task_cost, alloc, todo, "regret"))
    assert (exact <= regret + 1e-12).all()
    assert (exact < regret - 1e-9).mean() > 0.2  # the insertion is a heuristic


def test_too_large_is_refused_up_front_naming_the_alternative():
    check_size(4, 6)
    with pytest.raises(ParamError, match="regret"):
        check_size(10, 30)
    problem = make("vrp-agent", n=10, m=30)
    state = ev.start_states(problem, 2, 0)
    with pytest.raises(ParamError, match="assignments"):
        RouteBase("exact")(problem, state, problem.observe(state))


def test_the_decider_is_only_sent_to_a_candidate_and_its_plan_head():
    problem = make("vrp-agent", n=3, m=5, interrupt=True)
    state = ev.start_states(problem, 300, 1)
    base = RouteBase("exact")
    slot = base(problem, state, problem.observe(state))
    agent = problem.decider(state)
    cand = problem.candidates(state, agent)
    picked = cand[np.arange(len(state)), slot]
    assert (picked != -2).all()  # a real candidate (a task or idle), never a missing slot
    # Where the route gives the decider a task, it is the one picked.
    routes = RouteBase._exact(problem, state, agent, cand)
    head = routes[np.arange(len(state)), agent, 0]
    assert (picked[head >= 0] == head[head >= 0]).all()
    assert base.calls == len(state) and base.missed == int((head < 0).sum())


def test_exact_route_base_beats_regret_insertion_on_static_vrp():
    problem = make("vrp-agent", n=3, m=5, interrupt=True)
    start = ev.start_states(problem, 100, 12345)
    exact = ev.run_policy(problem, RouteBase("exact"), start, seed=0)
    regret = ev.run_policy(problem, RouteBase("regret"), start, seed=0)
    optimum = ev.exact_test(problem.base, start)
    assert exact.completed.all()
    # Measured on these 100 episodes: +2.3% against the exact optimum, regret +5.6%.
    assert exact.length.mean() < regret.length.mean()
    assert exact.length.mean() / optimum.length.mean() - 1 < 0.035
