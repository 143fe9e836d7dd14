"""Tests of the taxi problem (Example 7): rules C1-C7 on hand-built states, hidden
destinations, capacity, loiter vs noloiter, rewards, seeding and the greedy policy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gpp.params import ParamError
from gpp.problems import make
from gpp.problems.base import Batch
from gpp.problems.taxi import CARRIED, DELIVERED, WAITING, Taxi


def hand(
    prob: Taxi,
    pos: list,
    pick: list,
    dest: list,
    est: list | None = None,
    *,
    status: list | None = None,
    carrier: list | None = None,
    alloc: list | None = None,
    hour: float = 12.0,
) -> Batch:
    """A one-episode batch with every array set by hand (loads follow from the carriers)."""
    n, m = prob.n_agents, prob.n_tasks
    s = prob.reset(np.random.default_rng(0), 1)
    s["pos"] = np.array(pos, float).reshape(1, n, 2)
    s["heading"] = np.zeros((1, n))
    s["task"] = np.array(pick, float).reshape(1, m, 2)
    s["dest"] = np.array(dest, float).reshape(1, m, 2)
    s["est"] = np.array(dest if est is None else est, float).reshape(1, m, 2)
    st = np.array(status if status is not None else [WAITING] * m, np.int64).reshape(1, m)
    car = np.array(carrier if carrier is not None else [-1] * m, np.int64).reshape(1, m)
    s["status"], s["carrier"], s["done"] = st, car, st == DELIVERED
    load = np.zeros((1, n))
    for j in range(m):
        if st[0, j] == CARRIED:
            load[0, car[0, j]] += prob.params.weight[j]
    s["load"] = load
    s["alloc"] = np.array(alloc if alloc is not None else [0] * n, np.int64).reshape(1, n)
    s["hour"] = np.full(1, hour)
    return s


def lv(prob: Taxi, s: Batch) -> np.ndarray:
    """The first episode's cost levels as an (n, m) matrix."""
    return prob.levels(s)[0].reshape(prob.n_agents, prob.n_tasks)


def option(prob: Taxi, alloc: list[int]) -> np.ndarray:
    return prob.options.encode(np.array([alloc]))


def rollout(prob: Taxi, seed: int, batch: int) -> tuple[Batch, np.ndarray]:
    """Greedy episodes to the end; returns the final states and the undiscounted returns."""
    rng = np.random.default_rng(seed)
    s = prob.reset(rng, batch)
    ret = np.zeros(batch)
    while not (prob.done(s) | (s["t"] >= prob.t_max)).all():
        ret += prob.decide(s, prob.greedy(s), rng).reward
    return s, ret


# -- parameters -------------------------------------------------------------------------------
def test_defaults_are_example_7():
    p = make("taxi").params
    assert (p.n, p.m, p.c, p.w, p.v, p.p_fail) == (2, 3, 3, 5000.0, 15.0, 0.05)
    assert (p.r_goal, p.r_time, p.variant, p.cost_model) == (3.0, -0.01, "loiter", "time")
    assert p.agent == "line" and p.capacity == (1.0, 1.0) and p.weight == (1.0, 1.0, 1.0)
    assert make("taxi", variant="noloiter").params.agent == "uav"
    assert make("taxi", capacity="1,2", weight=[2, 1, 1]).params.capacity == (1.0, 2.0)


