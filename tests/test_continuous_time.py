"""Continuous-time options against the stepped simulator, and the exact continuous optimum
(Held-Karp + partition) against the plan search run in the simulator."""

import itertools

import numpy as np
import pytest

from gpp import evaluation as ev
from gpp.baselines.exact import estimate, solve_exact
from gpp.baselines.optimal import solve_optimal
from gpp.learning.learners import SMDPQ, SarsaLambda
from gpp.params import ParamError
from gpp.problems import make
from gpp.transitions import Transitions


def lengths_and_order(problem, start):
    """Greedy episodes step by step: final length and the order tasks got done."""
    state = start.copy()
    rng = np.random.default_rng(0)
    order = np.full(start["done"].shape, -1)
    rank = 0
    while not problem.done(state).all():
        before = state["done"].copy()
        problem.decide(state, problem.greedy(state), rng)
        new = state["done"] & ~before
        order[new] = rank
        rank += 1
    return problem.episode_metrics(state), np.argsort(order, axis=1, kind="stable")


@pytest.mark.parametrize("jump", [True, False])
def test_stepped_converges_to_continuous_as_dt_shrinks(jump):
    # Same start states (reset draws nothing that depends on dt), greedy policy; the step
    # loop at dt = 0.01 s is 1000x finer than the default 10 s step.
    cont = make("vrp", n=2, m=3, dt=10.0, jump=jump)
    start = cont.reset(np.random.default_rng(5), 200)
    got = {}
    for dt in (10.0, 1.0, 0.01):
        fine = make("vrp", n=2, m=3, dt=dt, time="stepped", t_max=10**7)
        got[dt] = lengths_and_order(fine, start)
    ref, ref_order = lengths_and_order(cont, start)
    err = {dt: np.abs(m["length"] - ref["length"]).mean() for dt, (m, _) in got.items()}
    # The stepped overshoot is at most one step per option: it shrinks with dt.
    assert err[10.0] > err[1.0] > err[0.01]
    fine, fine_order = got[0.01]
    agree = (fine_order == ref_order).all(axis=1)
    assert agree.mean() >= 0.97
    # Where the decisions agree, 0.01 s steps overshoot by < one 0.3 m step per task.
    np.testing.assert_allclose(fine["length"][agree], ref["length"][agree], atol=3 * 0.3 / 6000)
    np.testing.assert_allclose(fine["distance"][agree], ref["distance"][agree], atol=1e-3)


def test_seeded_runs_are_bit_identical_in_continuous_time():
    for overrides in ({}, {"jump": False}, {"agent": "uav"}, {"env": "windy"}):
        p = make("vrp", n=2, m=3, **overrides)
        runs = []
        for _ in range(2):
            start = ev.start_states(p, 64, 11)
            t = ev.run_policy(p, ev.random_policy(3), start, seed=4)
            runs.append((t.steps, t.length, t.distance))
        for a, b in zip(*runs, strict=True):
            assert np.array_equal(a, b)
        if overrides.get("agent") == "uav" or overrides.get("env"):
            assert (runs[0][0] % 1 != 0).any()  # cut steps: durations between steps


def test_real_durations_discount_the_bootstrap():
    # A row of duration k = 2.5 bootstraps with gamma**2.5, not gamma**2 or gamma**3.
    learner = SMDPQ(2, 1, alpha=1.0, gamma=0.9)
    learner.table.add(np.array([1]), np.array([0]), np.array([1.0]))
    batch = Transitions(
        episode=[0], step=[0], s=[0], a=[0], r=[0.0], k=[2.5], s2=[1],
        terminated=[False], truncated=[True], greedy=[True],
    )  # fmt: skip
    learner.update(batch)
    assert learner.table.get(np.array([0]), np.array([0]))[0] == pytest.approx(0.9**2.5)
    # SARSA keeps the row pending until its successor arrives: k must survive the wait.
    sarsa = SarsaLambda(3, 1, alpha=1.0, gamma=0.9, lambda_=0.0)
    sarsa.table.add(np.array([1]), np.array([0]), np.array([1.0]))
    sarsa.update(Transitions(
        episode=[0], step=[0], s=[0], a=[0], r=[0.0], k=[2.5], s2=[1],
        terminated=[False], truncated=[False], greedy=[True],
    ))  # fmt: skip
    sarsa.update(Transitions(
        episode=[0], step=[1], s=[1], a=[0], r=[0.0], k=[1.0], s2=[2],
        terminated=[True], truncated=[False], greedy=[True],
    ))  # fmt: skip
    assert sarsa.table.get(np.array([0]), np.array([0]))[0] == pytest.approx(0.9**2.5)


def instances(problem, count, seed):
    return ev.start_states(problem, count, seed)


def test_exact_dp_equals_the_plan_search_when_the_radius_is_zero():
    # r = 1e-6 m: touching a disk is visiting its centre, so Held-Karp over centre
    # distances is the continuous optimum, and the best simulated plan must match it.
    p = make("vrp", n=2, m=3, done_radius=1e-6)
    start = instances(p, 300, 1)
    exact = solve_exact(p, start)
    plan = solve_optimal(p, start)
    assert exact.exact.all()
    np.testing.assert_allclose(exact.lower["length"], plan.metrics["length"], atol=1e-8)
    np.testing.assert_allclose(exact.upper["length"], plan.metrics["length"], atol=1e-12)
    # Ties aside, the plans agree too: the same makespan-optimal routes.
    assert np.isclose(exact.upper["distance"], plan.metrics["distance"]).mean() > 0.95


