"""Agent-centric, factored decisions for vrp: one free agent at a time picks its own task.

The thesis's SMDP view decides a joint option over (m + 1)^n allocations from a state of
c^(n m) cost levels, which cannot be stored past a few agents and tasks. Here a decision
epoch (the moment an option ends) is cut into sequential single-agent decisions, in a
fixed order (the lowest-index free agent first): each sees a canonical view of the cost
matrix from its own seat and picks one of K candidate tasks; a choice takes no time
(duration 0) and the next free agent decides knowing it. When no free agent is left to
decide, the joint allocation so formed runs as one option of the wrapped vrp (its own
``decide``), so simulation, continuous-time option ends and rewards are the vrp's.

Joint constraints are kept by construction: candidates are open tasks nobody is
allocated to, so no decision can make a dual allocation, and an agent idles only when
the greedy heuristic would leave it idle too.

The canonical view. Candidate 0 is the task the greedy heuristic (nearest pair first)
would give the agent now, or "idle" when it would give it none; candidates 1..K-1 are
the agent's other unclaimed open tasks, nearest first. For each candidate the view holds
three small levels - how far it is (candidate 0 against the world's span, the others
against candidate 0), the agent's rank among all agents by estimated arrival time
(a busy agent arrives after finishing its own task), and how isolated the task is (its
nearest other open task) - plus the number of unclaimed open tasks and of free agents
still to decide (both capped). Nothing in it names an agent or a task, so states that
differ by a permutation of agents or tasks share one entry, and all agents share one
table (they are homogeneous). An action is a candidate slot; ``candidates`` maps it back
to the real task (the round trip is tested).

``features`` picks the levels (``FEATURES``). ``coarse`` is the view above. ``margin``
replaces the rank by how much later the best other agent arrives. ``fine`` also has finer
distances. ``bottleneck`` adds, per slot, the latest arrival at the other open tasks if
the others take them. ``order`` bins instead the makespan of a greedy list schedule that
starts with the candidate, so it sees the tasks an agent serves after it. The finer views
hold 1.5M to 87.6M states: all but ``margin`` need the sparse table
(docs/results/table_alone.md measures them).

With ``interrupt`` on, every option end frees every agent, so busy agents may switch
(interruptible options); candidates stay unclaimed, so this never dual-allocates either.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from gpp import kernels
from gpp.params import ParamError, param
from gpp.problems.base import Batch, Decision, Problem
from gpp.problems.vrp import Vrp, VrpParams

IDLE, MISSING = -1, -2
RANK_LEVELS = 3
# Slot codes: 0 missing, 1 idle, then one per (cost, rank or margin, isolation[, bottleneck])
# level tuple (``Features.slot_values``).
OPEN_CAP, OTHERS_CAP = 4, 3
# Bin edges. Candidate 0's travel time as a share of the world's span; the others' as a
# multiple of candidate 0's; isolation as the nearest other open task's distance over the
# candidate's own travel time. Quarters and doublings keep every bin populated from 2x3
# (tasks far apart) to 10x30 (tasks close together).
FIRST_EDGES = np.array([1 / 8, 1 / 4, 1 / 2])
RATIO_EDGES = np.array([1.25, 1.6, 2.5])
ISO_EDGES = np.array([0.5, 1.0])


@dataclass(frozen=True)
class Features:
    """The levels of one canonical view (``features=`` of vrp-agent).

    ``margin_edges`` None: the second level is the agent's arrival rank (how many agents
    arrive before it, capped); otherwise it is the margin, the best other agent's arrival
    over this agent's own, binned at these edges, which also says by how much another
    agent would be slower to take the task.
    """

    first_edges: np.ndarray
    ratio_edges: np.ndarray
    iso_edges: np.ndarray
    margin_edges: np.ndarray | None
    open_cap: int
    others_cap: int
    # The bottleneck: the latest of the other open tasks if the others take them (each
    # by its earliest other agent) and this agent takes the candidate. Candidate 0's as a
    # multiple of its own travel time, the others' estimated makespan max(own, bottleneck)
    # as a multiple of candidate 0's. None: not in the view.
    bottleneck_edges: tuple[np.ndarray, np.ndarray] | None = None
    # Order-aware makespan instead of the bottleneck: with ``order`` the same two edge
    # arrays bin the makespan of a greedy list schedule that starts with this agent at
    # the candidate (``AgentView._schedule``). The bottleneck lets one other agent serve
    # every other task at once; when agents serve tasks in a row (2x4) that is blind to
    # which candidate leaves the better tour behind it.
    order: bool = False

    @property
    def cost_levels(self) -> int:
        return max(len(self.first_edges), len(self.ratio_edges)) + 1

    @property
    def second_levels(self) -> int:
        return RANK_LEVELS if self.margin_edges is None else len(self.margin_edges) + 1

    @property
    def iso_levels(self) -> int:
        return len(self.iso_edges) + 1

    @property
    def bottleneck_levels(self) -> int:
        e = self.bottleneck_edges
        return 1 if e is None else max(len(e[0]), len(e[1])) + 1

    @property
    def slot_values(self) -> int:
        return 2 + self.cost_levels * self.second_levels * self.iso_levels * self.bottleneck_levels


# The coarse view's levels with the rank replaced by the margin (4 levels): 1,500,000
# states. The bottleneck and order views below add one level to it.
MARGIN = Features(
    FIRST_EDGES, RATIO_EDGES, ISO_EDGES, np.array([0.8, 1.0, 1.25]), OPEN_CAP, OTHERS_CAP
)

FEATURES = {
    # The original view: 658,464 states x 3 slots.
    "coarse": Features(FIRST_EDGES, RATIO_EDGES, ISO_EDGES, None, OPEN_CAP, OTHERS_CAP),
    "margin": MARGIN,
    # Finer distances (eighths of the span, ratios to 2.5 in six steps), the margin in six
    # levels and up to six unclaimed tasks: 37,748,736 states (sparse table only).
    "fine": Features(
        np.array([1 / 16, 1 / 8, 3 / 16, 1 / 4, 3 / 8, 1 / 2]),
        np.array([1.1, 1.25, 1.6, 2.0, 2.5]),
        ISO_EDGES,
        np.array([0.5, 0.8, 1.0, 1.25, 2.0]),
        6,
        OTHERS_CAP,
    ),
    # The margin view plus the bottleneck in four levels: 87,616,608 states (sparse only).
    "bottleneck": dataclasses.replace(
        MARGIN, bottleneck_edges=(np.array([0.5, 1.0, 2.0]), np.array([0.95, 1.0, 1.05]))
    ),
    # The margin view plus the list-schedule makespan in four levels: 87,616,608 states
    # (sparse only). Slot 0's makespan is at least its own travel time (exactly it in a
    # third of the states at 2x4 and 3x3, when the others finish first), so its edges
    # start just above 1; the others' ratios spread from 0.85 to 1.8 (10-90%) at 2x4
    # under random choices, and 1.0 splits "shorter than greedy's" from the rest.
    "order": dataclasses.replace(
        MARGIN,
        bottleneck_edges=(np.array([1.01, 2.0, 4.0]), np.array([0.92, 1.0, 1.2])),
        order=True,
    ),
}


@dataclass(frozen=True)
class AgentVrpParams(VrpParams):
    """vrp parameters with the agent-centric view; sizes up to 32 agents x 128 tasks.

    The joint view's state parameters (c, cost_scale, task_costs) do not apply: the view
    has its own fixed levels, so table size does not depend on n, m or c.
    """

    n: int = param(2, "number of agents", lo=1, hi=32, integer=True)
    m: int = param(3, "number of tasks (waypoints)", lo=1, hi=128, integer=True)
    view: str = param("agent", "decisions: one free agent at a time (agent)", choices=("agent",))
    k: int = param(3, "candidate tasks per decision (action slots)", lo=1, hi=6, integer=True)
    interrupt: bool = param(
        False, "every option end frees every agent (interruptible options)", choices=(True, False)
    )
    features: str = param(
        "coarse",
        "levels of the canonical view (coarse, margin, fine, bottleneck, order)",
        choices=tuple(FEATURES),
    )
    r_nloiter: float = param(
        0.0, "R_nloiter: per step with an avoidable idle agent", lo=-1e6, hi=1e6
    )
    r_ndualalloc: float = param(
        0.0, "R_ndualalloc: per step with a dual allocation", lo=-1e6, hi=1e6
    )

    def check(self) -> None:
        if (self.m + 1) ** self.n >= 2**62:
            raise ParamError(
                f"{self.n} agents x {self.m} tasks: the joint allocation the options run "
                f"((m+1)^n = {(self.m + 1) ** self.n:.3g}) does not fit in int64: lower n or m"
            )
        self.check_geometry()


def _base_params(p: AgentVrpParams) -> VrpParams:
    """The wrapped vrp's parameters: its SMDP view with joint options.

    c = 1 keeps the wrapped problem's own abstract-state index (never read here) down to
    the joint allocations, so sizes whose joint cost state overflows int64 still build.
    """
    names = {f.name for f in dataclasses.fields(VrpParams)}
    values = {k: v for k, v in dataclasses.asdict(p).items() if k in names}
    values.update(view="smdp", c=1, cost_scale="absolute", task_costs=False)
    return VrpParams(**values)


class AgentView(Problem):
    """vrp with agent-centric factored decisions (see module docstring)."""

    name = "vrp-agent"
    smdp = True
    length_unit = Vrp.length_unit  # its lengths and distances are the base vrp's

    def __init__(self, params: AgentVrpParams):
        self.params = p = params
        self.base = Vrp(_base_params(p))
        self.n_agents, self.n_tasks = p.n, p.m
        self.K = p.k
        self.n_actions = self.K
        self.t_max = p.t_max
        self.f = f = FEATURES[p.features]
        self.slot_place = f.slot_values ** np.arange(self.K - 1, -1, -1, dtype=np.int64)
        self.n_slots = f.slot_values**self.K
        self.n_states = self.n_slots * f.open_cap * f.others_cap
        self.span = self.base.cost_reference()
        # The kernels take every edge array, used or not (numba compiles one signature).
        none = np.zeros(0)
        self._margin_edges = none if f.margin_edges is None else f.margin_edges
        self._span_edges = none, none
        if f.bottleneck_edges is not None:
            self._span_edges = tuple(np.asarray(e, np.float64) for e in f.bottleneck_edges)

    # -- episodes ----------------------------------------------------------------------------
    def reset(self, rng, batch):
        state = self.base.reset(rng, batch)
        state["decided"] = np.zeros((batch, self.n_agents), bool)
        return state

    def done(self, state):
        return self.base.done(state)

    def episode_metrics(self, state):
        return self.base.episode_metrics(state)

    # -- who decides, and between what -------------------------------------------------------
    def _claimed(self, state: Batch) -> np.ndarray:
        """Open tasks somebody is allocated to (B, m)."""
        alloc = state["alloc"]
        on = alloc[:, :, None] == np.arange(1, self.n_tasks + 1)[None, None, :]
        return on.any(axis=1) & ~state["done"]

    def unclaimed(self, state: Batch) -> np.ndarray:
        """Open tasks nobody is allocated to (B, m): what a free agent may still pick."""
        return ~state["done"] & ~self._claimed(state)

    def decider(self, state: Batch) -> np.ndarray:
        """The agent that decides next in every episode, -1 when none can (B,)."""
        # Where every task is done none is unclaimed, so the goal needs no test of its own.
        return kernels.agent_decider(state["alloc"], state["decided"], state["done"])

    def candidates(
        self, state: Batch, agent: np.ndarray, cost: np.ndarray | None = None
    ) -> np.ndarray:
        """Real task of each action slot for ``agent`` (B, K): j, IDLE or MISSING.

        ``cost`` is the cost matrix of ``state`` when the caller has it already.
        """
        cost, greedy = self._costs(state, cost)
        return kernels.agent_candidates(
            cost, greedy, state["alloc"], state["done"], self._agents(agent, len(state)), self.K
        )

    def agent_view(self, state: Batch, agent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(canonical state id (B,), candidates (B, K)) of ``agent`` deciding now.

        Per candidate (see the module docstring): its travel-time level, the agent's arrival
        rank or margin among all agents (a busy agent arrives after finishing its own
        task), its isolation (the nearest other open task), and for the makespan views the
        bottleneck or list-schedule level; one compiled pass over the batch
        (``gpp.kernels.agent_views``; tests/agent_view_plain.py is the numpy formulation
        it reproduces).
        """
        f = self.f
        cost, greedy = self._costs(state)
        return kernels.agent_views(
            cost, self._hops(state), greedy, state["alloc"], state["decided"], state["done"],
            self._agents(agent, len(state)), self.K, float(self.span), f.first_edges,
            f.ratio_edges, f.iso_edges, self._margin_edges, f.margin_edges is not None,
            0 if f.bottleneck_edges is None else (2 if f.order else 1), *self._span_edges,
            f.open_cap, f.others_cap, self.slot_place,
        )  # fmt: skip

    def schedule_makespan(self, state, ag, cand, mine) -> np.ndarray:
        """Makespan (B, K) of a greedy list schedule that starts with ``ag`` at ``cand``.

        The agent takes the candidate; then the open tasks left go out one at a time to
        the agent that would finish one first (earliest completion, the greedy rule in
        time), each agent carrying on from the task it last reached. So the estimate
        sees the second and third tasks an agent serves in a row, which the bottleneck
        cue does not. It is a fixed function of the cost matrix (at most m - 1 rounds of
        an argmin), not a simulation, so it stays one look-up per decision. ``mine`` is
        the agent's travel time to each candidate. An idle (or empty) slot schedules the
        agent from where it stands, free now and taking nothing first.
        """
        cost, _ = self._costs(state, need_greedy=False)
        return kernels.schedule_rows(
            cost, self._hops(state), state["alloc"], state["done"],
            self._agents(ag, len(state)), np.ascontiguousarray(cand, np.int64),
            np.ascontiguousarray(mine, np.float64),
        )  # fmt: skip

    def _costs(self, state, cost=None, need_greedy=True):
        """The cost matrix (B, n, m) as the kernels take it, and the greedy allocation."""
        if cost is None:
            cost = self.base.cost_matrix(state)
        cost = np.ascontiguousarray(cost, np.float64)
        if not need_greedy:
            return cost, None
        return cost, self.base.greedy_allocation(state, cost)

    def _hops(self, state) -> np.ndarray:
        return np.ascontiguousarray(self.times_from(state, state["task"]), np.float64)

    @staticmethod
    def _agents(agent, B) -> np.ndarray:
        agent = np.ascontiguousarray(agent, np.int64)
        if agent.shape != (B,):
            agent = np.ascontiguousarray(np.broadcast_to(agent, (B,)))
        return agent

    def times_from(self, state: Batch, points: np.ndarray) -> np.ndarray:
        """Travel time from each of ``points`` (B, P, 2) to every task (B, P, m).

        Asked of the vrp's own cost matrix, as if agents stood at the points, so the
        metric and speed are the simulator's.
        """
        probe = Batch({k: v for k, v in state.arrays.items() if k not in ("pos", "heading")})
        probe["pos"] = points
        probe["heading"] = np.zeros(points.shape[:2])
        return self.base.cost_matrix(probe)

    def cost_matrix(self, state):
        """The joint agent-task cost matrix of the plane world (what a viewer draws as J)."""
        return self.base.cost_matrix(state)

    def observe(self, state):
        return self.agent_view(state, self.decider(state))[0]

    def slot_codes(self, s) -> tuple[np.ndarray, np.ndarray]:
        """A state id read back: each slot's code (B, K) (0 missing, 1 idle, then its
        level tuple) and the open-task and free-agent levels as one number (B,)."""
        s = np.asarray(s, dtype=np.int64)
        f = self.f
        low = f.open_cap * f.others_cap
        return (s // low)[:, None] // self.slot_place % f.slot_values, s % low

    def valid_actions(self, s):
        """Slots that hold a candidate (idle or a task); slot 0 always does."""
        ok = self.slot_codes(s)[0] > 0
        ok[:, 0] = True
        return ok

    def greedy(self, state):
        # Candidate 0 is the greedy heuristic's own choice for the deciding agent.
        return np.zeros(len(state), np.int64)

    # -- one decision --------------------------------------------------------------------------
    def decide(self, state, action, rng, gamma=1.0, budget=None):
        action = np.asarray(action, dtype=np.int64)
        B = len(state)
        if action.shape != (B,):
            raise ValueError(f"expected {B} actions, got shape {action.shape}")
        if np.any((action < 0) | (action >= self.n_actions)):
            raise ValueError(f"action outside [0, {self.n_actions})")
        if budget is None:
            budget = np.maximum(self.t_max - state["t"], 0)
        left = np.asarray(budget).copy()
        live = ~self.done(state) & (left > 0)
        b = np.arange(B)
        agent = self.decider(state)
        cand = self.candidates(state, agent)
        pick = cand[b, action]
        pick = np.where(pick == MISSING, cand[:, 0], pick)  # an empty slot means slot 0
        go = live & (agent >= 0)
        rows, ag = b[go], agent[go]
        state["alloc"][rows, ag] = np.where(pick[go] >= 0, pick[go] + 1, 0)
        state["decided"][rows, ag] = True

        reward = np.zeros(B)
        k = np.zeros(B, dtype=np.asarray(budget).dtype)
        disc = np.ones(B)
        goal = np.zeros(B, bool)
        run = live & (self.decider(state) < 0)
        while run.any():
            # Nobody left to decide: the joint allocation runs as one vrp option.
            joint = self.base.options.encode(state["alloc"])
            dec = self.base.decide(state, joint, rng, gamma, np.where(run, left, 0))
            reward += np.where(run, disc * dec.reward, 0.0)
            disc = np.where(run, disc * np.power(gamma, dec.duration), disc)
            k = k + np.where(run, dec.duration, 0)
            left = left - np.where(run, dec.duration, 0)
            goal |= run & dec.terminated
            state["decided"][run] = False
            if self.params.interrupt:
                state["alloc"][run] = 0
            run &= ~self.done(state) & (left > 0) & (self.decider(state) < 0)
        truncated = live & ~goal & ((left <= 0) | (state["t"] >= self.t_max))
        return Decision(reward, k, goal, truncated)

    def policy_test(self, q, start: Batch, seed: int, counts=None):
        """The policy test's rows on ``start`` and the reference their gaps are taken to.

        learned (the table alone, one look-up per decision), learned_factored (the
        additive model fitted to the table, ``gpp.learning.factored``: it answers states the
        table never stored; its fit weighs each entry by ``counts``, and each by 1 without
        them), learned_lookahead (the
        rollout policy over {table, greedy}: the policy the fleet's actors follow),
        greedy_rollout (the same lookahead over greedy alone: what it gains without any
        table, so the difference is what learning adds to it), greedy (the project's
        heuristic, never interrupting a busy agent), with
        ``interrupt`` also greedy_interrupt (the heuristic re-applied at every option
        end), and exact_upper: the achievable upper bound of the continuous-time optimum
        (``gpp.baselines.exact``: the better of two Held-Karp plans run in the simulator;
        with the done radius r > 0 the true optimum may lie below it, down to the lower
        bound the DP also gives). Gaps are to exact_upper where it runs.
        """
        from gpp import evaluation as ev
        from gpp.baselines.exact import check_size
        from gpp.learning.factored import FactoredQ
        from gpp.learning.lookahead import LookaheadPolicy

        p = self.params
        plain = self if not p.interrupt else AgentView(dataclasses.replace(p, interrupt=False))
        factored = FactoredQ.fit(self, q, counts)
        tests = [
            ev.run_policy(self, ev.table_policy(q), start, name="learned", seed=seed),
            ev.run_policy(
                self, ev.table_policy(factored), start, name="learned_factored", seed=seed
            ),
            ev.run_policy(
                self,
                LookaheadPolicy([ev.table_policy(q), ev.greedy_policy]),
                start,
                name="learned_lookahead",
                seed=seed,
            ),
            ev.run_policy(
                self,
                LookaheadPolicy([ev.greedy_policy]),
                start,
                name="greedy_rollout",
                seed=seed,
            ),
            ev.run_policy(plain, ev.greedy_policy, start, name="greedy", seed=seed),
        ]
        if p.interrupt:
            tests.append(
                ev.run_policy(self, ev.greedy_policy, start, name="greedy_interrupt", seed=seed)
            )
        try:
            check_size(p.n, p.m, len(start))
            exact = ev.exact_test(self.base, start)
        except ParamError as exc:
            print(f"(no exact optimum: {exc})")
            return tests, "greedy"
        tests.append(dataclasses.replace(exact, policy="exact_upper"))
        return tests, "exact_upper"

    def describe(self):
        return {
            "problem": self.name,
            "view": "agent",
            "states": self.n_states,
            "actions": self.n_actions,
        }


def joint_table_entries(n: int, m: int, c: int) -> int:
    """Entries of the thesis's joint-option table at the same size: S x A of the SMDP view."""
    return (m + 1) ** n * c ** (n * m) * (m + 1) ** n
