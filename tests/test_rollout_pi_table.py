"""The table-alone options of rollout policy iteration and the finer agent views."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from gpp import evaluation as ev
from gpp.learning.rollout_pi import FollowTable, learn_advantages, merge_rounds
from gpp.learning.sparse import SparseTable
from gpp.problems import make
from gpp.problems.agent_view import IDLE, MISSING

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_scale import _mid_episode, _permute_agents, _permute_tasks  # noqa: E402


def test_merge_keeps_the_old_rows_only_where_the_new_round_stored_nothing():
    old, new = SparseTable(10, 3), SparseTable(10, 3)
    old.assign(np.array([1, 1, 2, 4]), np.array([0, 2, 1, 0]), np.array([0.0, 0.3, 0.2, 0.0]))
    new.assign(np.array([2, 2, 5]), np.array([0, 1, 2]), np.array([0.0, -0.1, 0.4]))
    assert merge_rounds(new, old, 3) == 2  # states 1 and 4; 2 is the new round's
    assert np.allclose(
        new.rows(np.array([1, 2, 4, 5])), [[0, 0, 0.3], [0, -0.1, 0], [0] * 3, [0, 0, 0.4]]
    )


def test_follow_table_defers_to_its_base_where_the_table_has_no_row():
    p = make("vrp-agent", n=3, m=4)
    state = p.reset(np.random.default_rng(3), 64)
    s = p.observe(state)
    q = SparseTable(p.n_states, p.n_actions)
    known = s[:32]
    q.assign(known, np.full(32, 1), np.full(32, 0.5))  # slot 1 is better where known
    ones = lambda problem, st, ss: np.full(len(st), 2)  # noqa: E731 - a marked base
    got = FollowTable(q.view(), ones)(p, state, s)
    seen = np.isin(s, known)
    assert np.array_equal(got[seen], np.ones(seen.sum()))
    assert np.array_equal(got[~seen], np.full((~seen).sum(), 2))


def test_fresh_rounds_and_following_the_table_are_seeded_and_learn():
    p = make("vrp-agent", n=2, m=3, interrupt=True)
    kw = dict(episodes=300, batch=64, iterations=2, seed=4, fresh=True, follow="table")
    a, b = learn_advantages(p, **kw), learn_advantages(p, **kw)
    ka, va = a.learner.table.items()
    assert ka.size > 50
    assert np.array_equal(ka, b.learner.table.items()[0])
    assert np.array_equal(va, b.learner.table.items()[1])
    # Following the table changes the states trained on, so the table differs.
    c = learn_advantages(p, episodes=300, batch=64, iterations=2, seed=4, fresh=True)
    assert not np.array_equal(ka, c.learner.table.items()[0]) or not np.array_equal(
        va, c.learner.table.items()[1]
    )
    with pytest.raises(ValueError, match="follow"):
        learn_advantages(p, episodes=10, follow="planner")


@pytest.mark.parametrize("features", ["margin", "fine", "bottleneck", "order"])
def test_finer_views_are_invariant_under_agent_and_task_permutations(features):
    p = make("vrp-agent", n=3, m=5, features=features)
    state = _mid_episode(p, 5, 2)
    rng = np.random.default_rng(9)
    agent = p.decider(state)
    live = agent >= 0
    assert live.sum() > 10
    s, cand = p.agent_view(state, agent)
    assert (s >= 0).all() and (s < p.n_states).all()
    pa = rng.permutation(3)
    moved = _permute_agents(state, pa)
    s2, _ = p.agent_view(moved, np.where(live, np.argsort(pa)[np.maximum(agent, 0)], -1))
    assert np.array_equal(s2[live], s[live])
    moved, _ = _permute_tasks(state, rng.permutation(5))
    assert np.array_equal(p.agent_view(moved, agent)[0][live], s[live])
    # The decoded slot codes say which slots hold a candidate.
    ok = p.valid_actions(s)
    assert np.array_equal(ok[live], (cand != MISSING)[live] | (np.arange(3) == 0))


def test_finer_views_split_the_coarse_states_and_keep_greedy():
    coarse, fine = make("vrp-agent", n=3, m=5), make("vrp-agent", n=3, m=5, features="fine")
    state = _mid_episode(coarse, 7, 3)
    sc, sf = coarse.observe(state), fine.observe(state)
    assert np.unique(sf).size > np.unique(sc).size
    start = ev.start_states(coarse, 50, 3)
    g1 = ev.run_policy(coarse, ev.greedy_policy, start)
    g2 = ev.run_policy(fine, ev.greedy_policy, start)
    assert np.array_equal(g1.steps, g2.steps)
    assert IDLE not in coarse.candidates(state, coarse.decider(state))[:, 1:]


def test_order_view_action_round_trips_to_the_real_task():
    p = make("vrp-agent", n=2, m=4, features="order", interrupt=True)
    state = p.reset(np.random.default_rng(2), 128)
    for a in range(p.n_actions):
        st = state.copy()
        agent = p.decider(st)
        cand = p.candidates(st, agent)
        s = p.observe(st)
        assert np.array_equal(p.valid_actions(s), (cand != MISSING) | (np.arange(3) == 0))
        p.decide(st, np.full(len(st), a), np.random.default_rng(0))
        got = st["alloc"][np.arange(len(st)), agent] - 1
        want = np.where(cand[:, a] == MISSING, cand[:, 0], cand[:, a])
        assert np.array_equal(got, np.where(want == IDLE, -1, want))
        assert (st["t"] == 0).all()  # the other agent is still to decide: no time passed


def test_schedule_makespan_of_one_agent_is_its_nearest_neighbour_tour():
    p = make("vrp-agent", n=1, m=4, features="order")
    state = p.reset(np.random.default_rng(5), 32)
    agent = p.decider(state)
    cand = p.candidates(state, agent)
    cost = p.cost_matrix(state)[:, 0]  # (B, m)
    hop = p.times_from(state, state["task"])  # (B, m, m)
    b = np.arange(len(state))
    t = np.maximum(cand, 0)
    got = p.schedule_makespan(state, np.maximum(agent, 0), cand, cost[b[:, None], t])
    for i in range(len(state)):
        for k in range(p.K):
            if cand[i, k] < 0:
                continue
            at, total, left = cand[i, k], cost[i, cand[i, k]], set(range(4)) - {cand[i, k]}
            while left:
                nxt = min(left, key=lambda j: hop[i, at, j])
                total, at = total + hop[i, at, nxt], nxt
                left.remove(nxt)
            assert np.isclose(got[i, k], total)


def test_schedule_makespan_counts_busy_agents_and_never_beats_the_own_leg():
    p = make("vrp-agent", n=3, m=5, features="order")
    state = _mid_episode(p, 6, 2)
    agent = p.decider(state)
    live = agent >= 0
    assert live.sum() > 10 and (state["alloc"][live] > 0).any()
    ag = np.maximum(agent, 0)
    b = np.arange(len(state))
    cand = p.candidates(state, agent)
    t = np.maximum(cand, 0)
    cost = p.cost_matrix(state)
    mine = cost[b[:, None], ag[:, None], t]
    est = p.schedule_makespan(state, ag, cand, mine)
    own = np.where(
        state["alloc"] > 0,
        np.take_along_axis(cost, np.maximum(state["alloc"] - 1, 0)[:, :, None], 2)[..., 0],
        0.0,
    )
    ok = live[:, None] & (cand >= 0)
    assert (est[ok] >= mine[ok] - 1e-9).all()
    assert (est >= own.max(axis=1)[:, None] - 1e-9)[ok].all()


@pytest.mark.parametrize("features", ["order", "bottleneck"])
def test_makespan_views_are_invariant_where_greedy_leaves_the_agent_idle(features):
    # Slot 0 idle with a real task in slot 1 (3 agents, 3 tasks: about a fifth of greedy's
    # decisions): the other slots' makespans must be compared with idling, not with
    # whichever task has index 0 (the bottleneck view did until 2026-12-22).
    p = make("vrp-agent", n=3, m=3, features=features, interrupt=True)
    state = _mid_episode(p, 11, 0)
    rng = np.random.default_rng(4)
    seen = 0
    for _ in range(6):
        agent = p.decider(state)
        cand = p.candidates(state, agent)
        idle = (agent >= 0) & (cand[:, 0] == IDLE) & (cand[:, 1] >= 0)
        seen += idle.sum()
        s = p.agent_view(state, agent)[0]
        for _ in range(3):
            moved, _ = _permute_tasks(state, rng.permutation(3))
            assert np.array_equal(p.agent_view(moved, agent)[0][idle], s[idle])
        p.decide(state, p.greedy(state), rng)
    assert seen > 20
