"""The VRP of Example 6: the J map, task rules C1-C3, options, seeding, Table 4.5 sizes."""

import numpy as np
import pytest

from gpp.params import ParamError
from gpp.problems import make
from gpp.problems.base import Batch


def hand_state(problem, agents, tasks, done=None, alloc=None):
    """A one-episode full state with the given positions (metres)."""
    n, m = len(agents), len(tasks)
    state = problem.reset(np.random.default_rng(0), 1)
    state["pos"] = np.array([agents], float)
    state["task"] = np.array([tasks], float)
    state["done"] = np.array([done if done is not None else [False] * m])
    state["alloc"] = np.array([alloc if alloc is not None else [0] * n], np.int64)
    return state


@pytest.mark.parametrize(
    ("m", "states", "options"), [(1, 36, 4), (2, 729, 9), (3, 11664, 16), (4, 164025, 25)]
)
def test_table_4_5_state_and_option_counts(m, states, options):
    smdp = make("vrp", n=2, m=m)
    mdp = make("vrp", n=2, m=m, view="mdp")
    assert smdp.n_states == states
    assert smdp.n_actions == options
    # The MDP view keeps the cost levels but replaces allocations (meaningless for
    # primitive moves) by each agent's compass direction to its nearest open task.
    assert mdp.n_states == 5**2 * 3 ** (2 * m)
    assert mdp.n_actions == 16


def test_many_full_states_map_to_one_abstract_state():
    p = make("vrp", n=2, m=2)
    # Two very different layouts, same cost levels: every pair "near" (< half diagonal).
    a = hand_state(p, [[100, 100], [200, 150]], [[300, 300], [500, 100]])
    b = hand_state(p, [[5000, 5000], [5200, 4800]], [[4400, 5100], [5900, 5900]])
    assert not np.allclose(a["pos"], b["pos"])
    assert p.observe(a)[0] == p.observe(b)[0]
    # And a large random batch has far fewer distinct abstract states than episodes.
    s = p.reset(np.random.default_rng(1), 5000)
    assert len(np.unique(p.observe(s))) < 100


def test_goal_is_the_all_zero_cost_state():
    p = make("vrp", n=2, m=3)
    s = hand_state(
        p, [[0, 0], [10, 10]], [[100, 100], [200, 200], [300, 300]], done=[True, True, True]
    )
    alloc, levels = p.index.decode(p.observe(s))
    assert (levels == 0).all() and (alloc == 0).all()
    assert p.observe(s)[0] == 0
    assert p.done(s).all()
    # Any open task gives a non-zero level in its column for every agent.
    s["done"] = np.array([[True, False, True]])
    _, levels = p.index.decode(p.observe(s))
    assert (levels[0, :, 1] > 0).all() and (levels[0, :, [0, 2]] == 0).all()


def test_c2_any_agent_passing_completes_a_task_and_c3_done_for_all():
    p = make("vrp", n=2, m=2, jump=False, time="stepped")
    # Agent 0 allocated to task 1 flies through task 0 on the way (C2: not allocated).
    s = hand_state(p, [[1000, 3000], [5000, 5000]], [[2000, 3000], [2400, 3000]])
    option = p.options.encode(np.array([[2, 0]]))  # agent 0 -> task 1, agent 1 none
    d = p.decide(s, option, np.random.default_rng(0), gamma=1.0)
    assert s["done"][0].tolist() == [True, False]
    # 300 m per step; the 100 m radius around task 0 is reached after 900 m: step 3.
    assert d.duration[0] == 3
    # C3: done for all agents: both rows of the cost state show level 0 for task 0.
    _, levels = p.index.decode(p.observe(s))
    assert (levels[0, :, 0] == 0).all()
    # It keeps its allocation to the open task: 500 m more, 2 steps.
    d = p.decide(s, p.options.encode(s["alloc"]), np.random.default_rng(0))
    assert d.terminated[0] and s["t"][0] == 5


@pytest.mark.parametrize("jump", [True, False])
def test_continuous_options_end_at_the_event_time(jump):
    p = make("vrp", n=2, m=2, jump=jump, time="continuous")
    s = hand_state(p, [[1000, 3000], [5000, 5000]], [[2000, 3000], [2400, 3000]])
    d = p.decide(s, p.options.encode(np.array([[2, 0]])), np.random.default_rng(0), gamma=1.0)
    # Task 0's 100 m radius is entered after 900 m of 300 m steps, exactly at t = 3.
    assert s["done"][0].tolist() == [True, False]
    assert d.duration[0] == pytest.approx(3.0) and s["pos"][0, 0, 0] == pytest.approx(1900.0)
    # Then 400 m (not two whole steps) to task 1's radius: 4/3 of a step, and the agent
    # stops on the radius, 100 m short of the centre.
    d = p.decide(s, p.options.encode(s["alloc"]), np.random.default_rng(0))
    assert d.terminated[0] and d.duration[0] == pytest.approx(4 / 3)
    assert s["t"][0] == pytest.approx(13 / 3) and s["pos"][0, 0, 0] == pytest.approx(2300.0)
    assert s["dist"][0, 0] == pytest.approx(1300.0)
    m = p.episode_metrics(s)
    assert m["length"][0] == pytest.approx(1300.0 / 6000.0)


