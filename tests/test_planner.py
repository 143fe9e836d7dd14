"""The OR-Tools planner baseline: optimal where the plan search can check it, never a dual
allocation, re-planning at every event on dynamic instances, one line when it is missing."""

import dataclasses
import sys

import numpy as np
import pytest

from cli.main import main
from gpp import evaluation as ev
from gpp.baselines import planner as pl
from gpp.baselines.optimal import allocation_plans
from gpp.params import ParamError
from gpp.problems import make

FAST = pl.PlannerSpec(time=0.05)
# Where the test needs the best plan: tabu search stopped after 20 solutions, found the
# optimum on every instance below; a solution count, unlike the clock, does not depend on
# how loaded the machine is (the time limit is only a backstop).
EXACT = pl.PlannerSpec(time=30.0, search="tabu", solutions=20)


@pytest.fixture
def ortools():
    return pytest.importorskip("ortools")


def continuous_makespan(starts, tasks, routes, speed):
    """Straight-line makespan of ``routes`` (task indices, -1 padding), computed here."""
    ends = []
    for i, route in enumerate(routes):
        at, t = starts[i], 0.0
        for j in route:
            if j >= 0:
                t += np.hypot(*(tasks[j] - at)) / speed
                at = tasks[j]
        ends.append(t)
    return max(ends)


class Recorder:
    """Wraps a policy: keeps every joint allocation it chose for a live episode."""

    def __init__(self, policy):
        self.policy, self.allocs, self.calls, self.open_calls = policy, [], 0, 0

    def __call__(self, problem, state, s):
        action = self.policy(problem, state, s)
        live = ~problem.done(state)
        self.allocs.append(problem.options.decode(action)[live])
        self.calls += int(live.sum())
        # decisions with a task still to allocate (a taxi may only have deliveries left)
        self.open_calls += int(problem.free_task_mask(state)[live].any(axis=1).sum())
        return action

    def __getattr__(self, name):  # decision_seconds etc. of the wrapped planner
        return getattr(self.policy, name)


def test_missing_ortools_is_one_line_naming_the_extra_before_any_work(monkeypatch, capsys):
    for name in ("ortools", "ortools.constraint_solver", "ortools.constraint_solver.pywrapcp"):
        monkeypatch.setitem(sys.modules, name, None)
    assert not pl.available()
    rc = main(["policy-test", "vrp", "--policies", "greedy,planner", "--episodes", "3"])
    out, err = capsys.readouterr()
    assert rc == 2
    assert out == ""  # not even greedy ran
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "pip install '.[ortools]'" in err
    with pytest.raises(pl.MissingExtra, match=r"\[ortools\]"):
        pl.PlannerPolicy()


def test_planned_routes_are_the_continuous_optimum_on_2x3(ortools):
    p = make("vrp", n=2, m=3)
    start = ev.start_states(p, 30, 5)
    plans = allocation_plans(2, 3)
    for b in range(len(start)):
        inst, ids = pl.observe_instance(p, start, b)
        assert ids.tolist() == list(range(3))
        plan = pl.solve(inst, EXACT.time, EXACT.search, EXACT.solutions)
        best = min(continuous_makespan(inst.starts, inst.tasks, r, p.params.v) for r in plans)
        mine = continuous_makespan(inst.starts, inst.tasks, plan.routes, p.params.v)
        # arcs are integers of 1/10,000 of a world crossing: that is the tolerance
        assert mine == pytest.approx(best, abs=2 * 3 * 200.0 / 10_000)
        assert plan.makespan == pytest.approx(mine, abs=2 * 3 * 200.0 / 10_000)
        assert sorted(j for r in plan.routes for j in r) == [0, 1, 2]


def test_executed_plan_equals_the_plan_search_optimum_on_2x3(ortools):
    # A fine step and a small done radius make the simulated problem the continuous one
    # the planner solves; the plan search then has the same optimum in steps.
    p = make("vrp", n=2, m=3, dt=1.0, done_radius=1.0, t_max=100_000)
    start = ev.start_states(p, 30, 1)
    planner = ev.planner_test(p, start, EXACT)
    optimal = ev.optimal_test(p, start)
    assert planner.completed.all()
    assert np.array_equal(planner.steps, optimal.steps)
    assert planner.extra["replans"] == len(start)  # static: planned once per episode


