"""Tests of the maze world: exact values by hand, model vs simulator, seeding, walls, params."""

from __future__ import annotations

import numpy as np
import pytest

from gpp.params import ParamError, build
from gpp.problems.base import Batch
from gpp.problems.maze import DOWN, LEFT, RIGHT, STAY, UP, Maze, MazeParams, rooms_walls


def at(maze: Maze, cells: list[tuple[int, int]]) -> Batch:
    """A batch of fresh episodes at the given (row, col) cells."""
    b = len(cells)
    return Batch(
        {
            "pos": np.array(cells, dtype=np.int64).reshape(b, 2),
            "t": np.zeros(b, dtype=np.int64),
            "done": np.zeros((b, 1), dtype=bool),
            "dist": np.zeros(b, dtype=np.int64),
        }
    )


# -- (a), (b): value iteration against hand-derived numbers ------------------------------------
def test_value_iteration_open_deterministic_matches_hand_values():
    maze = Maze({"w": 4, "layout": "open", "p_fail": 0.0})
    gamma = 0.9
    vi = maze.value_iteration(gamma=gamma)
    # Reward 1 arrives on the d-th step, so V(d) = gamma^(d-1). Written out by hand:
    expected = np.array(
        [
            [0.0, 1.0, 0.9, 0.81],
            [1.0, 0.9, 0.81, 0.729],
            [0.9, 0.81, 0.729, 0.6561],
            [0.81, 0.729, 0.6561, 0.59049],
        ]
    )
    np.testing.assert_allclose(vi.V.reshape(4, 4), expected, atol=1e-9)
    # From (1,1) both up and left are optimal; right and down are worth gamma * 0.81.
    s = 1 * 4 + 1
    assert maze.optimal_actions(vi.Q)[s].tolist() == [True, False, False, True]
    np.testing.assert_allclose(vi.Q[s, RIGHT], 0.9 * 0.81, atol=1e-9)
    assert vi.policy[s] in (UP, LEFT)


def test_value_iteration_bellman_with_failures():
    p, gamma = 0.2, 0.95
    maze = Maze({"w": 4, "layout": "open", "p_fail": p})
    vi = maze.value_iteration(gamma=gamma, tol=1e-13)
    V = vi.V.reshape(4, 4)
    # From (0,1) taking LEFT: the intended move succeeds w.p. 1-p, and each of the four
    # random moves has p/4 (the random LEFT also reaches the goal). Random UP bumps the top
    # edge and stays at (0,1); RIGHT goes to (0,2); DOWN to (1,1). The goal is absorbing
    # with value 0, so
    #   Q = (1 - p + p/4) * 1 + (p/4) * gamma * (V[0,1] + V[0,2] + V[1,1]).
    q_hand = (1 - p + p / 4) * 1.0 + (p / 4) * gamma * (V[0, 1] + V[0, 2] + V[1, 1])
    assert vi.Q[1, LEFT] == pytest.approx(q_hand, abs=1e-10)
    assert q_hand == pytest.approx(0.85 + 0.05 * 0.95 * (V[0, 1] + V[0, 2] + V[1, 1]))
    assert vi.V[1] == pytest.approx(vi.Q[1].max(), abs=1e-12)
    # The dense model gives the same fixed point (Eq. 3.7 with P and R).
    P, R = maze.transition_model()
    q_dense = (P * (R + gamma * vi.V[None, None, :])).sum(axis=2)
    np.testing.assert_allclose(q_dense, vi.Q, atol=1e-10)


def test_loiter_is_never_optimal_and_costs_the_penalty():
    maze = Maze({"w": 5, "layout": "open", "p_fail": 0.0, "loiter": True, "loiter_penalty": -0.5})
    assert maze.n_actions == 5
    vi = maze.value_iteration(gamma=0.9)
    s = 2 * 5 + 2  # distance 4: V = 0.9^3
    assert vi.V[s] == pytest.approx(0.729)
    assert vi.Q[s, STAY] == pytest.approx(-0.5 + 0.9 * 0.729)
    free = maze.free_cells()
    free[maze.goal] = False
    assert not maze.optimal_actions(vi.Q)[free, STAY].any()


