"""The New York taxi cost model of Example 1 and Appendix A.1.

Every cost is in US dollars. Inputs are SI (distances in metres, times in seconds, the
time of day in hours); the thesis's rates are stated in miles, minutes and mph, and are
converted once here (``*_per_m`` properties) so no caller has to.

Cost of agent (cab) i for task (fare) j, Eq. 2.4 with Eq. 2.6-2.8:

  f^i  = w_m + w_c                                   licence + cab (Eq. 2.6)
  f^j  = -r_f  (+ r_p during the 16-20 h peak)        pickup fare (Eq. 2.7), peak surcharge
  f^ij = c_iP + E[d(P,D)/v_T] r_t p_T + E[d(P,D)] r_d p_M      before pickup (A.1.2)
       = d(P,D) r_t / v_T + d(P,D) r_d                           after pickup (A.1.3)

where c_iP is the cost of reaching the pickup at the cab's current, already sampled, speed
v: d(i,P) r_t / v_T in traffic (v < v_T), d(i,P) r_d when moving. Signs follow Eq. 2.6-2.8
literally: metered distance and time enter f^ij as positive costs (the value of the cab's
time), the pickup fare enters f^j as a negative cost.

Traffic model (the thesis says only "p(v|t) ~ Poi(t)"; this is the concrete choice): the
moving speed in whole mph is Poisson distributed with a time-of-day mean

  lambda(t) = v_M * s(t),  s(t) = clip(1 - a_am g(t; 8.5 h) - a_pm g(t; 18 h), s_min, 1),

g a Gaussian bump of width ``rush_width`` hours on the 24 h circle, so the mean speed
falls from v_M at night to about a quarter of it in the evening peak. Then p_T(t) =
P(V < v_T | t) is the Poisson CDF at ceil(v_T) - 1 and p_M = 1 - p_T. A simulator
resamples every cab's speed every ``interval`` seconds and holds it in between (A.1.2).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from gpp.costs import CostParts
from gpp.params import ParamError, check_value, param

METRES_PER_MILE = 1609.344
MPS_PER_MPH = METRES_PER_MILE / 3600.0  # 0.44704 m/s in one mph
SECONDS_PER_MINUTE = 60.0


def _circular_bump(hour: np.ndarray, centre: float, width: float) -> np.ndarray:
    # Distance on the 24 h clock, so the profile is continuous through midnight.
    d = (np.asarray(hour, dtype=np.float64) - centre + 12.0) % 24.0 - 12.0
    return np.exp(-0.5 * (d / width) ** 2)


@dataclass(frozen=True)
class NycCostModel:
    """Example 1's rates and fixed costs with a time-of-day traffic model (module docs)."""

    r_f: float = param(2.50, "fixed pickup fare ($)", lo=0.0, hi=1e6)
    r_d: float = param(2.00, "moving rate ($/mile), charged when v >= v_T", lo=0.0, hi=1e6)
    r_t: float = param(0.40, "stopped/traffic rate ($/min), charged when v < v_T", lo=0.0, hi=1e6)
    r_p: float = param(1.00, "peak surcharge ($) for 16 h < t < 20 h", lo=0.0, hi=1e6)
    v_T: float = param(6.0, "traffic velocity (mph)", lo=0.0, hi=60.0, lo_open=True)
    v_M: float = param(30.0, "free (night-time mean) velocity (mph)", lo=6.0, hi=60.0, lo_open=True)
    w_m: float = param(1_000_000.0, "cab licence (medallion) cost ($)", lo=0.0, hi=1e9)
    w_c: float = param(20_000.0, "cab cost ($)", lo=0.0, hi=1e9)
    p_fail: float = param(0.01, "random cab motion probability (Example 1)", lo=0.0, hi=1.0)
    interval: float = param(300.0, "H: seconds between speed resamples", lo=1.0, hi=86400.0)
    am_dip: float = param(
        0.70, "morning rush: fractional drop of the mean speed at 8.5 h", lo=0.0, hi=1.0
    )
    pm_dip: float = param(
        0.75, "evening rush: fractional drop of the mean speed at 18 h", lo=0.0, hi=1.0
    )
    rush_width: float = param(
        1.5, "standard deviation of each rush hour (h)", lo=0.0, hi=24.0, lo_open=True
    )
    min_factor: float = param(
        0.1, "floor of the mean-speed factor s(t)", lo=0.0, hi=1.0, lo_open=True
    )

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            check_value(f.name, getattr(self, f.name), f.metadata)
        if self.v_M <= self.v_T:
            raise ParamError(
                f"parameter 'v_M' = {self.v_M:g} must exceed the traffic velocity "
                f"v_T = {self.v_T:g} mph: must be in (v_T, 60]"
            )

    # -- unit conversions ------------------------------------------------------------------
    @property
    def traffic_per_m(self) -> float:
        """r_t / v_T in $/m: the cost of one metre driven at the traffic velocity."""
        return (self.r_t / SECONDS_PER_MINUTE) / (self.v_T * MPS_PER_MPH)

    @property
    def moving_per_m(self) -> float:
        """r_d in $/m."""
        return self.r_d / METRES_PER_MILE

    @property
    def fixed_cost(self) -> float:
        """f^i + f^j without the surcharge: w_m + w_c - r_f, the same for every pair."""
        return self.w_m + self.w_c - self.r_f

    # -- traffic model ---------------------------------------------------------------------
    def speed_factor(self, hour: np.ndarray) -> np.ndarray:
        """s(t): mean moving speed as a fraction of v_M at time of day ``hour`` (h)."""
        dip = self.am_dip * _circular_bump(hour, 8.5, self.rush_width) + self.pm_dip * (
            _circular_bump(hour, 18.0, self.rush_width)
        )
        return np.clip(1.0 - dip, self.min_factor, 1.0)

    def mean_speed_mph(self, hour: np.ndarray) -> np.ndarray:
        """lambda(t) = v_M s(t): the Poisson mean of the moving speed (mph)."""
        return self.v_M * self.speed_factor(hour)

    def p_traffic(self, hour: np.ndarray) -> np.ndarray:
        """p_T(t) = P(V < v_T | t) for V ~ Poisson(lambda(t)) in whole mph."""
        lam = self.mean_speed_mph(hour)
        top = math.ceil(self.v_T) - 1  # V < v_T  <=>  V <= ceil(v_T) - 1 for integer V
        term = np.exp(-lam)
        total = term.copy()
        for k in range(1, top + 1):
            term = term * lam / k
            total = total + term
        return total

    def p_moving(self, hour: np.ndarray) -> np.ndarray:
        """p_M(t) = 1 - p_T(t)."""
        return 1.0 - self.p_traffic(hour)

    def sample_speed_mph(
        self, rng: np.random.Generator, hour: np.ndarray, shape: tuple[int, ...]
    ) -> np.ndarray:
        """Draw speeds (mph, int64) of shape ``shape`` whose trailing dimensions broadcast
        against ``hour``."""
        return rng.poisson(np.broadcast_to(self.mean_speed_mph(hour), shape)).astype(np.int64)

    def in_peak(self, hour: np.ndarray) -> np.ndarray:
        """The r_p surcharge applies strictly inside 16 h < t < 20 h."""
        hour = np.asarray(hour, dtype=np.float64)
        return (hour > 16.0) & (hour < 20.0)

    # -- costs (distances in metres) -------------------------------------------------------
    def approach_cost(self, dist_m: np.ndarray, speed_mph: np.ndarray) -> np.ndarray:
        """c_iP at the cab's current speed: traffic rate if speed < v_T, else moving rate."""
        rate = np.where(np.asarray(speed_mph) < self.v_T, self.traffic_per_m, self.moving_per_m)
        return np.asarray(dist_m, dtype=np.float64) * rate

    def expected_trip_cost(self, est_dist_m: np.ndarray, hour: np.ndarray) -> np.ndarray:
        """E[d/v_T] r_t p_T + E[d] r_d p_M with E[d(P,D)] given by the estimate (A.1.2).

        ``hour`` must broadcast against ``est_dist_m``.
        """
        p_t = self.p_traffic(hour)
        d = np.asarray(est_dist_m, dtype=np.float64)
        return d * (self.traffic_per_m * p_t + self.moving_per_m * (1.0 - p_t))

    def realised_trip_cost(self, dist_m: np.ndarray) -> np.ndarray:
        """d r_t / v_T + d r_d once the destination is known (A.1.3)."""
        return np.asarray(dist_m, dtype=np.float64) * (self.traffic_per_m + self.moving_per_m)

    def expected_cost(
        self,
        approach_m: np.ndarray,
        est_trip_m: np.ndarray,
        speed_mph: np.ndarray,
        hour: np.ndarray,
    ) -> np.ndarray:
        """f^ij before pickup: c_iP + expected trip cost (A.1.2)."""
        return self.approach_cost(approach_m, speed_mph) + self.expected_trip_cost(est_trip_m, hour)

    def agent_cost(self) -> float:
        """f^i = w_m + w_c (Eq. 2.6)."""
        return self.w_m + self.w_c

    def task_cost(self, hour: np.ndarray) -> np.ndarray:
        """f^j = -r_f plus the peak surcharge r_p inside 16-20 h (Eq. 2.7, Example 1)."""
        return -self.r_f + self.r_p * self.in_peak(hour)

    def cost_parts(
        self,
        approach_m: np.ndarray,
        trip_m: np.ndarray,
        trip_known: np.ndarray,
        speed_mph: np.ndarray,
        hour: np.ndarray,
        lead_m: np.ndarray | float = 0.0,
        infeasible: np.ndarray | None = None,
    ) -> CostParts:
        """Eq. 4.1-4.4 parts for a batch.

        approach_m (B, n, m)   distance from where the cab starts its approach to pickup P_j
        trip_m (B, n, m)       trip distance: the estimate d(P,E) before pickup, the true
                               (remaining) d(., D) after it
        trip_known (B, n, m)   True after pickup: the trip is priced by A.1.3, else A.1.2
        speed_mph (B, n)       each cab's current sampled speed
        hour (B,)              time of day
        lead_m                 a delivery leg the cab must finish first (priced by A.1.3)
        infeasible (B, n, m)   pairs that can never happen: infinite parameter cost

        Joint spatial = lead + approach, joint temporal = trip, joint parameter = 0 or inf;
        agent P = w_m + w_c; task P = -r_f and task T = the peak surcharge.
        """
        hour = np.asarray(hour, dtype=np.float64)
        b, n, m = np.shape(approach_m)
        spatial = self.realised_trip_cost(lead_m) + self.approach_cost(
            approach_m, np.asarray(speed_mph)[..., None]
        )
        temporal = np.where(
            trip_known,
            self.realised_trip_cost(trip_m),
            self.expected_trip_cost(trip_m, hour[:, None, None]),
        )
        parameter = 0.0 if infeasible is None else np.where(infeasible, np.inf, 0.0)
        peak = self.r_p * self.in_peak(hour)
        return CostParts(
            joint_spatial=spatial,
            joint_temporal=temporal,
            joint_parameter=parameter,
            agent={"P": np.full((b, n), self.agent_cost())},
            task={"P": np.full((b, m), -self.r_f), "T": np.repeat(peak[:, None], m, axis=1)},
        )
