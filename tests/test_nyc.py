"""Tests of the Example 1 NYC cost model against hand-computed numbers, and of its use as
the taxi problem's cost model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gpp.nyc import METRES_PER_MILE, MPS_PER_MPH, NycCostModel
from gpp.params import ParamError
from gpp.problems import make
from gpp.problems.base import Batch
from gpp.problems.taxi import CARRIED, WAITING, Taxi

MILE = 1609.344


def lv(prob: Taxi, s: Batch) -> np.ndarray:
    """The first episode's cost levels as an (n, m) matrix."""
    return prob.levels(s)[0].reshape(prob.n_agents, prob.n_tasks)


def poisson_cdf(k: int, lam: float) -> float:
    return sum(math.exp(-lam) * lam**i / math.factorial(i) for i in range(k + 1))


def test_units():
    assert METRES_PER_MILE == MILE and MPS_PER_MPH == pytest.approx(0.44704)
    model = NycCostModel()
    # r_t / v_T: a mile at 6 mph takes 10 min at $0.40/min = $4.
    assert model.traffic_per_m * MILE == pytest.approx(4.0)
    assert model.moving_per_m * MILE == pytest.approx(2.0)


def test_realised_cost_after_pickup():
    model = NycCostModel()
    # A.1.3 on a 1 mile trip: 1 mi / 6 mph = 1/6 h = 10 min; 10 * 0.40 + 1 * 2 = $6.
    assert model.realised_trip_cost(MILE) == pytest.approx(10 * 0.40 + 2.0)
    # 3 km: (3000 / 1609.344) mi * ($2 + 60/6 min * $0.40).
    assert model.realised_trip_cost(np.array([3000.0, 0.0])).tolist() == pytest.approx(
        [3000 / MILE * 6.0, 0.0]
    )


def test_fixed_costs_and_peak_surcharge():
    model = NycCostModel()
    assert model.agent_cost() == 1_020_000.0  # Eq. 2.6: licence + cab
    hours = np.array([3.0, 15.99, 16.0, 16.01, 18.0, 19.99, 20.0, 23.0])
    # Eq. 2.7 f^j = -r_f, plus r_p = $1 strictly inside 16 h < t < 20 h.
    expected = [-2.5, -2.5, -2.5, -1.5, -1.5, -1.5, -2.5, -2.5]
    assert model.task_cost(hours).tolist() == pytest.approx(expected)
    assert model.fixed_cost == 1_020_000.0 - 2.5


def test_traffic_probability_by_hand():
    model = NycCostModel(v_M=30.0)
    hour = 18.0
    # s(18) = 1 - 0.70 exp(-(9.5/1.5)^2 / 2) - 0.75 exp(0) = 0.25 (the morning bump adds
    # ~1.4e-9): lambda = 7.5 mph. p_T = P(V < 6) = P(V <= 5) for V ~ Poi(7.5).
    lam = 30.0 * (1 - 0.70 * math.exp(-0.5 * (9.5 / 1.5) ** 2) - 0.75)
    assert float(model.mean_speed_mph(hour)) == pytest.approx(lam)
    p_t = poisson_cdf(5, lam)
    assert p_t == pytest.approx(0.2414, abs=1e-4)
    assert float(model.p_traffic(hour)) == pytest.approx(p_t, rel=1e-12)
    assert float(model.p_moving(hour)) == pytest.approx(1 - p_t, rel=1e-12)
    # At 3 am the mean is the free velocity: traffic is practically absent.
    assert float(model.p_traffic(3.0)) < 1e-7
    # The profile is continuous through midnight.
    assert float(model.mean_speed_mph(23.9999)) == pytest.approx(
        float(model.mean_speed_mph(0.0)), abs=1e-3
    )


def test_expected_cost_before_pickup_by_hand():
    model = NycCostModel(v_M=30.0)
    hour = 18.0
    lam = 30.0 * (1 - 0.70 * math.exp(-0.5 * (9.5 / 1.5) ** 2) - 0.75)
    p_t = poisson_cdf(5, lam)
    d_ip, d_pe = 2000.0, 3000.0
    trip = d_pe / MILE * (4.0 * p_t + 2.0 * (1 - p_t))
    # Moving at 20 mph, the approach costs $2/mile; stuck at 4 mph it costs $4/mile.
    moving = d_ip / MILE * 2.0 + trip
    stuck = d_ip / MILE * 4.0 + trip
    got = model.expected_cost(np.array([d_ip, d_ip]), d_pe, np.array([20.0, 4.0]), hour)
    assert got.tolist() == pytest.approx([moving, stuck], rel=1e-12)
    # At 3 am p_T is ~0: the expected trip is priced at the moving rate.
    assert float(model.expected_trip_cost(d_pe, 3.0)) == pytest.approx(d_pe / MILE * 2.0)


def test_speed_samples_follow_the_poisson_model():
    model = NycCostModel(v_M=30.0)
    rng = np.random.default_rng(0)
    v = model.sample_speed_mph(rng, np.array([18.0, 3.0]), (100_000, 2))
    assert v.dtype == np.int64
    assert v[:, 0].mean() == pytest.approx(float(model.mean_speed_mph(18.0)), rel=0.01)
    assert (v[:, 0] < 6).mean() == pytest.approx(float(model.p_traffic(18.0)), abs=0.005)
    again = model.sample_speed_mph(np.random.default_rng(0), np.array([18.0, 3.0]), (100_000, 2))
    assert np.array_equal(v, again)