# -- (c): model agrees with the simulator -----------------------------------------------------
@pytest.mark.parametrize(
    ("params", "cell", "action"),
    [
        ({"p_fail": 0.4}, (5, 6), UP),  # wall above: intended move bumps
        ({"p_fail": 0.3}, (0, 1), LEFT),  # next to the goal and the top edge
        ({"p_fail": 0.5, "loiter": True}, (2, 4), STAY),  # in a passage
        ({"p_fail": 0.25, "layout": "open", "w": 6}, (3, 3), DOWN),
    ],
)
def test_transition_model_matches_decide(params, cell, action):
    maze = Maze(params)
    P, R = maze.transition_model()
    np.testing.assert_allclose(P.sum(axis=2), 1.0)
    n = 40_000
    state = at(maze, [cell] * n)
    dec = maze.decide(state, np.full(n, action), np.random.default_rng(7))
    s = cell[0] * maze.w + cell[1]
    freq = np.bincount(maze.observe(state), minlength=maze.n_states) / n
    p = P[s, action]
    # Five standard errors of a binomial frequency, plus a floor for p near 0.
    tol = 5 * np.sqrt(p * (1 - p) / n) + 1e-12
    assert (np.abs(freq - p) <= tol).all(), (freq[p > 0], p[p > 0])
    assert set(np.flatnonzero(freq)) <= set(np.flatnonzero(p))
    # The simulator's reward for each sample equals R at the sampled successor.
    np.testing.assert_array_equal(dec.reward, R[s, action, maze.observe(state)])
    assert (dec.duration == 1).all()


def test_absorbing_cells_in_model():
    maze = Maze()
    P, R = maze.transition_model()
    absorbing = np.flatnonzero(~maze.free_cells()).tolist() + [maze.goal]
    for s in absorbing:
        np.testing.assert_allclose(P[s, :, s], 1.0, rtol=0, atol=1e-15)
        assert (R[s] == 0.0).all()


# -- (d): seeding ------------------------------------------------------------------------------
def run(seed: int, steps: int = 200, batch: int = 64):
    maze = Maze({"p_fail": 0.2, "loiter": True})
    rng = np.random.default_rng(seed)
    state = maze.reset(rng, batch)
    snapshots, rewards = [], []
    for _ in range(steps):
        action = rng.integers(0, maze.n_actions, size=batch)
        dec = maze.decide(state, action, rng)
        snapshots.append(state.copy())
        rewards.append(dec.reward)
    return snapshots, np.stack(rewards)


def test_seeded_runs_are_identical_bit_for_bit():
    a_states, a_rewards = run(123)
    b_states, b_rewards = run(123)
    assert all(x.equals(y) for x, y in zip(a_states, b_states, strict=True))
    assert a_rewards.tobytes() == b_rewards.tobytes()
    c_states, c_rewards = run(124)
    assert not a_states[0].equals(c_states[0])
    assert not a_states[-1].equals(c_states[-1])


def test_reset_draws_free_non_goal_cells_uniformly():
    maze = Maze()
    state = maze.reset(np.random.default_rng(0), 85_000)
    cells = maze.observe(state)
    free = maze.free_cells()
    assert free[cells].all() and not (cells == maze.goal).any()
    counts = np.bincount(cells, minlength=maze.n_states)[free]
    counts = counts[1:]  # drop the goal (cell 0 is the first free cell)
    assert len(counts) == 84
    assert abs(counts.mean() - 85_000 / 84) < 1e-9
    assert counts.min() > 850 and counts.max() < 1200