@pytest.mark.parametrize(
    "overrides, name",
    [
        ({"variant": "hover"}, "'variant'"),
        ({"v": 0.0}, "'v'"),
        ({"sigma": -1.0}, "'sigma'"),
        ({"weight": 2.0}, "'weight'"),  # every fare heavier than every cab
        ({"capacity": "1,2", "weight": "1,3,1"}, "'weight'"),  # one fare nobody can carry
        ({"capacity": "1,2,3"}, "'capacity'"),  # three capacities for two cabs
        ({"capacity": 0}, "'capacity'"),
        ({"variant": "noloiter", "agent": "line"}, "'agent'"),
        ({"variant": "loiter", "agent": "uav"}, "'agent'"),
        ({"cost_model": "nyc", "v": 30.0}, "'v'"),  # 67 mph, beyond Example 1's 60 mph
        ({"done_radius": 6000.0}, "'done_radius'"),
        ({"speed_interval": 10.0}, "'speed_interval'"),
    ],
)
def test_parameter_errors_name_the_parameter(overrides, name):
    with pytest.raises(ParamError, match=name):
        make("taxi", **overrides)


# -- costs and C1, C5 ----------------------------------------------------------------------------
def test_time_costs_by_hand_use_the_estimate_before_pickup():
    prob = make("taxi", p_fail=0.0)
    pos = [[0, 0], [1000, 0]]
    pick = [[3000, 4000], [0, 300], [4000, 4000]]
    est = [[3000, 5500], [0, 300], [4000, 4000]]
    dest = [[4000, 1000], [200, 300], [4000, 4500]]
    s = hand(prob, pos, pick, dest, est)
    c = prob.cost_matrix(s)[0]
    # agent 0 -> P0 is a 3-4-5 triangle: 5000 m at 15 m/s, then 1500 m to the estimate.
    assert c[0, 0] == pytest.approx(5000 / 15 + 1500 / 15)
    assert c[1, 0] == pytest.approx(math.hypot(2000, 4000) / 15 + 100.0)
    assert c[0, 1] == pytest.approx(300 / 15)
    # C1: every waiting fare is priced (finitely) for every cab.
    assert np.isfinite(c).all()
    # Absolute bins of width 2*sqrt(2)*w/v/(c-1) = 942.8 s: 433 s is level 1.
    assert lv(prob, s)[0, 0] == 1
    # C5: the true destination is hidden before pickup: moving it changes nothing observable.
    before = prob.observe(s)
    s["dest"] = s["dest"] + 700.0
    assert prob.observe(s) == before
    np.testing.assert_array_equal(prob.cost_matrix(s)[0], c)
    # ... whereas moving a pickup (known to all, C1) changes every cab's cost.
    s["task"][0, 0] = [0, 0]
    assert (prob.cost_matrix(s)[0, :, 0] != c[:, 0]).all()


def test_destination_revealed_at_pickup():
    prob = make("taxi", time="stepped", p_fail=0.0)
    pos = [[0, 0], [4000, 4000]]
    pick = [[100, 0], [2000, 2000], [3000, 3000]]
    est = [[100, 3000], [2000, 2000], [3000, 3000]]
    dest = [[2100, 0], [2500, 2000], [3000, 3500]]
    s = hand(prob, pos, pick, dest, est, alloc=[1, 0])
    d = prob.decide(s, option(prob, [1, 0]), np.random.default_rng(1))
    # The pickup is 100 m away and the done radius 100 m: picked up in the first step.
    assert d.duration[0] == 1 and s["status"][0, 0] == CARRIED and s["carrier"][0, 0] == 0
    c = prob.cost_matrix(s)[0]
    # C5: now the carrier's cost is the time left to the TRUE destination (not the estimate).
    left = math.hypot(*(np.array([2100.0, 0.0]) - s["pos"][0, 0]))
    assert c[0, 0] == pytest.approx(left / 15)
    assert c[1, 0] == np.inf  # C4: nobody else can finish it
    s["dest"][0, 0] = [100, 1000]
    assert prob.cost_matrix(s)[0, 0, 0] == pytest.approx(1000 / 15)


