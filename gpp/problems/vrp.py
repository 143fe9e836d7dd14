"""The learned vehicle routing problem of Example 6.

n agents must visit m waypoints in a w x w world. A task is done as soon as any agent,
allocated to it or not, comes within the done radius (C2), and then it is done for all
(C3); tasks are static unless the wandering task model is chosen (C1). The goal is the
all-zero cost state. Rewards: R_goal = +1 on reaching the goal, R_nloiter = -1 per step
in which an agent is unallocated although an open task has nobody allocated to it, and
R_ndualalloc = -1 per step in which two agents are allocated to the same open task.

(Loitering is penalised only when it is avoidable: when fewer open tasks than agents are
left, some agent must idle or double up, and penalising that would reward delaying task
completions, which is not what the thesis's constraint is for.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpp import dynamics
from gpp.costs import CostParts
from gpp.kernels import jump, pair_distance, start_done
from gpp.params import ParamError, param
from gpp.problems.base import Batch
from gpp.problems.fleet import FleetProblem, segment_entry_fraction
from gpp.problems.fleet_params import FleetParams
from gpp.rows import fold

# Where episodes start: tasks uniform over the world (Example 6), tasks drawn around a few
# random centres, or every agent starting together at one random point (a depot).
LAYOUTS = ("uniform", "clustered", "depot")


@dataclass(frozen=True)
class VrpParams(FleetParams):
    """Example 6 defaults; every Table 4.4 environment parameter can be overridden."""

    task_costs: bool = param(
        False, "add task-task cost levels to the abstract state", choices=(True, False)
    )
    jump: bool = param(
        True,
        "run deterministic line-agent options in closed form (same result)",
        choices=(True, False),
    )
    layout: str = param(
        "uniform",
        "start states: tasks uniform, tasks around a few random centres (clustered), or "
        "all agents at one random point (depot)",
        choices=LAYOUTS,
    )
    clusters: int = param(3, "task centres of the clustered layout", lo=1, hi=64, integer=True)
    spread: float = param(
        0.05,
        "standard deviation of tasks around their centre, as a share of w (clustered)",
        lo=0.0,
        hi=1.0,
        lo_open=True,
    )

    def check(self) -> None:
        pairs = self.m * (self.m - 1) // 2 if self.task_costs else 0
        states = (self.m + 1) ** self.n * self.c ** (self.n * self.m + pairs)
        if states >= 2**62:
            raise ParamError(
                f"parameters n={self.n}, m={self.m}, c={self.c} give {states:.3g} abstract "
                "states, more than int64 ids can index: lower c, n or m"
            )
        if self.task_costs and self.cost_scale == "rank":  # "order" ranks pairs too
            raise ParamError(
                "parameter 'task_costs' = true needs cost_scale absolute or relative "
                "(rank orders agents per task and has no meaning for task pairs)"
            )
        self.check_geometry()


class Vrp(FleetProblem):
    """Example 6 as a batched simulator (see module docstring)."""

    name = "vrp"

    def __init__(self, params):
        super().__init__(params)
        self._task_ids = np.arange(1, params.m + 1)
        # Compass moves can straddle a small disk forever; 0.75 of a step always gets hit.
        auto = 100.0 if self.smdp else 0.75 * self.step_length
        self.done_radius = params.done_radius or min(auto, params.w)

    def reset_tasks(self, rng, batch):
        p = self.params
        if p.layout == "clustered":
            # Each task picks one of the episode's centres and lies N(0, (spread w)^2)
            # around it, clipped to the world.
            centres = rng.random((batch, p.clusters, 2)) * p.w
            which = rng.integers(0, p.clusters, (batch, p.m))
            rows = np.arange(batch)[:, None]
            offset = rng.standard_normal((batch, p.m, 2)) * (p.spread * p.w)
            task = np.clip(centres[rows, which] + offset, 0.0, p.w)
        else:
            task = rng.random((batch, p.m, 2)) * p.w
        return {"task": task, "done": np.zeros((batch, p.m), bool)}

    def _fresh(self, rng, batch):
        state = super().reset(rng, batch)
        if self.params.layout == "depot":
            # Drawn after the uniform draws, so the tasks are those of the uniform layout.
            depot = rng.random((batch, 1, 2)) * self.params.w
            state["pos"] = np.repeat(depot, self.params.n, axis=1)
        return state

    def reset(self, rng, batch):
        state = self._fresh(rng, batch)
        # An agent that starts on a waypoint has already visited it (C2). An episode that
        # would start at the goal has nothing to decide: draw it again (rare; each redraw
        # uses the same generator, so seeds still fix the episodes).
        while True:
            state["done"], goal = start_done(state["pos"], state["task"], self.done_radius)
            again = np.flatnonzero(goal)
            if again.size == 0:
                return state
            state.put(again, self._fresh(rng, again.size))

    def targets(self, state):
        alloc = state["alloc"]
        rows = np.arange(len(alloc))[:, None]
        target = state["task"][rows, np.maximum(alloc - 1, 0)]
        has = alloc > 0
        return np.where(has[..., None], target, state["pos"]), has

    def update_tasks(self, state, p0, p1, live):
        near = dynamics.segment_point_distance(p0, p1, state["task"])
        hit = fold(np.logical_or, near <= self.done_radius + self._slack, 1) & live[:, None]
        newly = hit & ~state["done"]
        state["done"] = state["done"] | newly
        # Any task finishing changes the abstract state, so every running option ends there.
        return np.broadcast_to(fold(np.logical_or, newly, 1)[:, None], state["alloc"].shape)

    def event_fraction(self, state, p0, p1, live):
        # Any agent entering any open task's done radius ends every option (C2, C3).
        f = segment_entry_fraction(p0, p1, state["task"], self.done_radius)
        return fold(np.minimum, np.where(state["done"][:, None, :], np.inf, f), 2)

    def _distance(self, state: Batch) -> np.ndarray:
        manhattan = self.params.agent in ("grid", "taxi")
        return pair_distance(state["pos"], state["task"], manhattan)

    def cost_parts(self, state):
        # Spatial joint cost as travel time; speed varies with traffic for taxi agents.
        speed = self._speed(state)
        speed = speed[..., None] if isinstance(speed, np.ndarray) else speed
        return CostParts(joint_spatial=self._distance(state) / speed)

    def mdp_first_size(self):
        return None if self.params.view == "smdp" else 5

    def mdp_first(self, state):
        """MDP view: the compass move (1-4) that closes most on the agent's nearest open
        task, 0 when none is open. Cost levels alone cannot steer primitive moves (every
        move from a state of equal levels looks alike), so the view carries this cue."""
        delta = state["task"][:, None, :, :] - state["pos"][:, :, None, :]  # (B, n, m, 2)
        dist = np.where(state["done"][:, None, :], np.inf, np.hypot(delta[..., 0], delta[..., 1]))
        j = dist.argmin(axis=2)
        rows = np.arange(len(j))[:, None]
        d = delta[rows, np.arange(self.n_agents)[None, :], j]  # (B, n, 2)
        move = (d @ dynamics.COMPASS.T).argmax(axis=-1) + 1
        return np.where(np.isfinite(dist.min(axis=2)), move, 0)

    def task_pair_costs(self, state):
        task = state["task"]
        a, b = task[:, self.task_pairs[:, 0]], task[:, self.task_pairs[:, 1]]
        delta = b - a
        if self.params.agent in ("grid", "taxi"):
            d = np.abs(delta).sum(-1)
        else:
            d = np.sqrt((delta * delta).sum(-1))
        speed = self._speed(state)
        return d / (speed[:, :1] if isinstance(speed, np.ndarray) else speed)

    def cost_reference(self):
        p = self.params
        span = 2 * p.w if p.agent in ("grid", "taxi") else np.sqrt(2) * p.w
        return span / p.v

    def step_reward(self, state, moved, goal_now):
        return np.where(goal_now, self.params.r_goal, 0.0)

    def constraint_reward(self, state):
        p = self.params
        if not self.smdp or (p.r_nloiter == 0.0 and p.r_ndualalloc == 0.0):
            return np.zeros(len(state))  # the vrp preset's: both penalties off
        alloc, done = state["alloc"], state["done"]
        # (B, n, m): agent i is allocated to open task j
        on = (alloc[:, :, None] == self._task_ids) & ~done[:, None, :]
        counts = on.sum(axis=1)
        unserved = (~done & (counts == 0)).any(axis=1)
        idle = ~on.any(axis=2).all(axis=1)
        dual = (counts > 1).any(axis=1)
        return np.where(idle & unserved, p.r_nloiter, 0.0) + np.where(dual, p.r_ndualalloc, 0.0)

    # -- analytic option execution -----------------------------------------------------------
    def can_jump(self) -> bool:
        p = self.params
        return (
            p.jump
            and p.agent == "line"
            and p.env == "static"
            and p.task == "static"
            and p.p_fail == 0.0
        )

    def kernel_models(self) -> bool:
        return self.params.agent in ("line", "grid", "uav")

    def jump_option(self, state: Batch, limit: np.ndarray, gamma: float):
        """Run every row's option to termination in one shot (deterministic line agents).

        Agents fly straight at constant speed, so the time at which each agent's path
        first enters each open task's done radius has a closed form; the option lasts
        until the first such time (continuous) or the end of its step (stepped), or its
        limit. Stepped, it gives the same k, done set, positions and path reward as
        stepping (tests check), at a cost independent of k.
        """
        p = self.params
        penalty = np.asarray(self.constraint_reward(state), dtype=np.float64)
        pos, done, dist, t, hour, reward, k, goal = jump(
            state["pos"],
            state["task"],
            state["done"],
            state["alloc"],
            state["dist"],
            state["t"],
            state["hour"],
            np.asarray(limit, dtype=np.float64),
            penalty,
            float(self.step_length),
            float(self.done_radius),
            float(gamma),
            p.dt / 3600.0,
            float(p.r_goal),
            bool(self.continuous),
        )
        state["pos"], state["done"], state["dist"], state["t"], state["hour"] = (
            pos,
            done,
            dist,
            t,
            hour,
        )
        return reward, k, goal
