"""The learned taxi routing problem of Example 7 (Section 5.6, Appendix A.2).

n cabs serve m fares in a w x w world. Fare j waits at pickup P_j (uniform over the world);
its true destination D_j ~ N(P_j, sigma^2 I) is hidden until pickup and everybody plans
with an estimate E_j drawn independently from the same distribution (both clipped to the
world). Task arrays in the Batch:

  task (B, m, 2)    pickup positions P_j (named ``task`` for the shared fleet code)
  dest (B, m, 2)    true destinations D_j, hidden until pickup
  est (B, m, 2)     destination estimates E_j
  status (B, m)     0 waiting, 1 carried, 2 delivered
  carrier (B, m)    index of the cab that picked the fare up (-1 before pickup)
  load (B, n)       weight each cab carries
  done (B, m)       delivered
  speed (B, K, n)   (cost_model="nyc" only) each cab's sampled speed in mph for each of the
                    K = ceil(24 h / H) intervals of the day

Rules of Appendix A.2, enforced by the simulator:
  C1 pickups are known to all: every cab has a finite cost for every waiting fare it can
     carry. C2 a cab serves one fare at a time. C3 after pickup the cab drives straight to
     D_j: its allocation is locked until delivery and its target is D_j. C4 only the cab
     that picked a fare up can deliver it (other cabs' costs for it are infinite, the
     constraint folded into the state as the top cost level). C5 D_j is revealed at pickup:
     costs switch from E_j to D_j. C6/C7 a delivered fare is done for everybody, for good.
  A pickup happens when the cab allocated to the fare passes within done_radius of P_j and
  has room (load + weight <= capacity); a delivery when the carrier passes within
  done_radius of D_j. In the MDP view there are no allocations, so any empty cab with room
  picks up a fare it passes (nearest pair first); there ``alloc`` records the fare a cab
  carries, so the greedy heuristic treats carriers as busy.

Variants (Section 5.7): "loiter" cabs are ground vehicles that can park, agent model
"line" by default ("grid" or "taxi" also allowed): an unallocated cab does not move. In
"noloiter" the vehicles cannot stop (agent model "uav"): an unallocated one circles at v_L.

Costs. cost_model "time" (seconds): a waiting fare costs time(cab -> P_j) + time(P_j -> E_j)
at the cab's current speed; a carrier's own fare costs its remaining time to D_j; a carrier
pricing another waiting fare first finishes its delivery: time(cab -> D_own -> P_j -> E_j).
cost_model "nyc" ($, gpp/nyc.py) prices the same legs by Example 1: the approach at the
cab's current sampled speed, the trip by A.1.2 before pickup and A.1.3 after (the carrier's
remaining leg), plus f^i = w_m + w_c and f^j = -r_f (+ r_p at peak). Those fixed parts are
the same for every pair, so they stay in C but are taken off before discretising. With
"nyc" the cabs also drive at their sampled speeds (the traffic model of gpp/nyc.py, with
v_M = v). Spatial joint cost = lead + approach legs, temporal = trip leg, parameter = 0 or
inf (a fare heavier than the cab's capacity; C4).

Rewards: r_goal on reaching the goal and r_time per agent-second of travel: every cab that
moves during a step, or is allocated (SMDP view) even if traffic holds it still, costs
r_time * dt. In "noloiter" every cab always moves. Optional constraint penalties
r_nloiter (an avoidable idle cab) and r_ndualalloc (two cabs allocated to one waiting
fare) default to 0, as Example 7 lists only R_g and R_t.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gpp import dynamics
from gpp.costs import CostParts, discretise
from gpp.nyc import MPS_PER_MPH, NycCostModel
from gpp.params import ParamError, param
from gpp.problems.base import Batch
from gpp.problems.fleet import FleetProblem, segment_entry_fraction
from gpp.problems.fleet_params import FleetParams

VARIANTS = ("loiter", "noloiter")
COST_MODELS = ("time", "nyc")
WAITING, CARRIED, DELIVERED = 0, 1, 2
# The vehicle each variant uses when agent="auto".
VARIANT_AGENT = {"loiter": "line", "noloiter": "uav"}
LOITER_AGENTS = ("line", "grid", "taxi")


def _per_item(name: str, value: object, count: int, what: str) -> tuple[float, ...]:
    """Normalise a scalar, a sequence or a comma-separated string to ``count`` floats."""
    if isinstance(value, str):
        value = [v for v in value.replace(" ", "").split(",") if v]
    if isinstance(value, int | float) and not isinstance(value, bool):
        value = [value] * count
    try:
        items = tuple(float(v) for v in value)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ParamError(
            f"parameter '{name}' = {value!r} is not a number or list of numbers: "
            f"must be one positive number or {count} (one per {what})"
        ) from None
    if len(items) == 1:
        items = items * count
    if len(items) != count or not all(math.isfinite(v) and v > 0 for v in items):
        raise ParamError(
            f"parameter '{name}' = {value!r} is not allowed: must be one positive number or "
            f"{count} (one per {what})"
        )
    return items


@dataclass(frozen=True)
class TaxiParams(FleetParams):
    """Example 7 defaults; field names shared with VrpParams mean the same thing."""

    n: int = param(2, "number of agents (cabs)", lo=1, hi=8, integer=True)
    m: int = param(3, "number of pickup-and-delivery tasks (fares)", lo=1, hi=8, integer=True)
    w: float = param(5000.0, "w x w world size (m)", lo=1.0, hi=1e7)
    v: float = param(
        15.0,
        "agent velocity (m/s); the free velocity v_M for cost_model=nyc",
        lo=0.0,
        hi=1000.0,
        lo_open=True,
    )
    v_L: float = param(
        15.0, "loiter velocity of noloiter vehicles (m/s)", lo=0.0, hi=1000.0, lo_open=True
    )
    v_T: float = param(
        1.0, "task velocity of wandering pickups (m/s)", lo=0.0, hi=1000.0, lo_open=True
    )
    p_fail: float = param(0.05, "action failure probability", lo=0.0, hi=1.0)
    done_radius: float = param(
        0.0,
        "pickup/delivery when the cab comes this close (m); 0: 100 m for options, "
        "0.75 v dt for compass moves",
        lo=0.0,
        hi=1e7,
    )
    sigma: float = param(1250.0, "destination spread: D, E ~ N(P, sigma^2 I) (m)", lo=0.0, hi=1e7)
    capacity: float | tuple[float, ...] = param(
        1.0, "capacity of the cabs: one number or one per cab (comma-separated)"
    )
    weight: float | tuple[float, ...] = param(
        1.0, "weight of the fares: one number or one per fare (comma-separated)"
    )
    variant: str = param(
        "loiter", "loiter: cabs may park; noloiter: constant speed", choices=VARIANTS
    )
    cost_model: str = param(
        "time", "cost matrix: travel time (s) or Example 1 dollars", choices=COST_MODELS
    )
    speed_interval: float = param(
        300.0, "H: seconds between NYC speed resamples (nyc)", lo=60.0, hi=86400.0
    )
    agent: str = param(
        "auto",
        "agent dynamics model; auto = line (loiter) or uav (noloiter)",
        choices=("auto", *dynamics.AGENTS),
    )
    task: str = param(
        "static", "task dynamics model (wandering moves waiting pickups)", choices=dynamics.TASKS
    )
    turn_rate: float = param(0.05, "uav turn rate (rad/s)", lo=0.0, hi=10.0, lo_open=True)
    r_goal: float = param(3.0, "R_g: reward for delivering every fare", lo=-1e6, hi=1e6)
    r_time: float = param(-0.01, "R_t: reward per agent-second of travel", lo=-1e6, hi=1e6)
    r_nloiter: float = param(0.0, "per step with an avoidable idle cab (optional)", lo=-1e6, hi=1e6)
    r_ndualalloc: float = param(
        0.0, "per step with two cabs on one waiting fare (optional)", lo=-1e6, hi=1e6
    )
    greedy_first: bool = param(
        False,
        "action 0 is the greedy heuristic's option, not every cab idle (the reference "
        "action of learner=rollout_pi; gpp/learning/greedy_first.py)",
    )

    reference: str = param(
        "greedy",
        "with greedy_first: what action 0 runs, greedy's option or the route plan's "
        "(route: gpp/learning/taxi_route.py)",
        choices=("greedy", "route"),
    )

    def __post_init__(self) -> None:
        # Resolve "auto" and normalise the per-item lists here so that every consumer of
        # the params (the shared fleet code reads p.agent) sees concrete values.
        if self.agent == "auto" and self.variant in VARIANT_AGENT:
            object.__setattr__(self, "agent", VARIANT_AGENT[self.variant])
        if isinstance(self.n, int) and isinstance(self.m, int):
            object.__setattr__(
                self, "capacity", _per_item("capacity", self.capacity, self.n, "cab")
            )
            object.__setattr__(self, "weight", _per_item("weight", self.weight, self.m, "fare"))

    def check(self) -> None:
        states = (self.m + 1) ** self.n * self.c ** (self.n * self.m)
        if states >= 2**62:
            raise ParamError(
                f"parameters n={self.n}, m={self.m}, c={self.c} give {states:.3g} abstract "
                "states, more than int64 ids can index: lower c, n or m"
            )
        self.check_geometry()
        if self.reference != "greedy" and not self.greedy_first:
            raise ParamError(
                f"parameter 'reference' = '{self.reference}' needs greedy_first=true: it "
                "says what action 0 runs, and only greedy_first gives action 0 a policy"
            )
        if self.variant == "noloiter" and self.agent != "uav":
            raise ParamError(
                f"parameter 'agent' = '{self.agent}' cannot be used with variant 'noloiter': "
                "must be uav (or auto), the only vehicle that cannot stop"
            )
        if self.variant == "loiter" and self.agent not in LOITER_AGENTS:
            raise ParamError(
                f"parameter 'agent' = '{self.agent}' cannot park, so it does not fit variant "
                f"'loiter': must be one of {{{', '.join(LOITER_AGENTS)}}} (or auto)"
            )
        biggest = max(self.capacity)
        for j, wt in enumerate(self.weight):
            if wt > biggest:
                raise ParamError(
                    f"parameter 'weight' = {wt:g} for fare {j} exceeds every cab's capacity "
                    f"(largest {biggest:g}): each weight must be in (0, {biggest:g}]"
                )
        if self.cost_model == "nyc":
            mph = self.v / MPS_PER_MPH
            free = NycCostModel().v_T
            if not free < mph <= 60.0:
                raise ParamError(
                    f"parameter 'v' = {self.v:g} m/s ({mph:.3g} mph) is out of range for "
                    f"cost_model 'nyc': the free velocity must be in ({free:g}, 60] mph, "
                    f"i.e. ({free * MPS_PER_MPH:.4g}, {60 * MPS_PER_MPH:.4g}] m/s"
                )


class Taxi(FleetProblem):
    """Example 7 as a batched simulator (see the module docstring)."""

    name = "taxi"

    def __init__(self, params: TaxiParams):
        super().__init__(params)
        p = params
        self._cap = np.asarray(p.capacity, dtype=np.float64)  # (n,)
        self._weight = np.asarray(p.weight, dtype=np.float64)  # (m,)
        self._can_carry = self._weight[None, :] <= self._cap[:, None]  # (n, m)
        self._agent_ids = np.arange(p.n)
        self._task_ids = np.arange(1, p.m + 1)
        # As in Vrp: compass moves can straddle a small disk forever; 0.75 of a step cannot.
        auto = 100.0 if self.smdp else 0.75 * self.step_length
        self.done_radius = p.done_radius or min(auto, p.w)
        self.nyc: NycCostModel | None = None
        if p.cost_model == "nyc":
            self.nyc = NycCostModel(v_M=p.v / MPS_PER_MPH, interval=p.speed_interval)
            self._slots = math.ceil(86400.0 / p.speed_interval)
            # Poisson means of each interval of the day, at the interval's midpoint.
            mid_hour = (np.arange(self._slots) + 0.5) * p.speed_interval / 3600.0
            self._slot_mean = self.nyc.mean_speed_mph(mid_hour)

    # -- episodes ------------------------------------------------------------------------------
    def resample_hidden(self, state: Batch, rng: np.random.Generator) -> None:
        """Every waiting fare's destination re-drawn from its distribution given the pickup."""
        p = self.params
        pick = state["task"]
        draw = np.clip(pick + p.sigma * rng.standard_normal(pick.shape), 0.0, p.w)
        waiting = (state["status"] == WAITING)[..., None]
        state["dest"] = np.where(waiting, draw, state["dest"])

    def reset_tasks(self, rng, batch):
        p = self.params
        pick = rng.random((batch, p.m, 2)) * p.w
        dest = np.clip(pick + p.sigma * rng.standard_normal((batch, p.m, 2)), 0.0, p.w)
        est = np.clip(pick + p.sigma * rng.standard_normal((batch, p.m, 2)), 0.0, p.w)
        arrays = {
            "task": pick,
            "dest": dest,
            "est": est,
            "status": np.zeros((batch, p.m), np.int64),
            "carrier": np.full((batch, p.m), -1, np.int64),
            "load": np.zeros((batch, p.n)),
            "done": np.zeros((batch, p.m), bool),
        }
        if self.nyc is not None:
            lam = np.broadcast_to(self._slot_mean[None, :, None], (batch, self._slots, p.n))
            arrays["speed"] = np.minimum(rng.poisson(lam), 255).astype(np.uint8)
        return arrays

    # -- who carries what ----------------------------------------------------------------------
    def _carry(self, state: Batch) -> np.ndarray:
        """(B, n, m): cab i carries fare j now."""
        carried = state["status"] == CARRIED
        return carried[:, None, :] & (state["carrier"][:, None, :] == self._agent_ids[:, None])

    def current_speed_mph(self, state: Batch) -> np.ndarray:
        """cost_model nyc: each cab's sampled speed in the current interval (B, n) mph."""
        slot = np.floor(state["hour"] * (3600.0 / self.params.speed_interval)).astype(np.int64)
        slot = slot % self._slots
        return state["speed"][np.arange(len(slot)), slot].astype(np.float64)

    def _speed(self, state):
        if self.nyc is not None:
            return self.current_speed_mph(state) * MPS_PER_MPH
        return super()._speed(state)

    def _metric(self, delta: np.ndarray) -> np.ndarray:
        if self.params.agent in ("grid", "taxi"):
            return np.abs(delta[..., 0]) + np.abs(delta[..., 1])
        return np.sqrt(delta[..., 0] ** 2 + delta[..., 1] ** 2)

    def targets(self, state):
        carry = self._carry(state)
        carrying = carry.any(axis=2)
        own = carry.argmax(axis=2)
        rows = np.arange(len(own))[:, None]
        alloc = state["alloc"]
        j = np.maximum(alloc - 1, 0)
        pick = (alloc > 0) & (state["status"][rows, j] == WAITING) & ~carrying
        # C3: a carrier heads for its fare's destination whatever its allocation says.
        target = np.where(
            carrying[..., None],
            state["dest"][rows, own],
            np.where(pick[..., None], state["task"][rows, j], state["pos"]),
        )
        return target, carrying | pick

    def _track_heading(self, state, p0, p1, live):
        """MDP view: the fare whose current goal (pickup if waiting, destination if carried)
        the cab's move closed on most (0 if none)."""
        carried = (state["status"] == CARRIED)[..., None]
        goal = np.where(carried, state["dest"], state["task"])
        d0 = self._metric_pairs(p0, goal)
        d1 = self._metric_pairs(p1, goal)
        gain = np.where(state["done"][:, None, :], -np.inf, d0 - d1)
        best = gain.argmax(axis=2)
        closed = np.take_along_axis(gain, best[..., None], 2)[..., 0] > 1e-9
        state["last"] = np.where(live[:, None], np.where(closed, best + 1, 0), state["last"])

    def _metric_pairs(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Distances (B, n, m) from points a (B, n, 2) to points b (B, m, 2)."""
        return self._metric(b[:, None, :, :] - a[:, :, None, :])

    def _locked(self, state):
        return self._carry(state).any(axis=2)

    def _release(self, state):
        # Keep an allocation only while its fare still waits or the cab carries it, so a cab
        # whose fare another cab picked up (or delivered) becomes free (C4, C6).
        alloc = state["alloc"]
        rows = np.arange(len(alloc))[:, None]
        j = np.maximum(alloc - 1, 0)
        status = state["status"][rows, j]
        mine = state["carrier"][rows, j] == self._agent_ids
        keep = (alloc > 0) & ((status == WAITING) | ((status == CARRIED) & mine))
        state["alloc"] = np.where(keep, alloc, 0)

    def free_task_mask(self, state):
        return state["status"] == WAITING

    def kernel_models(self):
        # Cabs at the constant speed of cost_model "time"; traffic-bound taxi cabs and
        # nyc speeds keep the numpy loop.
        return self.params.agent in ("line", "grid", "uav") and self.nyc is None

    def fare_arrays(self, state):
        return state["dest"], self._weight, self._cap, float(self.params.r_time)

    def update_tasks(self, state, p0, p1, live):
        p = self.params
        b = len(live)
        status, carrier = state["status"], state["carrier"]
        carry = self._carry(state)
        was_carrying = carry.any(axis=2)
        # Deliveries (C4: only the carrier's path counts).
        near_d = dynamics.segment_point_distance(p0, p1, state["dest"])
        r = self.done_radius + self._slack
        delivered = (carry & (near_d <= r)).any(axis=1) & live[:, None]
        deliverer = (carry & delivered[:, None, :]).any(axis=2)
        # Pickups: an empty cab with room passing a waiting pickup it is allocated to.
        near_p = dynamics.segment_point_distance(p0, p1, state["task"])
        room = state["load"][:, :, None] + self._weight <= self._cap[:, None] + 1e-12
        eligible = (
            (near_p <= r)
            & room
            & ~was_carrying[:, :, None]
            & (status == WAITING)[:, None, :]
            & live[:, None, None]
        )
        if self.smdp:
            eligible &= state["alloc"][:, :, None] == self._task_ids
        picker = np.full((b, p.m), -1, np.int64)
        if eligible.any():
            # C2: at most one fare per cab and one cab per fare, nearest pairs first.
            gap = np.where(eligible, near_p, np.inf)
            bi = np.arange(b)
            for _ in range(min(p.n, p.m)):
                i, j = np.divmod(gap.reshape(b, -1).argmin(axis=1), p.m)
                ok = np.isfinite(gap[bi, i, j])
                picker[bi[ok], j[ok]] = i[ok]
                gap[bi[ok], i[ok], :] = np.inf
                gap[bi[ok], :, j[ok]] = np.inf
        picked = picker >= 0
        picked_by = picked[:, None, :] & (picker[:, None, :] == self._agent_ids[:, None])
        load = state["load"] - (carry & delivered[:, None, :]) @ self._weight
        load = load + picked_by @ self._weight
        state["load"] = np.where(np.abs(load) < 1e-12, 0.0, load)
        state["status"] = np.where(delivered, DELIVERED, np.where(picked, CARRIED, status))
        state["carrier"] = np.where(picked, picker, carrier)
        state["done"] = state["done"] | delivered  # C6, C7: never cleared
        picker_any = picked_by.any(axis=2)
        if not self.smdp:
            # No options in the MDP view: alloc mirrors what each cab carries.
            new = (picked_by.argmax(axis=2) + 1) * picker_any
            alloc = np.where(deliverer, 0, state["alloc"])
            state["alloc"] = np.where(picker_any, new, alloc)
        return deliverer | picker_any

    def event_fraction(self, state, p0, p1, live):
        # The option-ending events of update_tasks: a carrier reaching its destination (C4,
        # which also reveals nothing new) and an allocated empty cab with room reaching its
        # waiting fare's pickup (C5 reveals the destination then).
        r = self.done_radius
        carry = self._carry(state)
        f_d = np.where(carry, segment_entry_fraction(p0, p1, state["dest"], r), np.inf)
        room = state["load"][:, :, None] + self._weight <= self._cap[:, None] + 1e-12
        eligible = (
            room
            & ~carry.any(axis=2)[:, :, None]
            & (state["status"] == WAITING)[:, None, :]
            & (state["alloc"][:, :, None] == self._task_ids)
        )
        f_p = np.where(eligible, segment_entry_fraction(p0, p1, state["task"], r), np.inf)
        return np.minimum(f_d.min(axis=2), f_p.min(axis=2))

    # -- costs -----------------------------------------------------------------------------------
    def _legs(self, state: Batch):
        """Distances of each pair's legs (B, n, m): lead (finish own delivery), approach
        (to P_j) and trip (P_j to E_j, or the carrier's remaining way to D_j), with the
        masks trip_known (after pickup) and infeasible (C4, capacity)."""
        pos, pick = state["pos"], state["task"]
        status = state["status"]
        carry = self._carry(state)
        carrying = carry.any(axis=2)
        own = carry.argmax(axis=2)
        rows = np.arange(len(own))[:, None]
        own_dest = state["dest"][rows, own]
        lead = np.where(carrying, self._metric(own_dest - pos), 0.0)  # (B, n)
        origin = np.where(carrying[..., None], own_dest, pos)
        approach = self._metric_pairs(origin, pick)
        est_trip = self._metric(state["est"] - pick)  # (B, m): C5, the estimate until pickup
        remaining = self._metric_pairs(pos, state["dest"])
        waiting = (status == WAITING)[:, None, :]
        lead = np.where(waiting, lead[..., None], 0.0)
        approach = np.where(waiting, approach, 0.0)
        trip = np.where(waiting, est_trip[:, None, :], np.where(carry, remaining, 0.0))
        infeasible = (waiting & ~self._can_carry) | ((status == CARRIED)[:, None, :] & ~carry)
        return lead, approach, trip, carry, infeasible

    def cost_parts(self, state):
        lead, approach, trip, known, infeasible = self._legs(state)
        if self.nyc is not None:
            return self.nyc.cost_parts(
                approach,
                trip,
                known,
                self.current_speed_mph(state),
                state["hour"],
                lead,
                infeasible,
            )
        speed = self._speed(state)
        speed = speed[..., None] if isinstance(speed, np.ndarray) else speed
        return CostParts(
            joint_spatial=(lead + approach) / speed,
            joint_temporal=trip / speed,
            joint_parameter=np.where(infeasible, np.inf, 0.0),
        )

    def cost_reference(self):
        p = self.params
        span = 2 * p.w if p.agent in ("grid", "taxi") else np.sqrt(2) * p.w
        # Approach plus trip across the world; slower (traffic) costs take the top level.
        if self.nyc is not None:
            return 2 * span * self.nyc.moving_per_m
        return 2 * span / p.v

    def levels(self, state):
        """Discretised cost entries (B, n*m), as FleetProblem.levels (no task pairs)."""
        p = self.params
        cost = self.cost_matrix(state)
        if self.nyc is not None:
            # The fixed costs are equal for every pair: bin the part that tells pairs apart.
            cost = cost - self.nyc.fixed_cost
        lv = discretise(cost, state["done"], p.c, p.cost_scale, self.cost_reference())
        return lv.reshape(len(lv), -1)

    # -- rewards ---------------------------------------------------------------------------------
    def step_reward(self, state, moved, goal_now):
        p = self.params
        travelling = moved > 0.0
        if self.smdp:
            travelling = travelling | (state["alloc"] > 0)
        seconds = p.dt * travelling.sum(axis=1)
        return p.r_time * seconds + np.where(goal_now, p.r_goal, 0.0)

    def constraint_reward(self, state):
        p = self.params
        if not self.smdp or (p.r_nloiter == 0.0 and p.r_ndualalloc == 0.0):
            return np.zeros(len(state))
        waiting = state["status"] == WAITING
        on = (state["alloc"][:, :, None] == self._task_ids) & waiting[:, None, :]
        counts = on.sum(axis=1)
        unserved = (waiting & (counts == 0)).any(axis=1)
        idle = ((state["alloc"] == 0) & ~self._locked(state)).any(axis=1)
        dual = (counts > 1).any(axis=1)
        return np.where(idle & unserved, p.r_nloiter, 0.0) + np.where(dual, p.r_ndualalloc, 0.0)

    # -- metrics ---------------------------------------------------------------------------------
    def episode_metrics(self, state):
        """Fleet metrics plus ``delivered`` (fares done) and, for cost_model nyc, ``fare``:
        the dollars of the delivered trips, r_f + A.1.3 on d(P_j, D_j) each."""
        out = super().episode_metrics(state)
        done = state["done"]
        out["delivered"] = done.sum(axis=1).astype(np.float64)
        if self.nyc is not None:
            trip = self._metric(state["dest"] - state["task"])
            per = self.nyc.r_f + self.nyc.realised_trip_cost(trip)
            out["fare"] = np.where(done, per, 0.0).sum(axis=1)
        return out