def test_carrier_prices_other_fares_after_its_delivery():
    prob = make("taxi", p_fail=0.0)
    pos = [[0, 0], [5000, 5000]]
    pick = [[0, 0], [3000, 3000], [5000, 0]]
    est = [[0, 0], [3000, 3600], [5000, 0]]
    dest = [[0, 3000], [0, 0], [5000, 0]]
    s = hand(
        prob,
        pos,
        pick,
        dest,
        est,
        status=[CARRIED, WAITING, WAITING],
        carrier=[0, -1, -1],
        alloc=[1, 0],
    )
    c = prob.cost_matrix(s)[0]
    # Cab 0 first finishes its trip (3000 m), then D0 -> P1 (3000 m) and P1 -> E1 (600 m).
    assert c[0, 1] == pytest.approx((3000 + 3000 + 600) / 15)
    assert c[0, 0] == pytest.approx(3000 / 15)
    assert c[1, 1] == pytest.approx((math.hypot(2000, 2000) + 600) / 15)


def test_greedy_never_allocates_two_cabs_to_one_fare():
    prob = make("taxi", n=3, m=4)
    s = prob.reset(np.random.default_rng(2), 500)
    alloc = prob.greedy_allocation(s)
    for j in range(1, 5):
        assert ((alloc == j).sum(axis=1) <= 1).all()
    assert (alloc > 0).all()  # three cabs, four fares: nobody idles


# -- C2, C3, C4: pickup by the allocated cab, locked until delivery, only the carrier delivers
def test_pickup_needs_the_allocated_cab():
    prob = make("taxi", time="stepped", p_fail=0.0)
    pos = [[2000, 0], [1000, 1000]]  # cab 1 sits right on P0 but is not allocated to it
    pick = [[1000, 1000], [4000, 4000], [4500, 4500]]
    s = hand(prob, pos, pick, pick)
    d = prob.decide(s, option(prob, [1, 0]), np.random.default_rng(0))
    assert s["status"][0, 0] == CARRIED and s["carrier"][0, 0] == 0
    # cab 0 covers hypot(1000, 1000) = 1414 m at 150 m/step: within 100 m after 9 steps.
    assert d.duration[0] == 9
    assert s["dist"][0, 1] == 0.0


def test_carrier_is_locked_goes_straight_and_carries_one_fare():
    # Capacity 2 so that room is not the reason the carrier leaves P1 alone (C2, C3).
    prob = make("taxi", time="stepped", p_fail=0.0, capacity=2)
    pos = [[0, 0], [5000, 5000]]
    pick = [[0, 0], [1500, 0], [5000, 0]]  # P1 lies on the way from P0 to D0
    dest = [[3000, 0], [1500, 3000], [5000, 5000]]
    s = hand(
        prob, pos, pick, dest, status=[CARRIED, WAITING, WAITING], carrier=[0, -1, -1], alloc=[1, 0]
    )
    assert prob.free_task_mask(s)[0].tolist() == [False, True, True]
    # Ask cab 0 for fare 1 and cab 1 for the carried fare 0: both requests are overridden.
    d = prob.decide(s, option(prob, [2, 1]), np.random.default_rng(0))
    # C3: it drove straight to D0 (3000 m at 150 m/step: inside the radius after 20 steps),
    # passing P1 without picking it up (C2), and delivered (the option's event).
    assert d.duration[0] == 20
    assert s["status"][0].tolist() == [DELIVERED, WAITING, WAITING]
    assert s["pos"][0, 0, 1] == 0.0 and s["dist"][0, 0] == pytest.approx(3000.0)
    assert s["dist"][0, 1] == 0.0  # cab 1's allocation to a carried fare meant "none"
    assert s["alloc"][0].tolist() == [0, 0] and s["load"][0].tolist() == [0.0, 0.0]


