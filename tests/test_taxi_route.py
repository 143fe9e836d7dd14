"""Taxi's route-plan base (gpp/learning/taxi_route.py): the enumeration is the best plan
under its cost model, the plan obeys the taxi rules, never reads a waiting fare's hidden
destination, and the greedy-first wrapper runs it as action 0."""

import itertools

import numpy as np
import pytest

from gpp import evaluation as ev
from gpp.learning.greedy_first import GreedyFirst
from gpp.learning.route_base import insert_routes
from gpp.learning.taxi_route import (
    MAX_PLANS,
    TaxiRouteBase,
    enumerate_routes,
    plan_count,
    plans,
    taxi_costs,
)
from gpp.problems import make
from gpp.problems.taxi import CARRIED, DELIVERED, WAITING


def every_plan(n, todo, allowed):
    """Every assignment of the todo fares to cabs that can carry them, in every order."""
    fares = [j for j in range(len(todo)) if todo[j]]
    for owner in itertools.product(range(n), repeat=len(fares)):
        if any(not allowed[i, j] for i, j in zip(owner, fares, strict=True)):
            continue
        per = [[j for j, i in zip(fares, owner, strict=True) if i == c] for c in range(n)]
        yield from itertools.product(*(itertools.permutations(r) for r in per))


def plan_score(orders, agent_cost, task_cost, head, weight):
    """Makespan + weight x total cost of one plan, written out leg by leg."""
    spans = []
    for c, route in enumerate(orders):
        at = head[c] - 1
        span = agent_cost[c, at] if at >= 0 else 0.0
        for j in route:
            span += task_cost[at, j] if at >= 0 else agent_cost[c, j]
            at = j
        spans.append(span)
    return max(spans) + weight * sum(spans)


def first_fares(orders, head):
    return [head[c] if head[c] > 0 else (r[0] + 1 if r else 0) for c, r in enumerate(orders)]


def brute_force(agent_cost, task_cost, head, todo, allowed, weight):
    """The best score of every plan."""
    n = agent_cost.shape[0]
    return min(
        plan_score(o, agent_cost, task_cost, head, weight) for o in every_plan(n, todo, allowed)
    )


def plan_key(agent_cost, task_cost, head, todo, allowed, alloc, weight):
    """The best score among plans whose first fares are ``alloc`` (ties are legal)."""
    n = agent_cost.shape[0]
    return min(
        (
            plan_score(o, agent_cost, task_cost, head, weight)
            for o in every_plan(n, todo, allowed)
            if first_fares(o, head) == list(alloc)
        ),
        default=np.inf,
    )


def mid_episode_states(problem, episodes=80, seed=3, steps=2):
    """Start states advanced a few greedy decisions: carriers, delivered fares, waiting."""
    state = ev.start_states(problem, episodes, seed)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        problem.decide(state, problem.greedy(state), rng)
    return state


@pytest.mark.parametrize("n,m", [(2, 3), (3, 3), (2, 4)])
@pytest.mark.parametrize("weight", [0.0, 1.0])
def test_enumeration_finds_the_best_plan_of_its_model(n, m, weight):
    p = make("taxi", n=n, m=m, capacity="1," * (n - 1) + "0.5", weight=("1," * (m - 1)) + "0.5")
    state = mid_episode_states(p)
    agent_cost, task_cost, head, todo, allowed = taxi_costs(p, state)
    alloc = enumerate_routes(agent_cost, task_cost, head, todo, allowed, weight)
    checked = 0
    for b in range(len(state)):
        if not todo[b].any():
            continue
        best = brute_force(agent_cost[b], task_cost[b], head[b], todo[b], allowed[b], weight)
        got = plan_key(agent_cost[b], task_cost[b], head[b], todo[b], allowed[b], alloc[b], weight)
        assert got == pytest.approx(best, rel=1e-9, abs=1e-6), b
        checked += 1
    assert checked > 40


@pytest.mark.parametrize("n,m", [(2, 3), (3, 3)])
def test_exact_search_finds_the_enumerations_best_plan(n, m):
    """search="exact" (Held-Karp over fares plus the best partition) scores as the best
    plan of every assignment and order, capacity included."""
    p = make("taxi", n=n, m=m, capacity="1," * (n - 1) + "0.5", weight=("1," * (m - 1)) + "0.5")
    state = mid_episode_states(p)
    costs = taxi_costs(p, state)
    agent_cost, task_cost, head, todo, allowed = costs
    alloc = TaxiRouteBase("exact", weight=0.7).allocation(p, state)
    checked = 0
    for b in range(len(state)):
        if not todo[b].any():
            continue
        best = brute_force(agent_cost[b], task_cost[b], head[b], todo[b], allowed[b], 0.7)
        got = plan_key(agent_cost[b], task_cost[b], head[b], todo[b], allowed[b], alloc[b], 0.7)
        assert got == pytest.approx(best, rel=1e-9, abs=1e-6), b
        checked += 1
    assert checked > 40


def test_plans_are_every_order_of_fares_and_separators():
    seq = plans(3, 3)
    assert len(seq) == plan_count(3, 3) == 60
    assert len({tuple(r) for r in seq}) == 60
    assert ((seq == -1).sum(axis=1) == 2).all()
    assert plan_count(2, 4) == MAX_PLANS


