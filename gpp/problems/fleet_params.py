"""The parameters the fleet problems (vrp, taxi) share: one block, one meaning.

Each field is defined once here with Example 6's defaults; a problem whose defaults or
wording differ (taxi: Example 7) redeclares only those fields, which keeps their place in
the listing, and adds its own after them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpp import dynamics
from gpp.costs import SCALES
from gpp.params import ParamError, param
from gpp.problems.fleet import TIMES


@dataclass(frozen=True)
class FleetParams:
    """n agents and m tasks in a w x w world (Table 4.4)."""

    n: int = param(2, "number of agents", lo=1, hi=8, integer=True)
    m: int = param(3, "number of tasks (waypoints)", lo=1, hi=8, integer=True)
    c: int = param(
        3, "cost state resolution: levels per agent-task cost", lo=2, hi=16, integer=True
    )
    w: float = param(6000.0, "w x w world size (m)", lo=1.0, hi=1e7, lo_open=False)
    v: float = param(30.0, "agent velocity (m/s)", lo=0.0, hi=1000.0, lo_open=True)
    v_L: float = param(
        15.0, "loiter velocity of agents that cannot stop (m/s)", lo=0.0, hi=1000.0, lo_open=True
    )
    v_T: float = param(
        1.0, "task velocity of wandering tasks (m/s)", lo=0.0, hi=1000.0, lo_open=True
    )
    dt: float = param(10.0, "seconds per primitive step", lo=0.0, hi=3600.0, lo_open=True)
    p_fail: float = param(0.0, "action failure probability", lo=0.0, hi=1.0)
    done_radius: float = param(
        0.0,
        "a task is done when an agent comes this close (m); 0: "
        "100 m for options, 0.75 v dt for compass moves",
        lo=0.0,
        hi=1e7,
    )
    env: str = param("static", "environment dynamics model", choices=dynamics.ENVS)
    agent: str = param("line", "agent dynamics model", choices=dynamics.AGENTS)
    task: str = param("static", "task dynamics model", choices=dynamics.TASKS)
    view: str = param(
        "smdp", "decisions: options (smdp) or primitive moves (mdp)", choices=("smdp", "mdp")
    )
    time: str = param(
        "continuous",
        "options end at the exact event time (continuous: a done radius reached, a fare "
        "picked up or delivered) or after whole dt steps (stepped, the thesis); smdp only",
        choices=TIMES,
    )
    cost_scale: str = param("absolute", "how J bins costs", choices=SCALES)
    wind: float = param(5.0, "wind speed of the windy environment (m/s)", lo=0.0, hi=100.0)
    gust: float = param(
        1.0, "gust standard deviation of the windy environment (m/s)", lo=0.0, hi=100.0
    )
    turn_rate: float = param(0.2, "uav turn rate (rad/s)", lo=0.0, hi=10.0, lo_open=True)
    hour: float = param(
        -1.0, "time of day at start (h); -1 draws it uniformly", lo=-1.0, hi=24.0, hi_open=True
    )
    t_max: int = param(1000, "episode timeout (primitive steps)", lo=1, hi=10**7, integer=True)
    option_timeout: int = param(
        10**6, "longest an option may run (primitive steps)", lo=1, hi=10**7, integer=True
    )
    r_goal: float = param(1.0, "R_goal: reward for reaching the goal", lo=-1e6, hi=1e6)
    r_nloiter: float = param(
        -1.0, "R_nloiter: per step with an avoidable idle agent", lo=-1e6, hi=1e6
    )
    r_ndualalloc: float = param(
        -1.0, "R_ndualalloc: per step with a dual allocation", lo=-1e6, hi=1e6
    )

    def check_geometry(self) -> None:
        """The done radius against compass moves and the world (every fleet problem's
        ``check`` calls this)."""
        if self.view == "mdp" and 0 < self.done_radius < self.v * self.dt / np.sqrt(2):
            raise ParamError(
                f"parameter 'done_radius' = {self.done_radius:g} is too small for compass "
                f"moves of {self.v * self.dt:g} m (view=mdp): must be >= v dt / sqrt(2) = "
                f"{self.v * self.dt / np.sqrt(2):.1f}, or 0 for automatic"
            )
        if self.done_radius > self.w:
            raise ParamError(
                f"parameter 'done_radius' = {self.done_radius:g} exceeds the world size "
                f"w = {self.w:g}: must be in (0, w]"
            )