def test_cost_parts_sum_by_hand():
    model = NycCostModel(v_M=30.0)
    approach = np.array([[[1000.0, 0.0]]])
    trip = np.array([[[2000.0, 500.0]]])
    known = np.array([[[False, True]]])
    parts = model.cost_parts(
        approach,
        trip,
        known,
        np.array([[10.0]]),
        np.array([17.0]),
        infeasible=np.array([[[False, False]]]),
    )
    p_t = float(model.p_traffic(17.0))
    c = parts.matrix()[0, 0]
    fixed = 1_020_000.0 - 2.5 + 1.0  # agent, task, peak surcharge at 17 h
    assert c[0] == pytest.approx(
        1000 / MILE * 2 + 2000 / MILE * (4 * p_t + 2 * (1 - p_t)) + fixed, rel=1e-14
    )
    assert c[1] == pytest.approx(500 / MILE * 6 + fixed, rel=1e-14)
    inf = model.cost_parts(
        approach,
        trip,
        known,
        np.array([[10.0]]),
        np.array([17.0]),
        infeasible=np.array([[[True, False]]]),
    )
    assert inf.matrix()[0, 0, 0] == np.inf


@pytest.mark.parametrize(
    "overrides, name",
    [
        ({"v_M": 70.0}, "'v_M'"),
        ({"v_M": 6.0}, "'v_M'"),
        ({"v_M": 10.0, "v_T": 12.0}, "'v_M'"),
        ({"r_f": -1.0}, "'r_f'"),
        ({"interval": 0.0}, "'interval'"),
    ],
)
def test_model_parameter_errors(overrides, name):
    with pytest.raises(ParamError, match=name):
        NycCostModel(**overrides)


# -- the taxi problem with cost_model="nyc" ------------------------------------------------------
def nyc_taxi(**kw):
    prob = make("taxi", cost_model="nyc", p_fail=0.0, **kw)
    s = prob.reset(np.random.default_rng(0), 1)
    s["pos"] = np.array([[[0.0, 0.0], [4000.0, 0.0]]])
    s["task"] = np.array([[[3000.0, 4000.0], [4000.0, 500.0], [100.0, 100.0]]])
    s["est"] = np.array([[[3000.0, 5000.0], [4000.0, 500.0], [100.0, 100.0]]])
    s["dest"] = np.array([[[0.0, 4000.0], [4000.0, 4000.0], [100.0, 100.0]]])
    s["hour"] = np.array([18.0])
    return prob, s


def test_taxi_nyc_costs_match_the_model():
    prob, s = nyc_taxi()
    model = prob.nyc
    assert model.v_M == pytest.approx(15.0 / 0.44704)
    speed = prob.current_speed_mph(s)[0]
    c = prob.cost_matrix(s)[0]
    p_t = float(model.p_traffic(18.0))
    rate = np.where(speed < 6, 4.0, 2.0) / MILE
    fixed = 1_020_000.0 - 2.5 + 1.0
    # Before pickup: approach at the current rate + expected trip on the ESTIMATE (1000 m).
    assert c[0, 0] == pytest.approx(
        5000 * rate[0] + 1000 / MILE * (4 * p_t + 2 * (1 - p_t)) + fixed, rel=1e-12
    )
    before = prob.observe(s)
    s["dest"] = s["dest"] + 300.0  # hidden: nothing observable changes
    assert prob.observe(s) == before and prob.cost_matrix(s)[0, 0, 0] == c[0, 0]
    # Carried by cab 0 from P0: the realised remaining leg to the true destination.
    s["status"][0, 0], s["carrier"][0, 0], s["load"][0, 0] = CARRIED, 0, 1.0
    s["pos"][0, 0] = [3000.0, 4000.0]
    remaining = math.hypot(3000 - 300, 4000 - 4300)
    assert prob.cost_matrix(s)[0, 0, 0] == pytest.approx(remaining / MILE * 6 + fixed)
    assert prob.cost_matrix(s)[0, 1, 0] == np.inf
    # The fixed million-dollar parts do not swamp the bins: levels follow the variable part.
    # Cab 1 -> P2 (E2 = P2) is hypot(3900, 100) m; bins of 2 * sqrt(2) w r_d / (c - 1).
    var = math.hypot(3900, 100) * rate[1] + 1.0
    width = 2 * math.sqrt(2) * 5000 * 2.0 / MILE / 2
    assert lv(prob, s)[1, 2] == 1 + min(int(var // width), 1)
    assert lv(prob, s)[1, 0] == prob.params.c - 1


def test_taxi_nyc_speeds_are_resampled_every_interval():
    prob, s = nyc_taxi(speed_interval=300.0)
    assert s["speed"].shape == (1, 288, 2)
    table = s["speed"][0].astype(float)
    # 18:00 is the start of interval 216; the cab drives at that interval's sampled speed.
    assert prob.current_speed_mph(s)[0].tolist() == table[216].tolist()
    s["hour"] = np.array([18.0 + 299.0 / 3600.0])
    assert prob.current_speed_mph(s)[0].tolist() == table[216].tolist()
    s["hour"] = np.array([18.0 + 300.5 / 3600.0])
    assert prob.current_speed_mph(s)[0].tolist() == table[217].tolist()
    s["hour"] = np.array([12.0])
    s["alloc"] = np.array([[1, 0]])
    prob.decide(
        s, prob.options.encode(np.array([[1, 0]])), np.random.default_rng(0), budget=np.array([1])
    )
    assert s["dist"][0, 0] == pytest.approx(table[144, 0] * 0.44704 * 10.0)
    assert s["status"][0, 0] == WAITING