def test_allocation_to_a_done_task_is_no_allocation():
    p = make("vrp", n=2, m=2)
    s = hand_state(
        p, [[1000, 1000], [5000, 5000]], [[2000, 1000], [4000, 5000]], done=[True, False]
    )
    p.decide(s, p.options.encode(np.array([[1, 2]])), np.random.default_rng(0))
    assert s["alloc"][0, 0] == 0


def test_rewards_goal_idle_and_dual_allocation():
    p = make("vrp", n=2, m=2, jump=False, time="stepped")
    s = hand_state(p, [[1000, 1000], [1000, 1300]], [[1600, 1000], [5000, 5000]])
    # Both agents on task 0 while task 1 is unserved: dual allocation and avoidable idle?
    # No agent idles (both allocated) but two share a task: -1 per step.
    d = p.decide(s, p.options.encode(np.array([[1, 1]])), np.random.default_rng(0), gamma=1.0)
    assert d.duration[0] == 2 and d.reward[0] == pytest.approx(-2.0)
    # One agent idle while task 1 is open and unserved: -1 per step, and +1 at the goal.
    s = hand_state(
        p, [[1000, 1000], [1000, 1300]], [[1600, 1000], [5000, 5000]], done=[False, True]
    )
    d = p.decide(s, p.options.encode(np.array([[1, 0]])), np.random.default_rng(0), gamma=0.5)
    # step 1 (no unserved task: the only open one is served), step 2 reaches the goal
    assert d.terminated[0] and d.reward[0] == pytest.approx(0.5 * 1.0)


@pytest.mark.parametrize("jump", [True, False])
def test_continuous_rewards_are_rates_and_the_goal_is_paid_at_the_event(jump):
    p = make("vrp", n=2, m=2, jump=jump, time="continuous")
    s = hand_state(p, [[1000, 1000], [1000, 1300]], [[1600, 1000], [5000, 5000]])
    # Dual allocation for the 500 m to task 0's radius: 5/3 steps at -1 per step.
    d = p.decide(s, p.options.encode(np.array([[1, 1]])), np.random.default_rng(0), gamma=1.0)
    assert d.duration[0] == pytest.approx(5 / 3) and d.reward[0] == pytest.approx(-5 / 3)
    # Discounted: the rate integrates to r (1 - g**tau) / (1 - g), tau = 5/3.
    s = hand_state(p, [[1000, 1000], [1000, 1300]], [[1600, 1000], [5000, 5000]])
    d = p.decide(s, p.options.encode(np.array([[1, 1]])), np.random.default_rng(0), gamma=0.5)
    assert d.reward[0] == pytest.approx(-(1 - 0.5 ** (5 / 3)) / 0.5)
    # No penalty (the one open task is served); R_goal = 1 paid at the event, g**tau.
    s = hand_state(
        p, [[1000, 1000], [1000, 1300]], [[1600, 1000], [5000, 5000]], done=[False, True]
    )
    d = p.decide(s, p.options.encode(np.array([[1, 0]])), np.random.default_rng(0), gamma=0.5)
    assert d.terminated[0] and d.reward[0] == pytest.approx(0.5 ** (5 / 3))


def test_closed_form_options_equal_stepping():
    for m in (1, 2, 3, 4):
        fast = make("vrp", m=m, time="stepped")
        slow = make("vrp", m=m, jump=False, time="stepped")
        a = fast.reset(np.random.default_rng(3), 3000)
        b = slow.reset(np.random.default_rng(3), 3000)
        rng = np.random.default_rng(4)
        for _ in range(10):
            act = rng.integers(0, fast.n_actions, 3000)
            da = fast.decide(a, act, np.random.default_rng(0), gamma=0.97)
            db = slow.decide(b, act, np.random.default_rng(0), gamma=0.97)
            assert np.array_equal(da.duration, db.duration)
            assert np.array_equal(a["done"], b["done"]) and np.array_equal(a["t"], b["t"])
            np.testing.assert_allclose(a["pos"], b["pos"], atol=1e-6)
            np.testing.assert_allclose(da.reward, db.reward, atol=1e-9)
            assert np.array_equal(fast.observe(a), slow.observe(b))


