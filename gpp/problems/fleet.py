"""Shared machinery of the fleet problems (vrp, taxi): agents moving to tasks in a w x w world.

A fleet problem keeps its full state X in a Batch:

  pos (B, n, 2), heading (B, n)   agent positions (m) and headings (rad)
  alloc (B, n) int64              current allocation: 0 none, j + 1 task j
  last (B, n) int64               task the agent's last primitive move closed on (MDP view)
  dist (B, n)                     distance each agent has travelled (m)
  t (B,) float64                  time elapsed in units of dt (whole numbers when stepped)
  wind (B, 2), hour (B,)          environment: wind vector (m/s), time of day (h)
  plus the task arrays of the concrete problem (at least ``done`` (B, m) bool).

Subclasses say where each agent is heading (``targets``), what a step does to the tasks
(``update_tasks``) and what it costs (``cost_parts``); this module moves agents, runs
options until they terminate (the controller K and the simulator T of Figure 4.5) and
maps full states to abstract ones (J).

Time. With ``time="stepped"`` (the thesis) an option lasts a whole number of primitive
steps: it ends after the step in which its event happened. With ``time="continuous"``
(SMDP view only) it ends at the event itself: the closed form of ``jump_option`` where
agents fly straight, else the primitive step in which the event happens is cut at the
event, located on each agent's straight path within that step (``event_fraction``), so
the error is the within-step curvature of the path, which vanishes with dt. Durations,
``t`` and the discount gamma**k are then real, k in units of dt.

Rewards in continuous time. Per-step rewards (R_nloiter, R_ndualalloc, taxi R_t) are
rates per dt of time: over a duration tau they give r (1 - gamma**tau) / (1 - gamma)
(r tau when gamma = 1), which is the stepped sum whenever tau is whole and the exact
integral of a constant rate under continuous discounting otherwise. Lump rewards (R_goal)
are paid at the event time, discounted by gamma**tau; the stepped view pays them with the
last step (gamma**(k - 1), instead of that step's penalty), as Eq. 4.8 sums them.
"""

from __future__ import annotations

import abc

import numpy as np

from gpp import dynamics
from gpp.costs import CostParts, discretise
from gpp.kernels import allocate, greedy_match, option_steps, release
from gpp.keyed_noise import counters, noise_for
from gpp.problems.base import Batch, Decision, Problem
from gpp.rows import fold
from gpp.state_map import CostStateIndex, JointIndex

TIMES = ("continuous", "stepped")

# What option_steps writes in place (copies of the state's arrays), with their dtypes.
_STEPPED = {
    "pos": np.float64,
    "heading": np.float64,
    "task": np.float64,
    "done": np.bool_,
    "dist": np.float64,
    "t": np.float64,
    "hour": np.float64,
}
_FARES = {"status": np.int64, "carrier": np.int64, "load": np.float64}  # taxi's as well
_AGENT_CODE = {"line": 0.0, "grid": 1.0, "uav": 2.0}  # option_steps' agent models
_NO_KEY, _NO_COUNT = np.zeros(0, np.uint64), np.zeros(0, np.int64)
_SPARE = np.random.default_rng(0)  # a typed stand-in: keyed rows never draw from it


def segment_entry_fraction(
    p0: np.ndarray, p1: np.ndarray, q: np.ndarray, radius: float
) -> np.ndarray:
    """Fraction f in [0, 1] of each segment p0 -> p1 (B, n, 2) at which it first comes
    within ``radius`` of each point q (B, m, 2); inf where it never does. (B, n, m)"""
    x0, y0 = p0[..., 0:1], p0[..., 1:2]
    dx, dy = p1[..., 0:1] - x0, p1[..., 1:2] - y0
    rx = x0 - q[:, None, :, 0]
    ry = y0 - q[:, None, :, 1]
    a = dx * dx + dy * dy
    b = rx * dx + ry * dy  # half the linear coefficient
    c = rx * rx + ry * ry - radius * radius
    with np.errstate(invalid="ignore", divide="ignore"):
        f = (-b - np.sqrt(b * b - a * c)) / a
    inside = c <= 0.0
    f = np.where(inside, 0.0, f)
    ok = inside | ((a > 0.0) & (b * b - a * c >= 0.0) & (f >= 0.0) & (f <= 1.0))
    return np.where(ok, f, np.inf)


