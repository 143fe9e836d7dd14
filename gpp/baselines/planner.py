"""A routing planner baseline: what a user would run instead of a learned policy.

OR-Tools' vehicle routing solver (an optional extra: ``pip install ".[ortools]"``) plans,
for one episode at a time, open routes from every agent's current position over the open
tasks that minimise the makespan (the latest route end, in the problem's travel time),
then the total travel time:

- one node per task and, per agent, a start node at its position and an end node that
  every node reaches at cost 0 (open routes: nobody returns to a depot);
- integer arcs: travel time in units of 1/10,000 of the time to cross one world width at
  the agent's current speed (the solver works in integers);
- a time dimension whose global span cost (coefficient 1000) makes the makespan dominate
  the total travel time, which is the arc cost;
- PATH_CHEAPEST_ARC for a first solution, then GUIDED_LOCAL_SEARCH (or TABU_SEARCH)
  until a time limit, optionally also a solution count. Neither has an optimality proof
  and both run to their limit, so the time limit is the planner's decision latency
  whenever it plans. If no first solution is found in time, the search starts from
  simple feasible routes instead (counted as a fallback).

Distances are those of the problem's cost matrix: L1 for grid and taxi agents, Euclidean
otherwise (gpp/problems/vrp.py ``_distance``). The planner does not model the done radius,
whole-step option ends, wind, action failures or turning: it plans the continuous
straight-line problem, and its plan is then run in the simulator like any policy.

Executing a plan (SMDP view): at each decision every agent is allocated to the first task
of its route that is still open, so a task someone passed on the way is skipped (as in the
exhaustive plan search of gpp/baselines/optimal.py). Static deterministic instances are
planned once and followed; anything that can differ from the plan (wandering tasks, wind,
p_fail > 0, taxi destinations revealed at pickup) is re-planned at every decision from what
the policy can observe (rolling horizon): the agents' positions, the open tasks' current
positions, and for taxi the pickups, the destination estimates of waiting fares and the
true destinations of carried ones.

Taxi: every waiting fare is a pickup-and-delivery pair (pickup P_j, delivery at the
estimate E_j, the only destination a waiting fare shows), on one vehicle, pickup first; a
load dimension of capacity 1 keeps one fare per cab at a time (C2) and fares heavier than a
cab's capacity are barred from it. A carrier's route starts at its fare's true destination
at the time it will get there (C3: it is locked until delivery).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from gpp.params import ParamError, build, param, parse_assignments

EXTRA = "ortools"
ARC_UNITS = 10_000  # integer arc units per world-width crossing time
SPAN_COEFFICIENT = 1000  # global span cost: makespan dominates total travel time
DEFAULT_TIME_LIMIT = 1.0  # seconds of guided local search per plan
# The metaheuristics offered: guided local search, the one OR-Tools' routing examples use;
# tabu search because on small instances it found optima where guided local search
# stalled, though it did worse at 4 agents x 6 tasks (docs/results/planner.md).
SEARCHES = {"gls": "GUIDED_LOCAL_SEARCH", "tabu": "TABU_SEARCH"}


class MissingExtra(ParamError):
    """An optional dependency is not installed (one line naming the extra)."""


def require_ortools():
    """The OR-Tools routing modules, or MissingExtra naming the extra to install."""
    try:
        from ortools.constraint_solver import pywrapcp, routing_enums_pb2
    except ImportError:
        raise MissingExtra(
            f"the planner baseline needs OR-Tools, an optional extra: pip install "
            f"'gpp-fleet[{EXTRA}]' (in a checkout: pip install '.[{EXTRA}]')"
        ) from None
    return pywrapcp, routing_enums_pb2


def available() -> bool:
    try:
        require_ortools()
    except MissingExtra:
        return False
    return True


# -- one routing instance ----------------------------------------------------------------------
@dataclass
class Instance:
    """One episode's routing problem, in metres and seconds.

    starts (n, 2)      where each agent's free route begins
    ready (n,)         seconds until it is there (a taxi carrier first delivers its fare)
    tasks (k, 2)       waypoints, or pickups when ``deliveries`` is given
    deliveries (k, 2)  delivery points of pickup-and-delivery pairs, or None
    allowed (n, k)     agent i may serve task j (None: all)
    speed (n,)         current speed of each agent (m/s)
    l1                 L1 distances (grid and taxi agents) instead of Euclidean
    width              world size w (m), for the integer time unit
    """

    starts: np.ndarray
    tasks: np.ndarray
    speed: np.ndarray
    width: float
    l1: bool = False
    ready: np.ndarray | None = None
    deliveries: np.ndarray | None = None
    allowed: np.ndarray | None = None

    def distances(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        delta = b[None, :, :] - a[:, None, :]
        if self.l1:
            return np.abs(delta).sum(-1)
        return np.sqrt((delta * delta).sum(-1))


@dataclass
class Plan:
    """Routes (task indices of the instance, in visiting order; pickups for pickup and
    delivery) and what the solver expects of them."""

    routes: list[list[int]]
    makespan: float  # planned latest route end (s), continuous straight-line model
    travel: float  # planned total travel time (s)
    solve_seconds: float
    fallback: bool = False  # the search started from built routes (no first solution)


def solve(
    instance: Instance,
    time_limit: float = DEFAULT_TIME_LIMIT,
    search: str = "gls",
    solutions: int = 0,
) -> Plan:
    """Min-makespan open routes for ``instance`` by OR-Tools within ``time_limit`` s (and,
    if ``solutions`` > 0, after that many solutions: a limit that, unlike the clock, does
    not depend on how much CPU the search gets)."""
    pywrapcp, enums = require_ortools()
    t0 = time.perf_counter()
    n, k = len(instance.starts), len(instance.tasks)
    pd = instance.deliveries is not None
    points = [instance.tasks] + ([instance.deliveries] if pd else [])
    points += [instance.starts, instance.starts]  # end nodes: position irrelevant (cost 0)
    pos = np.concatenate(points, axis=0)
    n_nodes = len(pos)
    first_start = k * (2 if pd else 1)
    first_end = first_start + n
    speed = np.asarray(instance.speed, np.float64)
    ready = np.zeros(n) if instance.ready is None else np.asarray(instance.ready, np.float64)
    unit = instance.width / float(np.max(speed)) / ARC_UNITS  # seconds per arc unit
    dist = instance.distances(pos, pos)
    arcs = []
    for i in range(n):
        a = np.rint(dist / speed[i] / unit).astype(np.int64)
        a[:, first_end:] = 0  # open routes: reaching the end node is free
        a[first_end:, :] = 0
        arcs.append(a.tolist())

    manager = pywrapcp.RoutingIndexManager(
        n_nodes,
        n,
        list(range(first_start, first_start + n)),
        list(range(first_end, first_end + n)),
    )
    routing = pywrapcp.RoutingModel(manager)
    node = manager.IndexToNode

    def transit(i):
        rows = arcs[i]
        return lambda a, b: rows[node(a)][node(b)]

    if np.all(speed == speed[0]):
        # One callback for all: the solver groups identical vehicles into one class, which
        # its local search needs to move tasks freely between routes.
        callbacks = [routing.RegisterTransitCallback(transit(0))] * n
        routing.SetArcCostEvaluatorOfAllVehicles(callbacks[0])
    else:
        callbacks = [routing.RegisterTransitCallback(transit(i)) for i in range(n)]
        for i, cb in enumerate(callbacks):
            routing.SetArcCostEvaluatorOfVehicle(cb, i)
    longest = max(max(map(max, a)) for a in arcs)
    horizon = int(longest * (n_nodes + 1) + np.rint(ready.max() / unit)) + 1
    routing.AddDimensionWithVehicleTransits(callbacks, 0, horizon, False, "time")
    clock = routing.GetDimensionOrDie("time")
    clock.SetGlobalSpanCostCoefficient(SPAN_COEFFICIENT)
    solver = routing.solver()
    for i in range(n):
        r = int(np.rint(ready[i] / unit))
        clock.CumulVar(routing.Start(i)).SetRange(r, r)
    if pd:
        for j in range(k):
            p, d = manager.NodeToIndex(j), manager.NodeToIndex(k + j)
            routing.AddPickupAndDelivery(p, d)
            solver.Add(routing.VehicleVar(p) == routing.VehicleVar(d))
            solver.Add(clock.CumulVar(p) <= clock.CumulVar(d))
        demand = [0] * n_nodes
        demand[:k] = [1] * k
        demand[k : 2 * k] = [-1] * k
        load = routing.RegisterUnaryTransitCallback(lambda a: demand[node(a)])
        routing.AddDimensionWithVehicleCapacity(load, 0, [1] * n, True, "load")
    if instance.allowed is not None:
        for j in range(k):
            barred = [i for i in range(n) if not instance.allowed[i, j]]
            if barred:
                routing.VehicleVar(manager.NodeToIndex(j)).RemoveValues(barred)

    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = enums.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    params.local_search_metaheuristic = getattr(enums.LocalSearchMetaheuristic, SEARCHES[search])
    params.time_limit.FromMilliseconds(max(1, int(round(time_limit * 1000))))
    if solutions:
        params.solution_limit = int(solutions)
    solution = routing.SolveWithParameters(params)
    fallback = solution is None
    if fallback:
        # No first solution within the limit (seen on a loaded machine with pickup and
        # delivery pairs): search again from routes built here, which always exist.
        start = routing.ReadAssignmentFromRoutes(
            [[manager.NodeToIndex(v) for v in r] for r in _initial_routes(instance)], True
        )
        solution = routing.SolveFromAssignmentWithParameters(start, params) or start
    if solution is None:
        raise RuntimeError(f"OR-Tools rejected feasible routes (status {routing.status()})")
    routes, ends, travel = [], [], 0.0
    for i in range(n):
        idx, route = routing.Start(i), []
        while not routing.IsEnd(idx):
            nxt = solution.Value(routing.NextVar(idx))
            travel += arcs[i][node(idx)][node(nxt)] * unit
            idx = nxt
            if not routing.IsEnd(idx) and node(idx) < k:
                route.append(node(idx))
        routes.append(route)
        ends.append(solution.Value(clock.CumulVar(idx)) * unit)
    return Plan(routes, float(max(ends)), travel, time.perf_counter() - t0, fallback)


def _initial_routes(instance: Instance) -> list[list[int]]:
    """Feasible routes (node ids of ``solve``): each task in turn to the allowed agent
    with the fewest so far, a pickup followed at once by its delivery."""
    n, k = len(instance.starts), len(instance.tasks)
    allowed = np.ones((n, k), bool) if instance.allowed is None else instance.allowed
    routes: list[list[int]] = [[] for _ in range(n)]
    for j in range(k):
        i = min(np.flatnonzero(allowed[:, j]), key=lambda a: len(routes[a]))
        routes[i] += [j, k + j] if instance.deliveries is not None else [j]
    return routes


# -- the problems' observable state as instances -------------------------------------------------
def _speed_row(problem, state, b: int) -> np.ndarray:
    speed = problem._speed(state)
    if isinstance(speed, np.ndarray):
        return np.asarray(speed[b], np.float64).reshape(-1)
    return np.full(problem.n_agents, float(speed))


def is_static(problem) -> bool:
    """Whether one plan stays valid for the whole episode (nothing can differ from it)."""
    p = problem.params
    return (
        problem.name == "vrp"
        and p.task == "static"
        and p.env == "static"
        and p.p_fail == 0.0
        and p.agent != "uav"  # turning aircraft do not fly the planned straight legs
    )


def observe_instance(problem, state, b: int) -> tuple[Instance, np.ndarray]:
    """Row ``b`` of ``state`` as a routing instance, and the problem task index of each
    instance task. Uses only what a policy sees: positions, open tasks, and for taxi the
    destination estimates of waiting fares and the destinations of carried ones."""
    p = problem.params
    l1 = p.agent in ("grid", "taxi")
    speed = _speed_row(problem, state, b)
    pos = state["pos"][b]
    if problem.name == "vrp":
        open_ = np.flatnonzero(~state["done"][b])
        inst = Instance(pos.copy(), state["task"][b, open_].copy(), speed, p.w, l1)
        return inst, open_
    if problem.name == "taxi":
        from gpp.problems.taxi import CARRIED, WAITING

        status = state["status"][b]
        waiting = np.flatnonzero(status == WAITING)
        starts, ready = pos.copy(), np.zeros(problem.n_agents)
        for j in np.flatnonzero(status == CARRIED):
            i = int(state["carrier"][b, j])
            dest = state["dest"][b, j]
            delta = dest - pos[i]
            d = np.abs(delta).sum() if l1 else float(np.hypot(*delta))
            starts[i], ready[i] = dest, d / speed[i]
        allowed = problem._can_carry[:, waiting]
        inst = Instance(
            starts,
            state["task"][b, waiting].copy(),
            speed,
            p.w,
            l1,
            ready=ready,
            deliveries=state["est"][b, waiting].copy(),
            allowed=allowed,
        )
        return inst, waiting
    raise ParamError(f"the planner baseline is implemented for vrp and taxi, not {problem.name}")


def check_problem(problem) -> None:
    if problem.name not in ("vrp", "taxi"):
        raise ParamError(
            f"the planner baseline is implemented for vrp and taxi, not {problem.name}"
        )
    if not problem.smdp:
        raise ParamError("the planner baseline allocates agents to tasks: needs view=smdp")


@dataclass(frozen=True)
class PlannerSpec:
    """Settings of the planner baseline (``gpp policy-test --planner name=value,...``)."""

    time: float = param(
        DEFAULT_TIME_LIMIT,
        "seconds of local search per plan: the decision latency whenever it plans",
        lo=0.0,
        hi=3600.0,
        lo_open=True,
    )
    episodes: int = param(
        0,
        "test episodes for the planner (the first N of the test's; 0 = all of them)",
        lo=0,
        hi=10**6,
        integer=True,
    )
    search: str = param(
        "gls", "metaheuristic: gls (guided local search) or tabu", choices=tuple(SEARCHES)
    )
    solutions: int = param(
        0,
        "also stop a plan after this many solutions (0 = time limit only); unlike the "
        "clock it gives the same plans however loaded the machine is",
        lo=0,
        hi=10**9,
        integer=True,
    )
    replan: str = param(
        "auto",
        "auto: plan once on static instances, at every decision otherwise; always; never",
        choices=("auto", "always", "never"),
    )


def parse_spec(text: str | None) -> PlannerSpec:
    """``time=0.5,episodes=30`` -> PlannerSpec (one-line ParamError on bad input)."""
    items = [t for t in (text or "").replace(" ", "").split(",") if t]
    try:
        return build(PlannerSpec, parse_assignments(items))
    except ParamError as e:
        raise ParamError(f"planner settings: {e}") from None


# -- the plan as a policy ------------------------------------------------------------------------
@dataclass
class _Held:
    routes: list[list[int]]  # problem task indices
    t: int  # primitive step of the last decision made with it: a new episode in the same
    # row starts again at t = 0, and every decision takes at least one step


class PlannerPolicy:
    """OR-Tools routes executed as options (see the module docstring).

    ``spec.replan`` auto plans once on static instances and at every decision otherwise.
    ``decision_seconds`` holds the wall time of every decision
    of every episode (a plan when one was made, else the look-up); ``replans`` counts the
    plans made.
    """

    def __init__(self, spec: PlannerSpec | None = None):
        require_ortools()
        self.spec = spec or PlannerSpec()
        self.decision_seconds: list[float] = []
        self.plan_seconds: list[float] = []
        self.replans = 0
        self.fallbacks = 0  # plans searched from built routes (no first solution in time)
        self.decisions = 0
        self._held: dict[int, _Held] = {}

    def describe(self) -> str:
        return (
            f"OR-Tools routing: min makespan then total travel time, open routes from each "
            f"agent's position, {SEARCHES[self.spec.search].lower().replace('_', ' ')} "
            f"{self.spec.time:g} s per plan, "
            + {
                "auto": "planned once if static, else at every decision",
                "always": "re-planned at every decision",
                "never": "planned once per episode",
            }[self.spec.replan]
        )

    def _plan(self, problem, state, b: int) -> _Held:
        inst, ids = observe_instance(problem, state, b)
        if len(ids) == 0:
            return _Held([[] for _ in range(problem.n_agents)], int(state["t"][b]))
        plan = solve(inst, self.spec.time, self.spec.search, self.spec.solutions)
        self.replans += 1
        self.fallbacks += plan.fallback
        self.plan_seconds.append(plan.solve_seconds)
        return _Held([[int(ids[j]) for j in r] for r in plan.routes], int(state["t"][b]))

    def __call__(self, problem, state, s) -> np.ndarray:
        check_problem(problem)
        mode = self.spec.replan
        replan = mode == "always" or (mode == "auto" and not is_static(problem))
        b_all = len(state)
        alloc = np.zeros((b_all, problem.n_agents), np.int64)
        free = problem.free_task_mask(state)
        for b in np.flatnonzero(~problem.done(state)):
            t0 = time.perf_counter()
            held = self._held.get(int(b))
            if replan or held is None or state["t"][b] <= held.t:
                held = self._held[int(b)] = self._plan(problem, state, int(b))
            held.t = int(state["t"][b])
            for i, route in enumerate(held.routes):
                nxt = [j for j in route if free[b, j]]
                alloc[b, i] = nxt[0] + 1 if nxt else 0
            self.decision_seconds.append(time.perf_counter() - t0)
            self.decisions += 1
        return problem.options.encode(alloc)