# -- episode bookkeeping ------------------------------------------------------------------------
def test_goal_done_timeout_and_budget():
    maze = Maze({"p_fail": 0.0, "t_max": 3})
    state = at(maze, [(0, 1), (1, 3), (5, 6), (9, 9)])
    rng = np.random.default_rng(0)
    dec = maze.decide(state, np.array([LEFT, LEFT, UP, UP]), rng)
    assert dec.reward.tolist() == [1.0, 0.0, 0.0, 0.0]
    assert dec.terminated.tolist() == [True, False, False, False]
    assert dec.duration.tolist() == [1, 1, 1, 1]
    assert state["pos"].tolist() == [[0, 0], [1, 2], [5, 6], [8, 9]]  # (5,6) bumped
    assert state["dist"].tolist() == [1, 1, 0, 1]
    # A done episode stays put, earns nothing and takes no time.
    dec = maze.decide(state, np.array([RIGHT, LEFT, LEFT, UP]), rng)
    assert dec.reward[0] == 0.0 and dec.duration[0] == 0 and not dec.terminated[0]
    assert state["pos"][0].tolist() == [0, 0] and state["t"][0] == 1
    # The third step hits t_max = 3 for the others.
    dec = maze.decide(state, np.array([UP, LEFT, LEFT, UP]), rng)
    assert dec.truncated.tolist() == [False, True, True, True]
    assert state["t"].tolist() == [1, 3, 3, 3]
    metrics = maze.episode_metrics(state)
    assert metrics["length"].tolist() == [1.0, 3.0, 3.0, 3.0]
    assert metrics["distance"].tolist() == [1.0, 3.0, 1.0, 3.0]  # (5,5) bumped on step 3
    # A budget of one step truncates on that step; a budget of zero does not move.
    maze = Maze({"p_fail": 0.0})
    state = at(maze, [(3, 3), (3, 3)])
    dec = maze.decide(state, np.array([UP, UP]), rng, budget=np.array([1, 0]))
    assert dec.truncated.tolist() == [True, True]
    assert dec.duration.tolist() == [1, 0]
    assert state["pos"].tolist() == [[2, 3], [3, 3]]


# -- (e): walls ---------------------------------------------------------------------------------
def test_bumping_into_walls_and_edges_leaves_position():
    maze = Maze({"p_fail": 0.0})
    cells = [(5, 6), (5, 5), (2, 3), (0, 5), (9, 9), (9, 9)]
    actions = [UP, LEFT, UP, UP, DOWN, RIGHT]
    # (5,5): wall at (5,4) on its left; (2,3) up goes to (1,3) which is free.
    state = at(maze, cells)
    maze.decide(state, np.array(actions), np.random.default_rng(0))
    assert state["pos"].tolist() == [[5, 6], [5, 5], [1, 3], [0, 5], [9, 9], [9, 9]]
    assert state["dist"].tolist() == [0, 0, 1, 0, 0, 0]
    assert state["t"].tolist() == [1] * 6


def test_rooms_layout_w10_is_connected_with_narrow_passages():
    maze = Maze()
    walls = maze.wall_mask
    assert walls.shape == (10, 10) and walls.sum() == 15 and not walls[0, 0]
    vi = maze.value_iteration()
    free = maze.free_cells()
    free[maze.goal] = False
    assert (vi.V[free] > 0).all()
    # Each passage is a free cell with walls on two opposite sides.
    for r, c, axis in [(2, 4, "v"), (7, 4, "v"), (5, 1, "h"), (4, 7, "h")]:
        assert not walls[r, c]
        if axis == "v":  # in a wall column: walls above and below
            assert walls[r - 1, c] and walls[r + 1, c]
            assert not walls[r, c - 1] and not walls[r, c + 1]
        else:  # in a wall row: walls left and right
            assert walls[r, c - 1] and walls[r, c + 1]
            assert not walls[r - 1, c] and not walls[r + 1, c]
    # Walls force detours: from (5,5) (Manhattan distance 10) the shortest paths take 14
    # steps, either right to (4,7) then back left through (2,4) [2 + 1 + 5 + 6], or down
    # to (7,4) then left and up through (5,1) [3 + 3 + 2 + 6]. So V = gamma^13, tied moves.
    det = Maze({"p_fail": 0.0}).value_iteration(gamma=0.9)
    assert det.V[5 * 10 + 5] == pytest.approx(0.9**13, abs=1e-9)
    assert maze.optimal_actions(det.Q)[55].tolist() == [False, True, True, False]
    assert "#" in maze.render() and maze.render().splitlines()[0][0] == "*"