def test_executed_plan_is_never_better_than_the_optimum_at_the_default_step(ortools):
    p = make("vrp", n=2, m=3)
    start = ev.start_states(p, 30, 2)
    planner = ev.planner_test(p, start, EXACT)
    optimal = ev.optimal_test(p, start)
    greedy = ev.run_policy(p, ev.greedy_policy, start, name="greedy")
    assert (planner.steps >= optimal.steps).all()
    assert planner.length.mean() < greedy.length.mean()


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("vrp", dict(n=2, m=4)),
        ("vrp", dict(n=3, m=5, task="wandering")),
        ("vrp", dict(n=2, m=4, env="windy", p_fail=0.1)),
        ("taxi", dict(n=2, m=3)),
        ("taxi", dict(n=2, m=3, variant="noloiter")),
    ],
)
def test_executed_plan_never_dual_allocates(ortools, name, overrides):
    p = make(name, **overrides)
    start = ev.start_states(p, 6, 3)
    rec = Recorder(pl.PlannerPolicy(FAST))
    test = ev.run_policy(p, rec, start, name="planner")
    assert test.completed.all()
    for alloc in rec.allocs:
        for row in alloc:
            busy = row[row > 0]
            assert len(busy) == len(set(busy.tolist())), row


def test_taxi_plan_respects_capacity_and_replans_at_every_event(ortools):
    # fare 0 weighs 2: only cab 1 (capacity 2) may carry it
    p = make("taxi", n=2, m=3, capacity="1,2", weight="2,1,1", p_fail=0.0)
    start = ev.start_states(p, 6, 4)
    rec = Recorder(pl.PlannerPolicy(FAST))
    test = ev.run_policy(p, rec, start, name="planner")
    assert test.completed.all()
    assert all((a[:, 0] != 1).all() for a in rec.allocs)
    # destinations are revealed at pickup: every decision is a re-plan while fares wait
    assert rec.policy.replans == rec.open_calls
    assert rec.open_calls > len(start) * 2  # each pickup and delivery is an event


def test_rolling_horizon_replans_at_each_event_on_wandering_tasks(ortools):
    p = make("vrp", n=2, m=3, task="wandering")
    start = ev.start_states(p, 8, 6)
    rec = Recorder(pl.PlannerPolicy(FAST))
    test = ev.run_policy(p, rec, start, name="planner")
    assert test.completed.all()
    assert rec.policy.replans == rec.calls == len(rec.policy.decision_seconds)
    assert rec.calls >= len(start) * 2  # several events per episode, each one re-planned
    # and the same policy on the static instance plans once per episode
    q = make("vrp", n=2, m=3)
    rec = Recorder(pl.PlannerPolicy(FAST))
    ev.run_policy(q, rec, ev.start_states(q, 8, 6), name="planner")
    assert rec.policy.replans == 8 < rec.calls


def test_replan_always_on_a_static_instance_gives_the_same_makespan(ortools):
    p = make("vrp", n=2, m=3)
    start = ev.start_states(p, 10, 8)
    once = ev.planner_test(p, start, EXACT)
    every = ev.planner_test(p, start, dataclasses.replace(EXACT, replan="always"))
    assert every.extra["replans"] > once.extra["replans"] == 10
    # the remaining routes of the first plan stay feasible at every re-plan
    assert every.length.mean() <= once.length.mean() * 1.02


def test_policy_test_cli_has_the_planner_row_with_latency(ortools, capsys):
    rc = main(
        [
            "policy-test",
            "vrp",
            "--policies",
            "greedy,planner",
            "--episodes",
            "6",
            "--planner",
            "time=0.05,episodes=4",
        ]
    )
    out, _ = capsys.readouterr()
    assert rc == 0
    lines = out.splitlines()
    assert "ms/decision" in lines[1] and "p95 ms" in lines[1] and "replans" in lines[1]
    planner = next(line for line in lines if line.startswith("planner"))
    cells = planner.split()
    assert cells[5] == "4"  # episodes used
    timed = ev.planner_test(make("vrp"), ev.start_states(make("vrp"), 2, 0), FAST)
    # a plan takes at least the search time limit (guided local search runs to it)
    assert timed.extra["plan_ms_median"] >= 50.0
    assert timed.extra["latency_kind"] == "per episode"


@pytest.mark.parametrize(
    "text, needle",
    [
        ("time=0", "parameter 'time'"),
        ("time=abc", "parameter 'time'"),
        ("search=bfs", "parameter 'search'"),
        ("replan=maybe", "parameter 'replan'"),
        ("episodes=-1", "parameter 'episodes'"),
        ("solutions=1.5", "parameter 'solutions'"),
        ("speed=3", "unknown parameter 'speed'"),
    ],
)
def test_bad_planner_settings_are_one_line(text, needle):
    with pytest.raises(ParamError, match=needle):
        pl.parse_spec(text)