def test_only_the_carrier_delivers():
    prob = make("taxi", p_fail=0.0)
    # Cab 1 drives to P1 straight through D0 while cab 0, which carries fare 0, is on its way.
    pos = [[0, 2000], [0, 0]]
    pick = [[5000, 5000], [3000, 0], [0, 5000]]
    dest = [[1500, 0], [4000, 0], [0, 4000]]
    s = hand(
        prob, pos, pick, dest, status=[CARRIED, WAITING, WAITING], carrier=[0, -1, -1], alloc=[1, 0]
    )
    assert lv(prob, s)[1, 0] == prob.params.c - 1  # C4 as cost: top level
    d = prob.decide(s, option(prob, [1, 2]), np.random.default_rng(0))
    # Cab 1 passes D0 in step 10 and reaches P1 in step 20; cab 0 covers its 2500 m to D0
    # (2400 m to the radius) in 16 steps. The option ends with cab 0's delivery, not earlier.
    assert d.duration[0] == 16
    assert s["status"][0].tolist() == [DELIVERED, WAITING, WAITING]
    assert s["dist"][0, 1] == pytest.approx(16 * 150.0)


def test_non_carrier_on_destination_does_not_deliver():
    prob = make("taxi", time="stepped", p_fail=0.0)
    pos = [[0, 5000], [1500, 0]]  # cab 1 starts on D0 and heads through it
    pick = [[5000, 5000], [3000, 0], [0, 0]]
    dest = [[1500, 0], [4000, 0], [0, 4000]]
    s = hand(
        prob, pos, pick, dest, status=[CARRIED, WAITING, WAITING], carrier=[0, -1, -1], alloc=[1, 0]
    )
    d = prob.decide(s, option(prob, [1, 2]), np.random.default_rng(0))
    # The option ends with cab 1's pickup of fare 1 (1500 m -> 10 steps); fare 0 still carried.
    assert d.duration[0] == 10
    assert s["status"][0].tolist() == [CARRIED, CARRIED, WAITING]
    assert s["carrier"][0].tolist() == [0, 1, -1]


def test_done_for_all_and_stays_done():
    prob = make("taxi", p_fail=0.5)
    pos = [[0, 0], [100, 100]]
    pick = [[50, 50], [4000, 4000], [4500, 4500]]
    dest = [[60, 50], [4000, 4200], [4500, 4700]]
    s = hand(prob, pos, pick, dest, status=[DELIVERED, WAITING, WAITING], carrier=[0, -1, -1])
    # C6: level 0 for every cab; nobody may be allocated to it.
    assert lv(prob, s)[:, 0].tolist() == [0, 0]
    assert not prob.free_task_mask(s)[0, 0]
    rng = np.random.default_rng(3)
    prob.decide(s, option(prob, [1, 1]), rng, budget=np.array([1]))
    assert s["alloc"][0].tolist() == [0, 0]
    # C7: whatever happens next (random options, action failures), it stays done.
    for _ in range(30):
        prob.decide(s, rng.integers(prob.n_actions, size=1), rng, budget=np.array([5]))
        assert s["status"][0, 0] == DELIVERED and s["done"][0, 0] and s["carrier"][0, 0] == 0


# -- capacity --------------------------------------------------------------------------------------
def test_capacity_makes_pairs_infeasible():
    prob = make("taxi", p_fail=0.0, capacity="1,2", weight="2,1,1")
    pos = [[1000, 1000], [1500, 1500]]
    pick = [[1000, 1200], [0, 5000], [500, 5000]]
    s = hand(prob, pos, pick, pick)
    c = prob.cost_matrix(s)[0]
    assert c[0, 0] == np.inf and np.isfinite(c[1, 0])
    assert lv(prob, s)[0, 0] == prob.params.c - 1
    # The greedy heuristic sends the bigger cab although cab 0 is much nearer.
    assert prob.greedy_allocation(s)[0].tolist() == [3, 1]
    # Cab 0 driving onto P0 cannot take the fare.
    prob.decide(s, option(prob, [1, 0]), np.random.default_rng(0), budget=np.array([5]))
    assert s["status"][0, 0] == WAITING and np.allclose(s["pos"][0, 0], [1000, 1200])
    # Cab 1 can, and then carries weight 2.
    s["pos"][0, 1] = [1000, 1300]
    prob.decide(s, option(prob, [0, 1]), np.random.default_rng(0))
    assert s["carrier"][0, 0] == 1 and s["load"][0].tolist() == [0.0, 2.0]