@pytest.mark.parametrize("w", [5, 6, 7, 9, 11, 16, 23, 50])
def test_generated_rooms_are_connected(w):
    maze = Maze({"w": w})
    vi = maze.value_iteration(gamma=0.99)
    free = maze.free_cells()
    assert free[maze.goal]
    assert (vi.V[free & (np.arange(w * w) != maze.goal)] > 0).all()
    assert maze.wall_mask.sum() == 2 * w - 5  # a column and two half rows, minus 4 passages


def test_w10_uses_the_hand_drawn_layout():
    assert rooms_walls(10)[5].tolist() == [True, False, True, True, True] + [False] * 5


# -- (f): parameters ----------------------------------------------------------------------------
def test_parameter_errors():
    with pytest.raises(ParamError, match=r"'w'.*\[4, 50\]"):
        build(MazeParams, {"w": 2})
    with pytest.raises(ParamError, match="unknown parameter 'size'"):
        build(MazeParams, {"size": 3})
    with pytest.raises(ParamError, match="'p_fail'"):
        build(MazeParams, {"p_fail": 1.5})
    with pytest.raises(ParamError, match="'layout'"):
        build(MazeParams, {"layout": "spiral"})
    with pytest.raises(ParamError, match="'goal_reward'"):
        build(MazeParams, {"goal_reward": 0})
    with pytest.raises(ParamError, match="'w'.*rooms"):
        build(MazeParams, {"w": 4})
    with pytest.raises(ParamError, match="'w'"):
        Maze({"w": 2})
    assert build(MazeParams, {"w": 4, "layout": "open"}).w == 4
    p = build(MazeParams)
    assert (p.w, p.layout, p.p_fail, p.loiter, p.t_max) == (10, "rooms", 0.01, False, 1000)


def test_maze_attributes():
    maze = Maze({"loiter": True})
    assert (maze.name, maze.smdp, maze.n_states, maze.n_actions) == ("maze", False, 100, 5)
    assert (maze.n_agents, maze.n_tasks) == (1, 1)
    assert Maze().n_actions == 4
    with pytest.raises(ValueError):
        Maze().decide(at(Maze(), [(3, 3)]), np.array([STAY]), np.random.default_rng(0))


# -- (g): greedy --------------------------------------------------------------------------------
def test_greedy_moves_toward_goal_in_open_maze():
    maze = Maze({"w": 7, "layout": "open", "p_fail": 0.0})
    cells = [(r, c) for r in range(7) for c in range(7) if (r, c) != (0, 0)]
    state = at(maze, cells)
    before = state["pos"].sum(axis=1)
    maze.decide(state, maze.greedy(state), np.random.default_rng(0))
    assert (state["pos"].sum(axis=1) == before - 1).all()
    # In an open maze greedy is optimal.
    vi = maze.value_iteration()
    s = maze.observe(at(maze, cells))
    assert maze.optimal_actions(vi.Q)[s, maze.greedy(at(maze, cells))].all()


def test_greedy_avoids_walls_but_is_not_optimal_in_rooms():
    maze = Maze({"p_fail": 0.0, "t_max": 200})
    # At (5,6) up is a wall and left is free: greedy goes left.
    assert maze.greedy(at(maze, [(5, 6)])).tolist() == [LEFT]
    # From (9,9) greedy walks into the corner (5,5) and bumps forever.
    state = at(maze, [(9, 9)])
    rng = np.random.default_rng(0)
    for _ in range(200):
        maze.decide(state, maze.greedy(state), rng)
    assert not state["done"].any() and state["pos"][0].tolist() == [5, 5]


def test_maze_exposes_its_timeout_like_every_problem():
    from gpp import evaluation as ev
    from gpp.problems import make

    maze = make("maze", t_max=7)
    assert maze.t_max == 7
    test = ev.run_policy(maze, ev.greedy_policy, ev.start_states(maze, 5, 0), name="greedy")
    assert test.timeout == 7 and (test.steps <= 7).all()
