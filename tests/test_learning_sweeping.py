"""Prioritized sweeping (Alg. 3.3), the rollout loop, and the metrics."""

from __future__ import annotations

import numpy as np

from gpp.learning.behaviour import EpsilonGreedy
from gpp.learning.metrics import VisitCounter, coverage, sampled_td_error, utility
from gpp.learning.sweeping import Sweeper
from gpp.learning.tables import DenseTable
from gpp.problems.maze import Maze
from gpp.rollout import Rollout
from gpp.transitions import Transitions


def tr(s, a, r, s2, terminated=False):
    n = len(s)
    return Transitions(
        episode=np.arange(n),
        step=np.zeros(n),
        s=s,
        a=a,
        r=r,
        k=np.ones(n),
        s2=s2,
        terminated=np.full(n, terminated),
        truncated=np.zeros(n, bool),
        greedy=np.ones(n, bool),
    )


def test_priorities_threshold_and_pop():
    sw = Sweeper(4, 2, gamma=0.5, pq_min=0.1)
    table = DenseTable(4, 2)
    table.load(np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 0.0], [0.0, 0.0]]))
    # p = |r + 0.5 max Q(s2) - Q(s, a)|: (0,0)->s2=1: |0 + 1 - 0| = 1; (2,1): |0.05| below pq_min;
    # (3,0) twice: the last row wins (0.3, not 0.9).
    sw.prioritize(tr([0, 2, 3, 3], [0, 1, 0, 0], [0.0, 0.05, 0.9, 0.3], [1, 0, 0, 0]), table)
    assert sw.pq[0, 0] == 1.0 and sw.pq[2, 1] == 0.0 and sw.pq[3, 0] == 0.3
    assert sw.pop_start() == 0
    assert sw.pq[0].sum() == 0.0
    assert sw.pop_start() == 3
    assert sw.pop_start() is None


def test_archive_is_bounded_and_restarts_from_the_chosen_state():
    maze = Maze({"w": 10})
    sw = Sweeper(maze.n_states, maze.n_actions, gamma=0.9, per_state=2, capacity=16)
    rng = np.random.default_rng(0)
    for _ in range(20):
        state = maze.reset(rng, 8)
        sw.observe(state, maze.observe(state))
    assert (sw.owner >= 0).sum() == 16
    assert max(sw.archived(x) for x in range(maze.n_states)) <= 2
    assert sw.nbytes > 0
    x = next(x for x in range(maze.n_states) if sw.archived(x))
    sw.pq[x, 1] = 5.0
    sw.rowmax[x] = 5.0
    state = maze.reset(rng, 3)
    state["t"][:] = 7
    sw.restart(maze, state, np.array([False, True, True]), rng)
    s = maze.observe(state)
    assert s[1] == x  # highest priority, archived
    assert state["t"][1] == 0  # counters come from the fresh start
    assert sw.starts_archive == 1 and sw.starts_fresh == 1  # queue empty -> fresh start
    assert state["t"][0] == 7  # untouched row


def test_rollout_ids_timeout_and_determinism():
    maze = Maze({"w": 10})
    runs = []
    for _ in range(2):
        ro = Rollout(maze, EpsilonGreedy(4, greedy_prob=0.0), batch=8, seed=5, t_max=30)
        parts = [ro.step() for _ in range(100)]
        runs.append((Transitions.concat(parts), ro.pop_finished()))
    (b, fin), (b2, fin2) = runs
    for name in ("s", "a", "r", "s2", "episode", "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(b, name), getattr(b2, name))
    assert [f.length for f in fin] == [f.length for f in fin2]
    assert all(f.length <= 30 for f in fin)
    assert any(not f.terminated and f.length == 30 for f in fin)  # timed out
    ids = [f.episode for f in fin]
    assert len(set(ids)) == len(ids)
    # Rows of each episode have consecutive steps from 0.
    for e in np.unique(b.episode):
        steps = b.step[b.episode == e]
        assert steps.tolist() == list(range(len(steps)))
    assert b.truncated.sum() == sum(not f.terminated for f in fin)


def test_rollout_with_sweeper_starts():
    maze = Maze({"w": 10})
    sw = Sweeper(maze.n_states, maze.n_actions, gamma=0.9)
    table = DenseTable(maze.n_states, maze.n_actions)
    ro = Rollout(maze, EpsilonGreedy(4, greedy_prob=0.0), batch=8, seed=1, t_max=50, start=sw)
    for _ in range(200):
        b = ro.step()
        sw.prioritize(b, table)
    assert sw.starts_archive > 0


def test_visited_utility_is_the_full_sum():
    rng = np.random.default_rng(0)
    q = rng.standard_normal((5000, 3))
    v = VisitCounter(5000)
    v.add(rng.integers(0, 5000, 700) // 7)
    np.testing.assert_allclose(v.utility(q), utility(q, v.frequency()), rtol=1e-12)


def test_metrics():
    q = np.array([[1.0, 3.0], [2.0, 0.0], [0.0, 0.0]])
    v = VisitCounter(3)
    v.add(np.array([0, 0, 0, 1]), np.array([2, 2, 2, 2]))
    assert utility(q, v.frequency()) == 0.75 * 3 + 0.25 * 2
    assert v.utility(q) == 0.75 * 3 + 0.25 * 2  # over the visited rows only
    assert VisitCounter(3).utility(q) == utility(q, VisitCounter(3).frequency())  # uniform
    assert coverage(v.seen) == 1.0
    assert coverage(v.counts) == 2 / 3
    assert coverage(v.counts, np.array([True, True, False])) == 1.0
    b = tr([0], [0], [1.0], [1], terminated=False)
    assert sampled_td_error(q, b, 0.5) == abs(1.0 + 0.5 * 2.0 - 1.0)
