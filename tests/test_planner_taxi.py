"""Taxi baselines plan only on what a cab can observe: the OR-Tools planner and the
sampled-destination lookahead never read a waiting fare's hidden destination; action 0 of
the greedy-first joint view is greedy's option."""

import numpy as np
import pytest

from gpp import evaluation as ev
from gpp.learning.greedy_first import GreedyFirst
from gpp.learning.observed_lookahead import ObservedLookahead, resample_hidden
from gpp.problems import make
from gpp.problems.taxi import WAITING


def _with_other_hidden_destinations(problem, state, seed=99):
    """The same states with every waiting fare's true destination moved elsewhere."""
    other = state.copy()
    rng = np.random.default_rng(seed)
    draw = rng.random(other["dest"].shape) * problem.params.w
    waiting = (other["status"] == WAITING)[..., None]
    other["dest"] = np.where(waiting, draw, other["dest"])
    assert not np.allclose(other["dest"], state["dest"])
    return other


@pytest.mark.parametrize("variant", ["loiter", "noloiter"])
def test_lookahead_decisions_do_not_depend_on_hidden_destinations(variant):
    p = make("taxi", n=2, m=3, variant=variant)
    start = ev.start_states(p, 12, 4)
    other = _with_other_hidden_destinations(p, start)
    s = p.observe(start)
    np.testing.assert_array_equal(s, p.observe(other))
    a = ObservedLookahead([ev.greedy_policy], samples=2, seed=3)(p, start, s)
    b = ObservedLookahead([ev.greedy_policy], samples=2, seed=3)(p, other, s)
    np.testing.assert_array_equal(a, b)
    # The caller's state is left as it was.
    assert np.isfinite(start["dest"]).all()


def test_resampled_destinations_follow_the_pickup_distribution():
    p = make("taxi", n=2, m=3)
    state = p.reset(np.random.default_rng(0), 4000)
    before = state["dest"].copy()
    resample_hidden(p, state, np.random.default_rng(1))
    # Drawn as the simulator draws the true ones (N(P, sigma^2 I), clipped): the same
    # spread about the pickups, different values.
    new_sd = (state["dest"] - state["task"]).std()
    old_sd = (before - state["task"]).std()
    assert abs(new_sd / old_sd - 1) < 0.03
    assert 0.5 * p.params.sigma < new_sd < p.params.sigma
    assert not np.allclose(before, state["dest"])
    # A carried fare keeps its (revealed) destination.
    state["status"][:, 0] = 1
    kept = state["dest"][:, 0].copy()
    resample_hidden(p, state, np.random.default_rng(2))
    np.testing.assert_array_equal(state["dest"][:, 0], kept)


@pytest.mark.parametrize("variant", ["loiter", "noloiter"])
def test_greedy_first_action_0_is_greedy_episode_for_episode(variant):
    p = make("taxi", n=2, m=3, variant=variant)
    start = ev.start_states(p, 60, 5)
    plain = ev.run_policy(p, ev.greedy_policy, start, seed=5)
    wrapped = GreedyFirst(p)
    zero = ev.run_policy(wrapped, lambda pr, st, s: np.zeros(len(st), np.int64), start, seed=5)
    np.testing.assert_array_equal(plain.steps, zero.steps)
    np.testing.assert_array_equal(plain.distance, zero.distance)
    # Every other action is the problem's own option; slot 0 is always valid.
    s = p.observe(start)
    ok = wrapped.valid_actions(s)
    assert ok[:, 0].all()
    np.testing.assert_array_equal(ok[:, 1:], p.valid_actions(s)[:, 1:])
    np.testing.assert_array_equal(wrapped.joint(start, np.full(60, 5)), np.full(60, 5))


def test_planner_plans_taxi_without_reading_hidden_destinations():
    pytest.importorskip("ortools")
    from gpp.baselines.planner import PlannerPolicy, PlannerSpec

    p = make("taxi", n=2, m=3, p_fail=0.0)
    start = ev.start_states(p, 6, 8)
    other = _with_other_hidden_destinations(p, start)
    # A solution limit (not the clock) ends each search, so both runs search alike.
    spec = PlannerSpec(time=20.0, solutions=30)
    s = p.observe(start)
    a = PlannerPolicy(spec)(p, start, s)
    b = PlannerPolicy(spec)(p, other, s)
    np.testing.assert_array_equal(a, b)
    # Run to the end: every fare delivered, and a plan at (nearly) every pickup, each of
    # which reveals a destination: three fares give three decisions with fares waiting.
    test = ev.planner_test(p, start, PlannerSpec(time=20.0, solutions=30), seed=1)
    assert test.completed.all()
    assert test.extra["replans"] >= 2 * len(start)
    assert test.extra["replans"] <= test.extra["decisions"]


def test_route_lookahead_scores_length_plus_weighted_distance_and_protects_the_plan():
    from gpp.learning.taxi_route import TaxiRouteBase

    p = make("taxi", n=2, m=3, variant="loiter")
    start = ev.start_states(p, 16, 5)
    s = p.observe(start)
    plan = TaxiRouteBase()
    # "sum" with a distance weight: exactly length + weight * distance, ties by steps.
    from gpp.learning.lookahead import run_to_end

    sim = start.copy()
    run_to_end(p, sim, plan, np.random.default_rng(0), p.t_max)
    m = p.episode_metrics(sim)
    for w in (0.0, 0.5, 2.0):
        la = ObservedLookahead([plan], objective="sum", distance_weight=w)
        got = la._score(p, sim)
        np.testing.assert_allclose(got, m["length"] + w * m["distance"], rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match="distance_weight"):
        ObservedLookahead([plan], objective="sum", distance_weight=-1.0)
    # protect reaches LookaheadPolicy: so large that no option can beat the plan's own.
    la = ObservedLookahead([plan], samples=4, crn=True, protect=1e9, objective="sum")
    np.testing.assert_array_equal(la(p, start, s), plan(p, start, s))
    assert la.decided == 16 and la.kept > 0