def test_above_the_plan_limit_the_plan_is_regret_insertion():
    p = make("taxi", n=3, m=4)
    assert plan_count(3, 4) > MAX_PLANS
    state = mid_episode_states(p, episodes=60)
    want = TaxiRouteBase("regret", weight=1.2).allocation(p, state)
    np.testing.assert_array_equal(TaxiRouteBase(weight=1.2).allocation(p, state), want)
    # Enumerating would have chosen otherwise somewhere: the fallback is what ran.
    every = enumerate_routes(*taxi_costs(p, state), 1.2)
    assert (every != want).any()


@pytest.mark.parametrize("search", ["enumerate", "exact", "regret", "cheapest"])
@pytest.mark.parametrize("variant", ["loiter", "noloiter"])
def test_route_plan_obeys_the_taxi_rules(search, variant):
    p = make("taxi", n=2, m=3, variant=variant, capacity="1,0.5", weight="1,0.5,1")
    state = mid_episode_states(p, episodes=120)
    alloc = TaxiRouteBase(search).allocation(p, state)
    status, carrier = state["status"], state["carrier"]
    rows = np.arange(len(state))[:, None]
    j = np.maximum(alloc - 1, 0)
    carrying = (status == CARRIED)[:, None, :] & (carrier[:, None, :] == np.arange(2)[:, None])
    own = carrying.argmax(axis=2)
    # C3: a carrier keeps its fare; everybody else goes for a waiting fare or nothing.
    carries = carrying.any(axis=2)
    np.testing.assert_array_equal(alloc[carries], (own + 1)[carries])
    free = ~carries & (alloc > 0)
    assert (status[rows, j][free] == WAITING).all()
    assert not (status[rows, j][alloc > 0] == DELIVERED).any()
    # No waiting fare twice, and never a fare too heavy for the cab (cab 1 holds 0.5).
    both = (alloc[:, 0] == alloc[:, 1]) & (alloc[:, 0] > 0)
    assert not both.any()
    heavy = (alloc[:, 1] > 0) & ~carries[:, 1] & np.isin(alloc[:, 1] - 1, [0, 2])
    assert not heavy.any()
    # Work is left undone only when nothing waits.
    idle = (alloc == 0).all(axis=1) & (status == WAITING).any(axis=1)
    assert not idle.any()


def test_route_plan_never_reads_a_waiting_fares_true_destination():
    p = make("taxi", n=2, m=3)
    state = mid_episode_states(p, episodes=100, steps=1)
    waiting = (state["status"] == WAITING)[..., None]
    assert waiting.any() and (~waiting).any()
    other = state.copy()
    other["dest"] = np.where(waiting, np.nan, other["dest"])
    base = TaxiRouteBase()
    np.testing.assert_array_equal(base.allocation(p, state), base.allocation(p, other))


def test_insertion_fallback_equals_enumeration_for_one_fare():
    """With one waiting fare every rule inserts it where the enumeration puts it."""
    p = make("taxi", n=3, m=3)
    state = mid_episode_states(p, episodes=120, steps=3)
    agent_cost, task_cost, head, todo, allowed = taxi_costs(p, state)
    one = todo.sum(axis=1) == 1
    assert one.sum() > 10
    want = enumerate_routes(agent_cost, task_cost, head, todo, allowed, 1.0)[one]
    first = insert_routes(agent_cost, task_cost, head, todo, "regret", allowed, 1.0)[:, :, 0]
    got = np.where(first >= 0, first + 1, 0)[one]
    np.testing.assert_array_equal(got, want)


def test_greedy_first_with_the_route_reference_runs_the_plan_as_action_0():
    p = make("taxi", n=2, m=3)
    start = ev.start_states(p, 60, 5)
    plain = ev.run_policy(p, TaxiRouteBase(), start, seed=5)
    wrapped = GreedyFirst(p, reference=TaxiRouteBase())
    zero = ev.run_policy(wrapped, lambda pr, st, s: np.zeros(len(st), np.int64), start, seed=5)
    np.testing.assert_array_equal(plain.steps, zero.steps)
    np.testing.assert_array_equal(plain.distance, zero.distance)
    np.testing.assert_array_equal(wrapped.joint(start, np.full(60, 5)), np.full(60, 5))


def test_bad_search_or_weight_is_refused():
    with pytest.raises(ValueError, match="search must be one of"):
        TaxiRouteBase("best")
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="weight must be a finite number"):
            TaxiRouteBase(weight=bad)


def test_every_comparison_with_greedy_policy_names_what_it_ran():
    """On the route-reference wrapper greedy_policy runs the plan (action 0), so the
    learner's periodic test, its stats and the recorder call that baseline "route"; the
    plain problem and the greedy-first wrapper keep "greedy"."""
    from gpp.evaluation import BASELINES, baseline_name

    assert baseline_name(make("taxi")) == "greedy"
    assert baseline_name(make("taxi", greedy_first=True)) == "greedy"
    on_route = make("taxi", greedy_first=True, reference="route")
    assert baseline_name(on_route) == "route" and "route" in BASELINES
    assert baseline_name(make("vrp-agent", interrupt=True)) == "greedy_interrupt"
    # A "greedy" row runs on the problem underneath the wrapper (gpp policy-test, the
    # final policy test): there greedy_policy is the heuristic again.
    from gpp.evaluation import heuristic_problem

    assert heuristic_problem(on_route) is on_route.base
    plain_first = make("taxi", greedy_first=True)
    assert heuristic_problem(plain_first) is plain_first
    # And what the wrapper runs is the plan, episode for episode.
    start = ev.start_states(on_route, 40, 2)
    a = ev.run_policy(on_route, ev.greedy_policy, start, seed=2)
    b = ev.run_policy(make("taxi"), TaxiRouteBase(), start, seed=2)
    np.testing.assert_array_equal(a.steps, b.steps)