# -- loiter vs noloiter, rewards ------------------------------------------------------------------
def test_loiter_cab_parks_without_time_penalty():
    # failures only hit cabs that are going somewhere
    prob = make("taxi", time="stepped", p_fail=0.05)
    pos = [[0, 0], [2500, 2500]]
    pick = [[3000, 0], [5000, 5000], [0, 5000]]
    s = hand(prob, pos, pick, pick)
    d = prob.decide(s, option(prob, [1, 0]), np.random.default_rng(0))
    k = int(d.duration[0])
    assert k >= 20 and s["status"][0, 0] == CARRIED
    assert s["dist"][0, 1] == 0.0 and np.array_equal(s["pos"][0, 1], [2500.0, 2500.0])
    # Only cab 0 travelled: -0.01 per second, 10 s per step.
    assert d.reward[0] == pytest.approx(-0.01 * 10 * k)


def test_noloiter_vehicle_keeps_moving_at_loiter_speed():
    prob = make("taxi", time="stepped", variant="noloiter", p_fail=0.0, v_L=10.0)
    pos = [[0, 0], [2500, 2500]]
    pick = [[3000, 0], [5000, 5000], [0, 5000]]
    s = hand(prob, pos, pick, pick)
    d = prob.decide(s, option(prob, [1, 0]), np.random.default_rng(0))
    k = int(d.duration[0])
    assert s["status"][0, 0] == CARRIED
    assert s["dist"][0, 1] == pytest.approx(10.0 * 10 * k)
    assert d.reward[0] == pytest.approx(-0.01 * 10 * 2 * k)  # both always travel


def test_goal_reward_on_the_last_delivery():
    prob = make("taxi", time="stepped", p_fail=0.0)
    pos = [[0, 0], [4000, 4000]]
    pick = [[0, 0], [0, 0], [0, 0]]
    dest = [[300, 0], [0, 0], [0, 0]]
    s = hand(
        prob,
        pos,
        pick,
        dest,
        status=[CARRIED, DELIVERED, DELIVERED],
        carrier=[0, 1, 1],
        alloc=[1, 0],
    )
    d = prob.decide(s, option(prob, [1, 0]), np.random.default_rng(0), gamma=0.9)
    # 300 m: 150 m, then within the radius on the second step.
    assert d.duration[0] == 2 and d.terminated[0] and not d.truncated[0]
    assert d.reward[0] == pytest.approx(-0.1 + 0.9 * (-0.1 + 3.0))
    assert prob.done(s)[0]


def test_optional_constraint_penalties():
    prob = make("taxi", r_nloiter=-1.0, r_ndualalloc=-2.0)
    pick = [[3000, 0], [5000, 5000], [0, 5000]]
    s = hand(prob, [[0, 0], [100, 0]], pick, pick, alloc=[1, 1])
    assert prob.constraint_reward(s)[0] == -2.0  # both cabs on fare 0
    s["alloc"][0] = [1, 0]
    assert prob.constraint_reward(s)[0] == -1.0  # cab 1 idles while fares 1, 2 wait
    s["alloc"][0] = [1, 2]
    assert prob.constraint_reward(s)[0] == 0.0
    assert make("taxi").constraint_reward(s)[0] == 0.0