def discounted_duration(tau: np.ndarray, gamma: float) -> np.ndarray:
    """sum of gamma**s over a duration tau (dt units): (1 - gamma**tau) / (1 - gamma)."""
    tau = np.asarray(tau, dtype=np.float64)
    if gamma == 1.0:
        return tau
    return (1.0 - np.power(gamma, tau)) / (1.0 - gamma)


class FleetProblem(Problem):
    """n agents, m tasks; SMDP view (options = joint allocations) or MDP view (moves)."""

    length_unit = "world widths (makespan x speed / w; distance: all agents' / w)"

    def __init__(self, params):
        self.params = p = params
        self.n_agents, self.n_tasks = p.n, p.m
        self.smdp = p.view == "smdp"
        self.task_pairs = np.array(
            [(j, k) for j in range(p.m) for k in range(j + 1, p.m)], dtype=np.int64
        ).reshape(-1, 2)
        extra = len(self.task_pairs) if getattr(p, "task_costs", False) else 0
        self.index = CostStateIndex(p.n, p.m, p.c, extra, first=self.mdp_first_size())
        self.n_states = self.index.size
        self.options = JointIndex(p.n, p.m + 1)
        self.moves = JointIndex(p.n, 4)
        self.n_actions = self.options.size if self.smdp else self.moves.size
        self.step_length = p.v * p.dt
        self.t_max = p.t_max
        self._slack = 0.0  # metres added to the done radius when detecting events
        # Continuous time is an option-level notion; primitive moves always take dt.
        self.continuous = self.smdp and getattr(p, "time", "stepped") == "continuous"

    # -- to be provided by the concrete problem -----------------------------------------------
    @abc.abstractmethod
    def reset_tasks(self, rng: np.random.Generator, batch: int) -> dict[str, np.ndarray]:
        """Task arrays of fresh episodes (must include ``done``)."""

    @abc.abstractmethod
    def targets(self, state: Batch) -> tuple[np.ndarray, np.ndarray]:
        """Where each agent is heading under its allocation: (target (B,n,2), has (B,n))."""

    @abc.abstractmethod
    def update_tasks(
        self, state: Batch, p0: np.ndarray, p1: np.ndarray, live: np.ndarray
    ) -> np.ndarray:
        """Apply task events of agents moving p0 -> p1 in rows ``live``; return the (B, n)
        mask of agents whose allocated task finished (option termination events)."""

    @abc.abstractmethod
    def cost_parts(self, state: Batch) -> CostParts:
        """Cost components of Eq. 4.1-4.4 for every agent-task pair."""

    @abc.abstractmethod
    def cost_reference(self) -> float:
        """Largest cost the 'absolute' discretisation has to cover."""

    @abc.abstractmethod
    def step_reward(self, state: Batch, moved: np.ndarray, goal_now: np.ndarray) -> np.ndarray:
        """Intrinsic reward of one primitive step (B,), given the distance each agent moved."""

    def constraint_reward(self, state: Batch) -> np.ndarray:
        """Penalties for soft constraints broken by the current allocation (B,)."""
        return np.zeros(len(state))

    def event_fraction(
        self, state: Batch, p0: np.ndarray, p1: np.ndarray, live: np.ndarray
    ) -> np.ndarray:
        """Fraction (B, n) of each agent's path p0 -> p1 this step at which its first
        option-ending event happens (inf if none): continuous time cuts the step there."""
        return np.full(p0.shape[:2], np.inf)

    def free_task_mask(self, state: Batch) -> np.ndarray:
        """Tasks an agent may be allocated to now (B, m): open and not locked by another."""
        return ~state["done"]

    # -- episodes ----------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, batch: int) -> Batch:
        p = self.params
        if batch < 1:
            raise ValueError(f"batch must be >= 1, got {batch}")
        pos = rng.random((batch, p.n, 2)) * p.w
        heading = rng.random((batch, p.n)) * (2 * np.pi)
        wind_dir = rng.random(batch) * (2 * np.pi)
        hour = rng.random(batch) * 24.0 if p.hour < 0 else np.full(batch, float(p.hour))
        state = Batch(
            {
                "pos": pos,
                "heading": heading,
                "alloc": np.zeros((batch, p.n), np.int64),
                "last": np.zeros((batch, p.n), np.int64),
                "dist": np.zeros((batch, p.n)),
                "t": np.zeros(batch, np.float64),
                "wind": np.stack([np.cos(wind_dir), np.sin(wind_dir)], -1)
                * (p.wind if p.env == "windy" else 0.0),
                "hour": hour,
                **self.reset_tasks(rng, batch),
            }
        )
        return state

    def done(self, state: Batch) -> np.ndarray:
        return fold(np.logical_and, state["done"], 1)

    # -- J: full state -> abstract state ---------------------------------------------------------
    def cost_matrix(self, state: Batch) -> np.ndarray:
        return self.cost_parts(state).matrix()

    def levels(self, state: Batch) -> np.ndarray:
        """Discretised cost entries (B, n*m [+ task pairs]) of the abstract state."""
        p = self.params
        cost = self.cost_matrix(state)
        done = state["done"]
        if self.index.extra:
            # Task-task costs (Section 4.5: "required for optimal vehicle routing") as one
            # more row per task pair: open only while both tasks are open.
            pair_cost = self.task_pair_costs(state)  # (B, P)
            pair_open = ~(done[:, self.task_pairs[:, 0]] | done[:, self.task_pairs[:, 1]])
            big = np.concatenate([cost.reshape(len(cost), -1), pair_cost], axis=1)[:, None, :]
            open_ = np.concatenate([np.tile(~done, (1, self.n_agents)), pair_open], axis=1)
            return discretise(big, ~open_, p.c, p.cost_scale, self.cost_reference())[:, 0, :]
        return discretise(cost, done, p.c, p.cost_scale, self.cost_reference()).reshape(
            len(cost), -1
        )

    def task_pair_costs(self, state: Batch) -> np.ndarray:
        """Cost of going from task j to task k for every task pair (B, P)."""
        raise NotImplementedError(f"{self.name} has no task-task costs")

    def mdp_first_size(self) -> int | None:
        """Values of the per-agent state component in the MDP view (None: m + 1)."""
        return None

    def mdp_first(self, state: Batch) -> np.ndarray:
        """Per-agent component of the MDP-view state: the task the last move closed on."""
        return state["last"]

    def observe(self, state: Batch) -> np.ndarray:
        first = state["alloc"] if self.smdp else self.mdp_first(state)
        return self.index.encode(first, self.levels(state))

    def decode_costs(self, s: np.ndarray) -> np.ndarray:
        return self.index.decode(s)[1].astype(np.float64)

    def valid_actions(self, s: np.ndarray) -> np.ndarray:
        """Options worth choosing in abstract states ``s`` (len(s), n_actions), bool.

        An option that allocates an agent to a done task, or leaves every agent idle while
        tasks are open, changes nothing: acting on it can livelock a learned policy in an
        aliased state. All primitive moves (MDP view) are valid.
        """
        s = np.asarray(s, dtype=np.int64)
        if not self.smdp:
            return np.ones((len(s), self.n_actions), bool)
        levels = self.index.decode(s)[1]
        open_ = (levels > 0).any(axis=1)  # (B, m)
        alloc = self.options.decode(np.arange(self.n_actions))  # (A, n)
        pad = np.concatenate([np.ones((len(s), 1), bool), open_], axis=1)  # 0 = none: ok
        ok = pad[:, alloc].all(axis=2)  # (B, A)
        busy = (alloc > 0).any(axis=1)[None, :]
        return ok & (busy | ~open_.any(axis=1)[:, None])

    def tasks_done(self, s: np.ndarray) -> np.ndarray:
        return (self.index.decode(s)[1] == 0).all(axis=1).sum(axis=1)

    # -- T: one primitive step -------------------------------------------------------------------
    def _speed(self, state: Batch) -> np.ndarray | float:
        if self.params.agent == "taxi":
            return self.params.v * dynamics.traffic_speed_factor(state["hour"])[:, None]
        return self.params.v

    def _primitive(
        self,
        state: Batch,
        target: np.ndarray,
        has_target: np.ndarray,
        live: np.ndarray,
        rng: np.random.Generator,
        cut: np.ndarray | None = None,
        gamma: float = 1.0,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance rows ``live`` one step; returns (reward, finished-task events, goal now).

        With ``cut`` (continuous time: the longest fraction of the step each row may
        take) the step ends at its first event or at ``cut``, whichever is earlier; the
        reward is then discounted within the step (see the module docstring).
        """
        p = self.params
        rng = noise_for(state, rng, live)  # per-row common numbers in a lookahead's copies
        p0 = state["pos"]
        p1, heading = dynamics.move_agents(
            p.agent,
            p0,
            state["heading"],
            target,
            has_target,
            self._speed(state),
            p.v_L,
            p.dt,
            p.p_fail,
            p.turn_rate,
            rng,
        )
        if p.env == "windy":
            p1 = p1 + dynamics.wind_push(p.agent, state["wind"], p.gust, p.dt, p0.shape[:2], rng)
        if p.agent != "uav":  # aircraft may overfly the edge while they turn back
            p1 = np.clip(p1, 0.0, p.w)
        live_a = live[:, None]
        p1 = np.where(live_a[..., None], p1, p0)
        frac = np.ones(len(live))
        if cut is not None:
            # An agent that reaches its target within the step covers its path in part of
            # the step and then waits: path fraction x that part = time fraction.
            span = np.hypot(*(p1 - p0).transpose(2, 0, 1))
            speed = np.broadcast_to(self._speed(state), span.shape) * p.dt
            arrived = has_target & (np.hypot(*(p1 - target).transpose(2, 0, 1)) <= 1e-9)
            part = np.where(arrived, span / np.maximum(np.maximum(span, speed), 1e-300), 1.0)
            f = self.event_fraction(state, p0, p1, live)
            hit = np.isfinite(f)
            first = np.where(hit, np.where(hit, f, 0.0) * part, np.inf).min(axis=1)
            frac = np.where(live, np.minimum(np.minimum(first, 1.0), cut), 1.0)
            along = np.where(part > 0, frac[:, None] / np.maximum(part, 1e-300), 1.0)
            p1 = p0 + np.minimum(along, 1.0)[..., None] * (p1 - p0)
            turn = (heading - state["heading"] + np.pi) % (2 * np.pi) - np.pi
            heading = state["heading"] + frac[:, None] * turn
        moved = np.hypot(*(p1 - p0).transpose(2, 0, 1))
        was_done = self.done(state)
        penalty = self.constraint_reward(state)  # judged on the allocation the step began with
        if not self.smdp:
            self._track_heading(state, p0, p1, live)
        # A cut step ends exactly on a done radius: detect with a micrometre of slack so
        # that rounding cannot lose the event the cut was made for.
        self._slack = 0.0 if cut is None else 1e-6
        try:
            events = self.update_tasks(state, p0, p1, live)
        finally:
            self._slack = 0.0
        if p.task == "wandering":
            tp = dynamics.wander_tasks(state["task"], p.v_T, p.dt, p.w, rng)
            if cut is not None:
                tp = state["task"] + frac[:, None, None] * (tp - state["task"])
            open_ = (~state["done"] & live[:, None])[..., None]
            state["task"] = np.where(open_, tp, state["task"])
        state["pos"] = p1
        state["heading"] = np.where(live_a, heading, state["heading"])
        state["dist"] = state["dist"] + moved
        step = np.where(live, frac, 0.0)
        state["t"] = state["t"] + step
        state["hour"] = np.where(
            live, (state["hour"] + step * (p.dt / 3600.0)) % 24.0, state["hour"]
        )
        goal_now = live & self.done(state) & ~was_done
        if cut is None:
            reward = self.step_reward(state, moved, goal_now) + np.where(goal_now, 0.0, penalty)
        else:
            # step_reward's goal part is its lump; the rest is a rate per full step.
            rate = self.step_reward(state, moved, np.zeros_like(goal_now)) + penalty
            lump = self.step_reward(state, moved, goal_now) - rate + penalty
            reward = rate * discounted_duration(frac, gamma) + lump * np.power(gamma, frac)
        return np.where(live, reward, 0.0), events, goal_now

    def _track_heading(self, state: Batch, p0: np.ndarray, p1: np.ndarray, live: np.ndarray):
        """MDP view: remember the open task each agent's move closed on most (0 if none)."""
        task = state["task"]
        d0 = np.hypot(*(task[:, None] - p0[:, :, None]).transpose(3, 0, 1, 2))
        d1 = np.hypot(*(task[:, None] - p1[:, :, None]).transpose(3, 0, 1, 2))
        gain = np.where(state["done"][:, None, :], -np.inf, d0 - d1)
        best = gain.argmax(axis=2)
        closed = np.take_along_axis(gain, best[..., None], 2)[..., 0] > 1e-9
        last = np.where(closed, best + 1, 0)
        state["last"] = np.where(live[:, None], last, state["last"])

    # -- decisions ---------------------------------------------------------------------------------
    def decide(self, state, action, rng, gamma=1.0, budget=None):
        action = np.asarray(action, dtype=np.int64)
        if action.shape != (len(state),):
            raise ValueError(f"expected {len(state)} actions, got shape {action.shape}")
        if np.any((action < 0) | (action >= self.n_actions)):
            raise ValueError(f"action outside [0, {self.n_actions})")
        active = ~self.done(state)
        if budget is None:
            budget = np.maximum(self.t_max - state["t"], 0)
        active &= budget > 0
        if self.smdp:
            return self._run_option(state, action, rng, gamma, budget, active)
        moves = self.moves.decode(action)
        target = state["pos"] + dynamics.COMPASS[moves] * self.step_length
        reward, _, goal = self._primitive(state, target, np.ones(moves.shape, bool), active, rng)
        truncated = active & ~goal & ((budget <= 1) | (state["t"] >= self.t_max))
        return Decision(reward, active.astype(np.float64), goal, truncated)

    def _run_option(self, state, action, rng, gamma, budget, active) -> Decision:
        """Execute the joint allocation until it terminates (Algorithm 4.1's inner loop).

        An option terminates when any allocated task finishes, when the goal is reached,
        when every agent is unallocated (a one-step loiter), after ``option_timeout``
        steps, or when the episode's step budget runs out; in continuous time exactly
        then, else at the end of that step.
        """
        # Allocations to tasks that are not available mean "unallocated" (Section 4.5).
        state["alloc"] = allocate(
            action,
            self.options.k,
            np.ascontiguousarray(self.free_task_mask(state)),
            np.ascontiguousarray(self._locked(state)),
            np.ascontiguousarray(state["alloc"], dtype=np.int64),
            np.ascontiguousarray(active),
        )
        reward = np.zeros(len(state))
        k = np.zeros(len(state), np.float64)
        goal = np.zeros(len(state), bool)
        limit = np.minimum(budget, self.params.option_timeout).astype(np.float64)
        idx = np.flatnonzero(active)
        if self.can_jump():
            if idx.size == len(state):  # the usual case: no copy out and back
                reward, k, goal = self.jump_option(state, limit, gamma)
                k = np.asarray(k, np.float64)
            else:
                sub = state.take(idx)
                r, kk, g = self.jump_option(sub, limit[idx], gamma)
                state.put(idx, sub)
                reward[idx], k[idx], goal[idx] = r, kk, g
            idx = idx[:0]
        if idx.size and self.compiled_steps(state, rng):
            reward, k, goal = self.run_steps(state, active, limit, rng, gamma)
        elif idx.size:  # options run step by step (closed-form ones are done)
            self._step_loop(state, idx, limit, rng, gamma, reward, k, goal)
        self._release(state)
        truncated = active & ~goal & ((k >= budget) | (state["t"] >= self.t_max))
        return Decision(reward, k, goal, truncated)

    # The compiled step-by-step loop (gpp.kernels.option_steps) runs the options the
    # closed form cannot, where ``kernel_models`` says it models the problem. False: the
    # numpy loop instead (``_step_loop``, the tests' reference).
    compiled = True

    def kernel_models(self) -> bool:
        """Whether option_steps models this problem's options (its agents, speeds and
        task rules); the numpy loop runs the others."""
        return False

    def compiled_steps(self, state: Batch, rng) -> bool:
        """Whether ``run_steps`` (compiled) runs this batch's step-by-step options."""
        return (
            self.compiled
            and self.smdp
            and self.kernel_models()
            and (counters(state) is not None or isinstance(rng, np.random.Generator))
        )

    def fare_arrays(self, state: Batch):
        """Taxi's fare state for option_steps: (dest, weight, capacity, R_t); None for a
        problem without fares."""
        return None

    def run_steps(self, state: Batch, active, limit, rng, gamma):
        """The options of rows ``active`` run step by step in option_steps: (reward, k,
        goal), the state updated as ``_step_loop`` would."""
        p = self.params
        keyed = counters(state)
        if keyed is None:
            key, last, sub = _NO_KEY, _NO_COUNT, _NO_COUNT
        else:
            key, last, sub = keyed  # the counters are advanced in place
            rng = rng if isinstance(rng, np.random.Generator) else _SPARE
        fares = self.fare_arrays(state)
        written = {**_STEPPED, **(_FARES if fares is not None else {})}
        out = {
            name: np.array(state[name], dtype=dtype, order="C") for name, dtype in written.items()
        }
        if fares is None:  # stand-ins of the right types, never read
            n, m = self.n_agents, self.n_tasks
            dest, weight, cap, r_time = out["task"], np.zeros(m), np.zeros(n), 0.0
            status = carrier = np.zeros((len(state), m), np.int64)
            load = np.zeros((len(state), n))
        else:
            dest, weight, cap, r_time = fares
            status, carrier, load = out["status"], out["carrier"], out["load"]
        reward, k, goal = option_steps(
            out["pos"],
            out["heading"],
            out["task"],
            out["done"],
            np.ascontiguousarray(state["alloc"], dtype=np.int64),
            out["dist"],
            out["t"],
            out["hour"],
            np.ascontiguousarray(state["wind"], dtype=np.float64),
            np.ascontiguousarray(active),
            np.ascontiguousarray(limit, dtype=np.float64),
            keyed is not None,
            np.ascontiguousarray(key, dtype=np.uint64),
            last,
            sub,
            rng,
            np.ascontiguousarray(dest, dtype=np.float64),
            status,
            carrier,
            load,
            np.ascontiguousarray(weight, dtype=np.float64),
            np.ascontiguousarray(cap, dtype=np.float64),
            np.array(
                [
                    self.step_length,
                    self.done_radius,
                    p.w,
                    _AGENT_CODE[p.agent],
                    float(self.continuous),
                    float(fares is not None),
                ]
            ),
            np.array(
                [
                    p.p_fail,
                    float(p.env == "windy"),
                    p.gust,
                    p.dt,
                    float(p.task == "wandering"),
                    p.v_T,
                    p.turn_rate,
                    p.v_L,
                    p.v,
                ]
            ),
            np.array(
                [
                    gamma,
                    p.r_goal,
                    p.r_nloiter,
                    p.r_ndualalloc,
                    float(p.r_nloiter != 0.0 or p.r_ndualalloc != 0.0),
                    r_time,
                ],
                dtype=np.float64,
            ),
        )
        for name, array in out.items():
            state[name] = array
        return reward, k, goal

    def _step_loop(self, state, idx, limit, rng, gamma, reward, k, goal) -> None:
        """Run the options of rows ``idx`` primitive step by primitive step, in numpy:
        writes their outcome into ``reward``, ``k`` and ``goal``.

        Only the episodes whose option is still running are stepped: they are gathered
        into a sub-batch that shrinks whenever half of it has stopped, so the cost follows
        the number of running options rather than the longest one.
        """
        sub = state.take(idx)
        run = np.ones(idx.size, bool)
        s_rew = np.zeros(idx.size)
        s_disc = np.ones(idx.size)
        s_k = np.zeros(idx.size, np.float64)
        s_goal = np.zeros(idx.size, bool)
        s_lim = limit[idx]
        while idx.size:
            target, has = self.targets(sub)
            if self.continuous:
                t0 = sub["t"]
                cut = np.minimum(s_lim - s_k, 1.0)
                r, events, goal_now = self._primitive(sub, target, has, run, rng, cut, gamma)
                took = sub["t"] - t0
                s_rew += s_disc * r
                s_disc = np.where(run, s_disc * np.power(gamma, took), s_disc)
                s_k += took
            else:
                r, events, goal_now = self._primitive(sub, target, has, run, rng)
                s_rew += s_disc * r
                s_disc = np.where(run, s_disc * gamma, s_disc)
                s_k += run
            s_goal |= goal_now
            idle = ~(sub["alloc"] > 0).any(axis=1)
            # 1e-9 of a step: fractional durations need not add up to the limit exactly.
            stop = goal_now | events.any(axis=1) | idle | (s_k >= s_lim - 1e-9)
            if self.continuous:
                # A step cut to nothing without an event would be cut again forever.
                stop |= took <= 0.0
            run &= ~stop
            n_run = int(run.sum())
            if n_run == 0 or n_run * 2 <= run.size:
                stopped = ~run
                state.put(idx[stopped], sub.take(stopped))
                reward[idx[stopped]] = s_rew[stopped]
                k[idx[stopped]] = s_k[stopped]
                goal[idx[stopped]] = s_goal[stopped]
                idx, sub = idx[run], sub.take(run)
                s_rew, s_disc, s_k = s_rew[run], s_disc[run], s_k[run]
                s_goal, s_lim = s_goal[run], s_lim[run]
                run = np.ones(idx.size, bool)

    def can_jump(self) -> bool:
        """Whether ``jump_option`` may replace the step-by-step option loop."""
        return False

    def jump_option(self, state: Batch, limit: np.ndarray, gamma: float):
        raise NotImplementedError

    def _locked(self, state: Batch) -> np.ndarray:
        """Agents whose allocation may not change now (B, n); none for plain VRP."""
        return np.zeros(state["alloc"].shape, bool)

    def _release(self, state: Batch) -> None:
        """Agents whose task is done become free (allocation 0)."""
        state["alloc"] = release(state["alloc"], state["done"])

    # -- greedy heuristic --------------------------------------------------------------------------
    def greedy_allocation(self, state: Batch, cost: np.ndarray | None = None) -> np.ndarray:
        """Each free agent to the nearest available task, no dual allocation (B, n).

        Busy agents keep their task; free agents are matched greedily, cheapest pair first.
        ``cost`` is the cost matrix of ``state`` when the caller has it already.
        """
        if cost is None:
            cost = self.cost_matrix(state)
        cost = np.ascontiguousarray(cost, dtype=np.float64)
        alloc = np.ascontiguousarray(state["alloc"], dtype=np.int64)
        return greedy_match(cost, alloc, np.ascontiguousarray(self.free_task_mask(state)))

    def greedy(self, state: Batch) -> np.ndarray:
        alloc = self.greedy_allocation(state)
        if self.smdp:
            return self.options.encode(alloc)
        saved = state["alloc"]
        state["alloc"] = alloc
        target, has = self.targets(state)
        state["alloc"] = saved
        delta = target - state["pos"]
        score = delta @ dynamics.COMPASS.T  # (B, n, 4): progress of each compass move
        move = np.where(has, score.argmax(axis=2), 0)
        return self.moves.encode(move)

    # -- metrics -----------------------------------------------------------------------------------
    def episode_metrics(self, state: Batch) -> dict[str, np.ndarray]:
        """steps (time in units of dt, real in continuous time); length = steps x (v dt) / w
        (makespan in world widths, so problems with other speeds or sizes compare);
        distance = total distance travelled / w."""
        p = self.params
        steps = state["t"].astype(np.float64)
        return {
            "steps": steps,
            "length": steps * self.step_length / p.w,
            "distance": state["dist"].sum(axis=1) / p.w,
        }
