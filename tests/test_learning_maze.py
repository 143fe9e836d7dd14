"""Learners on the maze world, scored against value iteration (Section 3.5)."""

from __future__ import annotations

import numpy as np
import pytest

from gpp.learning.behaviour import EpsilonGreedy
from gpp.learning.learners import QLambda
from gpp.learning.metrics import bellman_backup, bellman_error, greedy_agreement
from gpp.learning.shaping import Shaper
from gpp.problems.maze import DOWN, Maze
from gpp.rollout import Rollout, evaluate_greedy
from gpp.train import make_config, train

GAMMA = 0.99
# With p_fail = 0.01 many "ties" of Q* differ by ~2e-5 (a failed move next to a wall is
# slightly better than one in the open); no sampled learner can resolve that, while real
# differences between actions are >= 8e-3. Actions within 1e-3 of the best count as optimal.
TIE = 1e-3


@pytest.fixture(scope="module")
def maze():
    return Maze({"w": 10})


@pytest.fixture(scope="module")
def vi(maze):
    return maze.value_iteration(gamma=GAMMA)


def scored_states(maze):
    s = np.flatnonzero(maze.free_cells())
    return s[s != maze.goal]


def test_q_lambda_learns_optimal_actions(maze, vi):
    cfg = make_config(
        dict(
            learner="q_lambda",
            alpha=0.5,
            gamma=GAMMA,
            lambda_=0.8,
            greedy_prob=0.5,
            episodes=2000,
            batch=32,
            seed=0,
        )
    )
    res = train(cfg, problem=maze)
    agree = greedy_agreement(res.snapshot.q, maze.optimal_actions(vi.Q, TIE), scored_states(maze))
    assert agree >= 0.95, agree


def test_sarsa_lambda_converges(maze, vi):
    cfg = make_config(
        dict(
            learner="sarsa_lambda",
            alpha=0.3,
            gamma=GAMMA,
            lambda_=0.8,
            policy="linear",
            epsilon_min=0.5,
            epsilon_max=0.95,
            episodes=1000,
            batch=32,
            seed=0,
        )
    )
    res = train(cfg, problem=maze)
    states = scored_states(maze)
    agree = greedy_agreement(res.snapshot.q, maze.optimal_actions(vi.Q, TIE), states)
    assert agree >= 0.90, agree
    learned = evaluate_greedy(maze, res.snapshot.q, episodes=200, t_max=200, seed=9).mean()
    optimal = evaluate_greedy(maze, vi.Q, episodes=200, t_max=200, seed=9).mean()
    assert learned <= 1.10 * optimal, (learned, optimal)


def test_learning_curve_shortens(maze):
    res = train(make_config(dict(episodes=600, batch=16, greedy_prob=0.6, seed=1)), problem=maze)
    assert res.lengths[:50].mean() > 2 * res.lengths[-50:].mean()
    assert res.log["coverage"][-1] == 1.0
    assert res.log["utility"][-1] > res.log["utility"][0]


def _vi(P, R, gamma, iters=3000):
    q = np.zeros(P.shape[:2])
    for _ in range(iters):
        q = bellman_backup(q, P, R, gamma)
    return q


def test_potential_shaping_keeps_the_optimal_policy_in_the_model(maze):
    P, R = maze.transition_model()
    states = scored_states(maze)
    rng = np.random.default_rng(0)
    phi = rng.normal(size=maze.n_states) * 3.0  # arbitrary fixed function of the cell
    absorbing = np.ones(maze.n_states, bool)
    absorbing[scored_states(maze)] = False
    phi[absorbing] = 0.0  # Phi(terminal) = 0 (walls are absorbing too in the model)
    F = GAMMA * phi[None, None, :] - phi[:, None, None]
    q0, q_shaped = _vi(P, R, GAMMA), _vi(P, R + F, GAMMA)
    # Q'* = Q* - Phi(s): the same argmax in every state.
    np.testing.assert_allclose(q_shaped[states], q0[states] - phi[states, None], atol=1e-8)
    assert greedy_agreement(q_shaped, maze.optimal_actions(q0, 1e-9), states) == 1.0
    # A bonus for one action is not potential-based and does change the policy.
    bonus = np.zeros_like(R)
    bonus[states, DOWN, :] = 0.05
    q_bonus = _vi(P, R + bonus, GAMMA)
    assert greedy_agreement(q_bonus, maze.optimal_actions(q0, TIE), states) < 0.8
    assert bellman_error(q0, P, R, GAMMA) < 1e-9


def _learn(maze, shaper, episodes=2000, seed=3):
    learner = QLambda(
        maze.n_states, maze.n_actions, alpha=0.5, gamma=GAMMA, lambda_=0.8, shaper=shaper
    )
    policy = EpsilonGreedy(maze.n_actions, greedy_prob=0.5)
    ro = Rollout(
        maze,
        policy,
        batch=32,
        seed=seed,
        t_max=1000,
        gamma=GAMMA,
        snapshot=learner.snapshot(copy=False),
    )
    while ro.episodes_finished < episodes:
        learner.update(ro.step())
        ro.set_snapshot(learner.snapshot(copy=False))
    return learner.table.snapshot()


def test_learned_policy_under_potential_shaping(maze, vi):
    states = scored_states(maze)
    rows, cols = states // maze.w, states % maze.w
    phi = np.zeros(maze.n_states)
    phi[states] = 0.05 * np.sin(rows) * np.cos(2 * cols)  # arbitrary, not a distance
    q = _learn(maze, Shaper(GAMMA, potential=phi))
    assert greedy_agreement(q, maze.optimal_actions(vi.Q, TIE), states) >= 0.95