def test_exact_bounds_bracket_the_plan_search_with_the_default_radius():
    p = make("vrp", n=2, m=3)
    assert p.done_radius == 100.0
    start = instances(p, 300, 2)
    exact = solve_exact(p, start)
    plan = solve_optimal(p, start).metrics["length"]
    assert (exact.lower["length"] <= plan + 1e-12).all()
    assert (plan <= exact.upper["length"] + 1e-12).all()
    # The bounds are not vacuous: strictly apart somewhere, equal (exact) elsewhere.
    assert exact.exact.any() and not exact.exact.all()
    assert np.isclose(exact.upper["length"], plan, rtol=1e-9).mean() > 0.8


def test_held_karp_on_a_hand_checked_line():
    # One agent at x=0 and tasks at x=3000, 1000, 2000 on a line: the open path visits
    # them in x order, 3000 m; with r = 100 m the bound is 3000 - 100 - 2 x 200 = 2500 m
    # (touch legs) while aiming at centres it flies 3000 - 100 = 2900 m (each touch
    # ends a leg 100 m short, the next leg is 100 m longer).
    p = make("vrp", n=1, m=3)
    s = p.reset(np.random.default_rng(0), 1)
    s["pos"] = np.array([[[0.0, 3000.0]]])
    s["task"] = np.array([[[3000.0, 3000.0], [1000.0, 3000.0], [2000.0, 3000.0]]])
    s["done"] = np.zeros((1, 3), bool)
    exact = solve_exact(p, s)
    assert exact.lower["length"][0] * 6000 == pytest.approx(2500.0)
    assert exact.upper["length"][0] * 6000 == pytest.approx(2900.0)
    assert exact.plan[0, 0].tolist() == [1, 2, 0]


def test_partition_matches_brute_force_over_assignments_and_orders():
    p = make("vrp", n=2, m=4, done_radius=1e-6)
    start = instances(p, 20, 3)
    exact = solve_exact(p, start)
    pos, task = start["pos"], start["task"]
    for b in range(len(start)):
        best = np.inf
        for owner in itertools.product(range(2), repeat=4):
            spans = []
            for i in range(2):
                mine = [j for j in range(4) if owner[j] == i and not start["done"][b, j]]
                span = 0.0 if not mine else np.inf
                for order in itertools.permutations(mine):
                    pts = [pos[b, i]] + [task[b, j] for j in order]
                    span = min(span, sum(np.hypot(*(q - r)) for r, q in itertools.pairwise(pts)))
                spans.append(span)
            best = min(best, max(spans))
        assert exact.lower["length"][b] * 6000 == pytest.approx(best, abs=1e-4)


def test_too_large_for_the_exact_dp_is_refused_up_front():
    # 3 x 8 is the size the DP is for; 100000 episodes of it at once are not.
    assert estimate(3, 8, 500)[0] < 60
    seconds, nbytes = estimate(3, 8, 100_000)
    assert seconds > 600
    p = make("vrp", n=3, m=8)
    start = p.reset(np.random.default_rng(0), 100_000)
    with pytest.raises(ParamError, match=r"about .* s and .* MiB.*planner"):
        solve_exact(p, start)
    with pytest.raises(ParamError, match="straight-line"):
        solve_exact(make("vrp", agent="uav"), start.take(np.arange(5)))


def test_exact_hook_in_the_policy_test():
    p = make("vrp", n=2, m=3)
    start = ev.start_states(p, 50, 9)
    rows = ev.compare(
        [ev.run_policy(p, ev.greedy_policy, start, name="greedy"), ev.exact_test(p, start)],
        reference="exact",
    )
    greedy = rows[0]
    assert greedy["gap_to_exact"] > 0  # greedy is never better than the optimum on average


def test_taxi_stepped_converges_to_continuous_as_dt_shrinks():
    # Pickups (which reveal destinations) and deliveries end options; no closed form
    # here, so this checks the cut step against ever finer whole steps.
    kw = {"n": 2, "m": 3, "p_fail": 0.0}
    cont = make("taxi", **kw)
    start = cont.reset(np.random.default_rng(8), 60)
    ref, ref_order = lengths_and_order(cont, start)
    errs = []
    for dt in (10.0, 0.5):
        fine = make("taxi", dt=dt, time="stepped", t_max=int(20_000 / dt), **kw)
        got, order = lengths_and_order(fine, start)
        agree = (order == ref_order).all(axis=1)
        errs.append(np.abs(got["length"] - ref["length"])[agree].mean())
    assert agree.mean() >= 0.9
    assert errs[1] < errs[0] / 10
    # At 0.5 s steps each of the 6 events overshoots by less than one 7.5 m step.
    assert errs[1] <= 6 * 7.5 / 5000