def test_continuous_closed_form_equals_the_cut_step_loop():
    # Two independent computations of the event time: the closed form along the whole
    # flight, and the primitive step loop cut at the event inside its step.
    for m in (1, 2, 3, 4):
        fast, slow = make("vrp", m=m), make("vrp", m=m, jump=False)
        assert fast.continuous and slow.continuous
        a = fast.reset(np.random.default_rng(3), 3000)
        b = slow.reset(np.random.default_rng(3), 3000)
        rng = np.random.default_rng(4)
        between = False
        for _ in range(10):
            act = rng.integers(0, fast.n_actions, 3000)
            da = fast.decide(a, act, np.random.default_rng(0), gamma=0.97)
            db = slow.decide(b, act, np.random.default_rng(0), gamma=0.97)
            between |= bool((da.duration % 1 != 0).any())
            np.testing.assert_allclose(da.duration, db.duration, rtol=1e-9, atol=1e-9)
            assert np.array_equal(a["done"], b["done"])
            np.testing.assert_allclose(a["t"], b["t"], rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(a["pos"], b["pos"], atol=1e-5)
            np.testing.assert_allclose(da.reward, db.reward, rtol=1e-9, atol=1e-9)
        assert between  # events really fall between steps


VARIANTS = [
    {},
    {"view": "mdp"},
    {"p_fail": 0.2},
    {"agent": "grid"},
    {"agent": "uav"},
    {"agent": "taxi"},
    {"env": "windy"},
    {"task": "wandering"},
    {"cost_scale": "relative", "task_costs": True, "c": 4},
    {"cost_scale": "rank"},
]


@pytest.mark.parametrize("overrides", VARIANTS)
def test_seeded_episodes_are_bit_identical(overrides):
    p = make("vrp", **overrides)

    def episode(seed):
        rng = np.random.default_rng(seed)
        s = p.reset(rng, 32)
        trace = []
        for _ in range(30):
            act = rng.integers(0, p.n_actions, 32)
            d = p.decide(s, act, rng, gamma=0.99)
            trace += [d.reward.copy(), d.duration.copy(), p.observe(s)]
            p.reset_where(s, d.terminated | d.truncated, rng)
        return s, trace

    s1, t1 = episode(7)
    s2, t2 = episode(7)
    s3, t3 = episode(8)
    assert s1.equals(s2)
    assert all(np.array_equal(x, y) for x, y in zip(t1, t2, strict=True))
    assert not s1.equals(s3)


@pytest.mark.parametrize("overrides", VARIANTS)
def test_greedy_finishes_every_variant(overrides):
    p = make("vrp", **overrides)
    rng = np.random.default_rng(0)
    s = p.reset(rng, 64)
    for _ in range(400):
        if p.done(s).all():
            break
        p.decide(s, p.greedy(s), rng)
    assert p.done(s).mean() >= 0.95


def test_uav_cannot_stop_and_windy_pushes_airborne_agents():
    p = make("vrp", agent="uav", n=1, m=1)
    s = hand_state(p, [[3000, 3000]], [[100, 100]])
    s["alloc"] = np.array([[0]])
    before = s["pos"].copy()
    p._primitive(s, s["pos"], np.array([[False]]), np.array([True]), np.random.default_rng(0))
    assert np.hypot(*(s["pos"] - before)[0, 0]) == pytest.approx(15.0 * 10.0)
    line = make("vrp", env="windy", wind=5.0, gust=0.0, n=1, m=1)
    s = hand_state(line, [[3000, 3000]], [[100, 100]])
    before = s["pos"].copy()
    line._primitive(s, s["pos"], np.array([[False]]), np.array([True]), np.random.default_rng(0))
    assert np.hypot(*(s["pos"] - before)[0, 0]) == pytest.approx(5.0 * 10.0)


def test_wandering_tasks_move_and_stay_in_the_world():
    p = make("vrp", task="wandering", v_T=5.0)
    rng = np.random.default_rng(0)
    s = p.reset(rng, 16)
    start = s["task"].copy()
    for _ in range(50):
        p._primitive(s, s["pos"], np.zeros((16, 2), bool), np.ones(16, bool), rng)
    assert not np.allclose(start, s["task"])
    assert (s["task"] >= 0).all() and (s["task"] <= p.params.w).all()


@pytest.mark.parametrize(
    ("overrides", "name"),
    [
        ({"n": -1}, "n"),
        ({"m": 0}, "m"),
        ({"p_fail": 1.5}, "p_fail"),
        ({"v": 0}, "v"),
        ({"agent": "boat"}, "agent"),
        ({"c": 1}, "c"),
        ({"done_radius": 7000}, "done_radius"),
        ({"view": "mdp", "done_radius": 50}, "done_radius"),
        ({"bogus": 1}, "bogus"),
        ({"task_costs": True, "cost_scale": "rank"}, "task_costs"),
    ],
)
def test_bad_parameters_name_the_parameter(overrides, name):
    with pytest.raises(ParamError, match=f"'{name}'"):
        make("vrp", **overrides)


def test_batch_take_put_round_trip():
    p = make("vrp")
    s = p.reset(np.random.default_rng(0), 10)
    sub = s.take(np.array([2, 5]))
    other = p.reset(np.random.default_rng(1), 10)
    other.put(np.array([0, 1]), sub)
    assert np.array_equal(other["pos"][:2], s["pos"][[2, 5]])
    assert isinstance(sub, Batch) and len(sub) == 2


def test_no_episode_starts_at_the_goal():
    # One waypoint and a huge done radius: most raw draws would start done; none may.
    p = make("vrp", n=2, m=1, done_radius=2500)
    s = p.reset(np.random.default_rng(0), 2000)
    assert not p.done(s).any()