# -- MDP view -----------------------------------------------------------------------------------
def test_mdp_view_any_empty_cab_picks_up_nearest_first():
    prob = make("taxi", view="mdp", p_fail=0.0)
    pos = [[1000, 1060], [1000, 910]]
    pick = [[1000, 1000], [4000, 4000], [4500, 4500]]
    s = hand(prob, pos, pick, pick)
    # Both move up (0): cab 0 away from P0 (nearest 60 m, at its start), cab 1 through it
    # (nearest 0 m). Both pass within the radius; the nearer pair wins, one fare per cab.
    prob.decide(s, prob.moves.encode(np.array([[0, 0]])), np.random.default_rng(0))
    assert s["status"][0, 0] == CARRIED and s["carrier"][0, 0] == 1
    assert s["alloc"][0].tolist() == [0, 1]
    # The MDP state remembers the fare each move closed on: for a carrier its destination.
    s["dest"][0, 0] = [1000, 3000]
    # Cab 0 moves down, away from every open goal; cab 1 up, towards D0.
    prob.decide(s, prob.moves.encode(np.array([[2, 0]])), np.random.default_rng(0))
    assert s["last"][0].tolist() == [0, 1]


# -- batches, seeds, greedy -----------------------------------------------------------------------
def test_rows_are_independent_of_their_batch():
    prob = make("taxi", p_fail=0.0)
    rng = np.random.default_rng(5)
    s = prob.reset(rng, 6)
    alone = [s.take(np.array([i])) for i in range(6)]
    a = prob.greedy(s)
    prob.decide(s, a, rng)
    for i, one in enumerate(alone):
        prob.decide(one, a[i : i + 1], rng)
        assert one.equals(s.take(np.array([i])))


@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"variant": "noloiter"},
        {"cost_model": "nyc"},
        {"view": "mdp"},
        {"agent": "taxi"},
        {"task": "wandering", "env": "windy"},
    ],
)
def test_greedy_completes_every_episode_and_is_seeded(overrides):
    prob = make("taxi", **overrides)
    s1, r1 = rollout(prob, 11, 48)
    assert prob.done(s1).all() and (s1["t"] <= prob.t_max).all()
    assert (s1["status"] == DELIVERED).all() and (s1["load"] == 0).all()
    s2, r2 = rollout(prob, 11, 48)
    assert s1.equals(s2) and np.array_equal(r1, r2)
    s3, _ = rollout(prob, 12, 48)
    assert not np.array_equal(s1["task"], s3["task"])
    m = prob.episode_metrics(s1)
    np.testing.assert_allclose(m["length"], s1["t"] * prob.params.v * prob.params.dt / 5000)
    np.testing.assert_allclose(m["distance"], s1["dist"].sum(axis=1) / 5000)
    assert (m["delivered"] == 3).all()
    if prob.params.cost_model == "nyc":
        assert (m["fare"] > 3 * 2.5).all()


def test_continuous_pickup_and_delivery_end_options_at_the_event():
    prob = make("taxi", p_fail=0.0)  # time=continuous is the default for options
    pos = [[0, 0], [4000, 4000]]
    pick = [[1000, 0], [2000, 2000], [3000, 3000]]
    dest = [[1000, 2000], [2500, 2000], [3000, 3500]]
    s = hand(prob, pos, pick, dest, pick, alloc=[1, 0])
    d = prob.decide(s, option(prob, [1, 0]), np.random.default_rng(1), gamma=1.0)
    # 900 m to the pickup radius at 15 m/s, 150 m per step: 6 steps exactly; the
    # destination is revealed then (C5) and the cab is stopped on the radius.
    assert d.duration[0] == pytest.approx(6.0) and s["status"][0, 0] == CARRIED
    assert s["pos"][0, 0].tolist() == pytest.approx([900.0, 0.0])
    # To D0 = (1000, 2000): from (900, 0) that is 2002.5 m, minus the 100 m radius.
    d = prob.decide(s, option(prob, [1, 0]), np.random.default_rng(1), gamma=1.0)
    leg = math.hypot(100.0, 2000.0) - 100.0
    assert d.duration[0] == pytest.approx(leg / 150.0) and s["done"][0, 0]
    assert d.duration[0] % 1 != 0
    # R_t per cab-second of travel: only cab 0 moved, for exactly that long.
    assert d.reward[0] == pytest.approx(-0.01 * 10.0 * leg / 150.0)