def test_planner_refuses_problems_it_cannot_plan(ortools):
    with pytest.raises(ParamError, match="view=smdp"):
        pl.check_problem(make("vrp", view="mdp"))
    with pytest.raises(ParamError, match="vrp and taxi"):
        pl.check_problem(make("maze"))


EXPERIMENT = """
[experiment]
name = "tiny_planner"
problem = "vrp"
[base]
episodes = 100
batch = 32
[base.overrides]
m = 2
[[run]]
label = "default"
[test]
episodes = 6
planner_time = 0.05
planner_episodes = 3
"""


def test_experiment_tables_gain_the_planner_column(ortools, tmp_path):
    from gpp import experiments

    path = tmp_path / "exp.toml"
    path.write_text(EXPERIMENT)
    result = experiments.run_experiment(path, out_dir=tmp_path, progress=None)
    row = result.rows[0]
    assert row["planner_episodes"] == 3
    assert np.isfinite(row["planner_length"]) and np.isfinite(row["gap_to_planner_length"])
    base = result.runs[0].baselines
    # the gap is paired on the planner's 3 episodes
    learned = result.runs[0].test.length[:3]
    assert row["gap_to_planner_length"] == pytest.approx(
        learned.mean() / base.planner.length.mean() - 1.0
    )
    md = (result.out_dir / "results.md").read_text()
    head = next(line for line in md.splitlines() if line.startswith("| run"))
    assert "planner (episodes)" in head and "vs planner" in head and "ms/decision" in head
    planner_line = next(line for line in md.splitlines() if line.startswith("- planner:"))
    assert "3 episodes" in planner_line and "guided local search 0.05 s" in planner_line


def test_without_a_first_solution_the_search_starts_from_built_routes(ortools, monkeypatch):
    # On a loaded machine the first-solution heuristic can miss a short time limit.
    from ortools.constraint_solver import pywrapcp

    p = make("taxi", n=2, m=3, capacity="1,2", weight="2,1,1")
    state = ev.start_states(p, 1, 9)
    inst, _ = pl.observe_instance(p, state, 0)
    built = pl._initial_routes(inst)
    assert 0 in built[1] and 0 not in built[0]  # fare 0 only fits cab 1
    for route in built:  # each pickup directly followed by its delivery
        assert all(route[i + 1] == route[i] + 3 for i in range(0, len(route), 2))
    monkeypatch.setattr(pywrapcp.RoutingModel, "SolveWithParameters", lambda *a: None)
    plan = pl.solve(inst, 0.05)
    assert plan.fallback
    assert sorted(j for r in plan.routes for j in r) == [0, 1, 2]
    assert 0 in plan.routes[1]


def test_a_solution_limit_gives_the_same_plan_however_loaded_the_machine(ortools):
    p = make("vrp", n=3, m=5)
    inst, _ = pl.observe_instance(p, ev.start_states(p, 1, 11), 0)
    plans = [pl.solve(inst, 30.0, "gls", 50) for _ in range(3)]
    assert plans[0].routes == plans[1].routes == plans[2].routes
    assert all(p.solve_seconds < 30.0 for p in plans)  # the count stopped it, not the clock


def test_experiment_asking_for_the_planner_without_ortools_is_one_line(monkeypatch, tmp_path):
    from gpp import experiments

    for name in ("ortools", "ortools.constraint_solver", "ortools.constraint_solver.pywrapcp"):
        monkeypatch.setitem(sys.modules, name, None)
    path = tmp_path / "exp.toml"
    path.write_text(EXPERIMENT.replace("[test]", "[test]\nplanner = true"))
    with pytest.raises(ParamError, match=r"'planner' = true .*pip install '\.\[ortools\]'"):
        experiments.run_experiment(path, out_dir=tmp_path, progress=None)
    assert not (tmp_path / "tiny_planner").exists()  # refused before training or writing
    # and "auto" leaves the column out, saying why
    path.write_text(EXPERIMENT)
    result = experiments.run_experiment(path, out_dir=tmp_path, progress=None)
    assert result.runs[0].baselines.planner is None
    md = (result.out_dir / "results.md").read_text()
    assert "planner (episodes)" not in md and "- planner: not applicable" in md
