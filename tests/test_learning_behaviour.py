"""Behaviour policies: the greedy_prob convention, schedules and pi_3 class frequencies."""

from __future__ import annotations

import numpy as np
import pytest

from gpp.learning.behaviour import (
    KIND_HEURISTIC,
    KIND_Q,
    KIND_RANDOM,
    EpsilonGreedy,
    Pi3,
    decay_schedule,
    linear_schedule,
)
from gpp.problems.maze import Maze


def test_linear_schedule_values():
    # Eq. 4.9 with the offset of the thesis's figures, [eps_min, eps_max] = [0.2, 0.8].
    e = np.array([0, 250, 500, 1000, 2000])
    np.testing.assert_allclose(linear_schedule(e, 1000, 0.2, 0.8), [0.2, 0.35, 0.5, 0.8, 0.8])
    assert linear_schedule(7, 100, 0.5, 0.5) == 0.5  # eps_min == eps_max: constant


def test_decay_schedule_values():
    np.testing.assert_allclose(decay_schedule(np.array([0, 1, 2]), 0.6, 0.5), [0.6, 0.8, 0.9])
    assert decay_schedule(10, 0.3, 1.0) == pytest.approx(0.3)


def test_greedy_prob_is_the_probability_of_the_greedy_action():
    n, A = 40000, 4
    q = np.zeros((3, A))
    q[:, 2] = 1.0
    s = np.zeros(n, dtype=np.int64)
    rng = np.random.default_rng(0)
    pol = EpsilonGreedy(A, greedy_prob=0.8)
    ch = pol.act(q, s, None, np.zeros(n), rng)
    # greedy w.p. 0.8, plus random actions that happen to be greedy: 0.8 + 0.2 / 4.
    p = 0.8 + 0.2 / A
    assert abs(ch.greedy.mean() - p) < 4 * np.sqrt(p * (1 - p) / n)
    assert ((ch.kind == KIND_Q) == (ch.action == 2))[ch.kind == KIND_Q].all()
    assert (EpsilonGreedy(A, greedy_prob=1.0).act(q, s, None, np.zeros(n), rng).action == 2).all()


@pytest.mark.parametrize("e", [0, 300, 700, 1000])
def test_pi3_class_frequencies_match_eq_4_17_to_4_19(e):
    maze = Maze({"w": 10})
    n = 30000
    rng = np.random.default_rng(e)
    state = maze.reset(rng, n)
    s = maze.observe(state)
    q = rng.normal(size=(maze.n_states, maze.n_actions))
    pol = Pi3(maze, epsilon_min=0.2, epsilon_max=0.8, eta=0.5, episodes=1000)
    ch = pol.act(q, s, state, np.full(n, e), rng)
    expected = pol.class_probs(e)
    pq = 0.2 + 0.6 * e / 1000
    assert expected == pytest.approx((pq, (1 - pq) * 0.5, (1 - pq) * 0.5))
    for kind, p in zip((KIND_Q, KIND_HEURISTIC, KIND_RANDOM), expected, strict=True):
        freq = (ch.kind == kind).mean()
        assert abs(freq - p) <= 4 * np.sqrt(p * (1 - p) / n) + 1e-12, (kind, freq, p)
    heur = maze.greedy(state)
    assert (ch.action[ch.kind == KIND_HEURISTIC] == heur[ch.kind == KIND_HEURISTIC]).all()
    best = q[s].argmax(axis=1)
    assert (ch.greedy == (ch.action == best)).all()


def test_policies_are_seeded():
    maze = Maze({"w": 10})
    q = np.random.default_rng(1).normal(size=(100, 4))
    out = []
    for _ in range(2):
        rng = np.random.default_rng(42)
        state = maze.reset(rng, 500)
        out.append(Pi3(maze, episodes=10).act(q, maze.observe(state), state, np.arange(500), rng))
    np.testing.assert_array_equal(out[0].action, out[1].action)


def test_console_steer_holds_exploration_where_the_operator_puts_it():
    # What `gpp console explore` does to an actor's behaviour policy, per policy kind.
    eg = EpsilonGreedy(4, schedule="linear", epsilon_min=0.2, epsilon_max=0.8, episodes=100)
    assert eg.steer(0.3, 0.9)
    np.testing.assert_allclose(eg.greedy_prob(np.array([0, 50, 10_000])), [0.3, 0.3, 0.3])
    assert eg.steer(None, 0.1) and eg.greedy_prob(np.array([5]))[0] == 0.3  # eta is moot

    pi3 = Pi3(Maze(), epsilon_min=0.2, epsilon_max=0.8, eta=0.5, episodes=100)
    assert pi3.steer(0.6, None)
    assert pi3.class_probs(0) == pytest.approx((0.6, 0.2, 0.2))
    assert pi3.steer(None, 1.0)
    assert pi3.class_probs(10_000) == pytest.approx((0.6, 0.4, 0.0))


def test_lookahead_behaviour_has_nothing_to_steer():
    from gpp.learning.rollout_pi import LookaheadBehaviour

    look = LookaheadBehaviour(Maze())
    assert not look.steer(0.5, 0.5)
    assert look.greedy_prob(np.array([0, 7])).tolist() == [1.0, 1.0]


def test_pi3_compiled_and_numpy_paths_choose_alike():
    """Pi3 on a dense table takes one compiled pass; its numpy path (any other table) must
    give the same actions, greedy flags and classes: rows of NaN, a NaN inside a row, ties,
    episodes before, at and past the schedule's end."""
    from gpp.config import run_defaults
    from gpp.train import build_policy, make_config, make_problem

    cfg = make_config(run_defaults("vrp"))
    problem = make_problem(cfg.problem, cfg.overrides)
    pol = build_policy(cfg, problem)
    assert isinstance(pol, Pi3)
    state = problem.reset(np.random.default_rng(0), 512)
    s = problem.observe(state)
    q = np.random.default_rng(1).standard_normal((problem.n_states, problem.n_actions))
    q[s[5]], q[s[6], 3], q[s[7]] = np.nan, np.nan, 0.0
    for episode in (np.zeros(512, np.int64), np.arange(512) * 4001, np.full(512, 10**9)):
        rng = np.random.default_rng(3)
        u, rand = rng.random(512), rng.integers(0, problem.n_actions, 512)
        a = pol._act_compiled(q, s, state, episode, u, rand)
        b = pol._act_numpy(q, s, state, episode, u, rand)
        np.testing.assert_array_equal(a.action, b.action)
        np.testing.assert_array_equal(a.greedy, b.greedy)
        np.testing.assert_array_equal(a.kind, b.kind)
        assert a.kind.dtype == b.kind.dtype and len(set(a.kind.tolist())) >= 2
