"""Greedy heuristic and exact optimum on hand-checked instances, and the policy test."""

import numpy as np
import pytest

from gpp import evaluation as ev
from gpp.baselines.optimal import allocation_plans, count_plans, solve_optimal
from gpp.params import ParamError
from gpp.problems import make


def one(problem, agents, tasks):
    s = problem.reset(np.random.default_rng(0), 1)
    s["pos"] = np.array([agents], float)
    s["task"] = np.array([tasks], float)
    s["done"] = np.zeros((1, len(tasks)), bool)
    return s


def run_greedy(problem, state):
    rng = np.random.default_rng(0)
    while not problem.done(state).all():
        problem.decide(state, problem.greedy(state), rng)
    return state


def test_plan_enumeration_counts():
    for n, m in [(1, 3), (2, 1), (2, 2), (2, 3), (2, 4), (3, 3)]:
        plans = allocation_plans(n, m)
        assert len(plans) == count_plans(n, m)
        # every plan puts each task on exactly one route
        for plan in plans:
            assert sorted(plan[plan >= 0].tolist()) == list(range(m))
    assert count_plans(2, 3) == 24 and count_plans(2, 4) == 120


def test_greedy_is_beaten_by_the_optimum_on_a_hand_checked_instance():
    """Tasks at x=2000 and x=2400 on one line; agent A at x=1000, agent B at x=5000.

    Greedy: A takes the nearest pair (T0, 1000 m), B gets T1 (2600 m: ceil(2600/300) = 9
    steps) while A, finished, may not double up: makespan 9 steps. Optimal: A flies to T1
    through T0 (T0 done on the way after 900 m, step 3; 1400 - 100 m radius = 1300 m to
    T1's radius: ceil(1300/300) = 5 steps): makespan 5 steps.
    """
    p = make("vrp", n=2, m=2, time="stepped")
    s = one(p, [[1000, 3000], [5000, 3000]], [[2000, 3000], [2400, 3000]])
    assert run_greedy(p, s.copy())["t"][0] == 9
    best = solve_optimal(p, s)
    assert best.steps[0] == 5
    assert best.completed[0]
    # Continuous time: greedy's B flies 2600 - 100 m, the optimum's A 900 + 400 m.
    p = make("vrp", n=2, m=2, time="continuous")
    assert run_greedy(p, s.copy())["t"][0] == pytest.approx(2500 / 300)
    best = solve_optimal(p, s)
    assert best.steps[0] == pytest.approx(1300 / 300) and best.completed[0]


@pytest.mark.parametrize("time", ["stepped", "continuous"])
def test_greedy_equals_optimum_for_one_task(time):
    p = make("vrp", n=2, m=1, time=time)
    start = ev.start_states(p, 200, 3)
    g = ev.run_policy(p, ev.greedy_policy, start, name="greedy")
    o = ev.optimal_test(p, start)
    assert np.array_equal(g.steps, o.steps)
    # nearest agent: (d - radius) / step, whole steps (ceil) when stepped
    d = np.hypot(*(start["pos"] - start["task"]).transpose(2, 0, 1)).min(axis=1)
    expected = np.maximum((d - 100.0) / 300.0, 0)
    if time == "stepped":
        assert np.array_equal(o.steps, np.ceil(expected))
    else:
        np.testing.assert_allclose(o.steps, expected, rtol=1e-12)


def test_optimum_never_worse_than_greedy_and_strictly_better_on_average():
    p = make("vrp", n=2, m=3)
    start = ev.start_states(p, 100, 0)
    g = ev.run_policy(p, ev.greedy_policy, start, name="greedy")
    o = ev.optimal_test(p, start)
    assert (o.steps <= g.steps).all()
    assert o.length.mean() < 0.95 * g.length.mean()


def test_optimum_rejects_stochastic_and_too_large_instances():
    with pytest.raises(ParamError, match="deterministic"):
        p = make("vrp", p_fail=0.1)
        solve_optimal(p, p.reset(np.random.default_rng(0), 2))
    with pytest.raises(ParamError, match="limit"):
        p = make("vrp", n=3, m=8)
        solve_optimal(p, p.reset(np.random.default_rng(0), 10))


def test_policy_test_counts_timeouts_and_rejects_outliers():
    p = make("vrp", n=2, m=3)
    start = ev.start_states(p, 50, 1)
    # A policy that never allocates anybody cannot finish: every episode times out.
    idle = ev.run_policy(
        p, lambda prob, st, s: np.zeros(len(st), np.int64), start, name="idle", timeout=30
    )
    assert idle.timeouts == 50 and (idle.steps == 30).all()
    assert idle.summary()["n"] == 0 and idle.summary()["timeouts"] == 50
    g = ev.run_policy(p, ev.greedy_policy, start, name="greedy", timeout=12)
    assert 0 < g.timeouts < 50  # some episodes need more than 12 steps
    raw, robust = g.summary(), g.summary(reject_outliers=True)
    assert raw["n"] == 50 - g.timeouts
    values = g.length[g.completed]
    keep = np.abs(values - values.mean()) <= 2 * values.std()
    assert robust["n"] == keep.sum() and robust["mean"] == pytest.approx(values[keep].mean())
    rows = ev.compare([g, ev.optimal_test(p, start)], reject_outliers=True)
    assert rows[0]["timeouts"] == g.timeouts and "gap_to_optimal" in rows[0]
    table = ev.format_table(rows, p.length_unit)
    assert "length(2sd)" in table
    # A legend line under the table for each column shown, in the problem's own unit.
    legend = [line for line in table.splitlines() if line.startswith("  ")]
    assert any(
        line.startswith("  length, std, median") and "world widths" in line for line in legend
    )
    for head in ("length(2sd):", "timeouts:", "vs X:", "ms/decision"):
        assert any(line.lstrip().startswith(head) for line in legend), (head, legend)
    assert not any("unlearned" in line for line in legend)  # no table row, no such column


def test_policy_test_is_reproducible():
    p = make("vrp", p_fail=0.1)
    a = ev.run_policy(p, ev.greedy_policy, ev.start_states(p, 30, 5), seed=5)
    b = ev.run_policy(p, ev.greedy_policy, ev.start_states(p, 30, 5), seed=5)
    assert np.array_equal(a.steps, b.steps) and np.array_equal(a.distance, b.distance)


@pytest.mark.parametrize("name", ["vrp", "vrp-agent", "taxi"])
def test_the_legend_unit_is_the_unit_of_the_reported_lengths(name):
    """vrp-agent reports its base vrp's lengths (world widths); its legend said "primitive
    steps", the unit of the abstract Problem, under the main job's table."""
    assert make(name).length_unit.startswith("world widths")
