"""The compiled agent-centric view gives the state ids and candidates of the numpy
formulation it replaced (tests/agent_view_plain.py), so tables learned before it still
read the same states."""

import dataclasses

import numpy as np
import pytest
from agent_view_plain import PlainAgentView

from gpp.problems import make
from gpp.problems.agent_view import FEATURES


def _states(p, seed: int):
    """Start states and states part-way through episodes under random slots (fewer rows
    at 10x30, where the numpy reference is slow and every row has many decisions)."""
    batch = 96 if p.n_agents * p.n_tasks <= 30 else 16
    rng = np.random.default_rng(seed)
    state = p.reset(rng, batch)
    out = [state.copy()]
    for _ in range(3 * p.n_agents):
        p.decide(state, rng.integers(0, p.n_actions, len(state)), rng)
        out.append(state.copy())
    return out


def _pair(features: str, **params):
    p = make("vrp-agent", features=features, **params)
    return p, PlainAgentView(p.params)


CASES = [
    {"n": 2, "m": 3},
    {"n": 3, "m": 3, "interrupt": True},
    {"n": 2, "m": 4, "k": 4},
    {"n": 1, "m": 1},
    {"n": 3, "m": 5, "layout": "clustered", "k": 6},
    {"n": 4, "m": 2, "agent": "grid", "interrupt": True},
    {"n": 10, "m": 30, "interrupt": True},
]


@pytest.mark.parametrize("features", sorted(FEATURES))
@pytest.mark.parametrize("case", range(len(CASES)))
def test_compiled_view_is_the_numpy_view(features, case):
    params = CASES[case]
    p, plain = _pair(features, **params)
    seen = set()
    for state in _states(p, seed=case):
        np.testing.assert_array_equal(p.decider(state), plain.decider(state))
        agents = [p.decider(state), np.full(len(state), -1)]
        agents += [np.full(len(state), i) for i in range(p.n_agents)]  # busy ones too
        for agent in agents:
            s, cand = p.agent_view(state, agent)
            s0, cand0 = plain.agent_view(state, agent)
            np.testing.assert_array_equal(cand, cand0)
            np.testing.assert_array_equal(s, s0)
            np.testing.assert_array_equal(p.candidates(state, agent), cand0)
            seen.update(s.tolist())
    # The states were not all alike: the comparison reached many ids.
    assert len(seen) > (5 if p.n_tasks > 1 else 1)


@pytest.mark.parametrize("case", range(len(CASES)))
def test_compiled_schedule_is_the_numpy_schedule(case):
    p, plain = _pair("order", **CASES[case])
    for state in _states(p, seed=10 + case):
        agent = p.decider(state)
        ag = np.maximum(agent, 0)
        cand = plain.candidates(state, agent)
        b = np.arange(len(state))[:, None]
        mine = p.cost_matrix(state)[b, ag[:, None], np.maximum(cand, 0)]
        got = p.schedule_makespan(state, ag, cand, mine)
        np.testing.assert_array_equal(got, plain.schedule_makespan(state, ag, cand, mine))


def test_a_whole_episode_is_unchanged():
    """Seeded random episodes on 3x3 with the order view: every observed id and every
    allocation equal under both views (decisions change the state the next one reads)."""
    p, plain = _pair("order", n=3, m=3, interrupt=True)
    rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
    a, b = p.reset(np.random.default_rng(5), 64), plain.reset(np.random.default_rng(5), 64)
    for _ in range(40):
        sa, sb = p.observe(a), plain.observe(b)
        np.testing.assert_array_equal(sa, sb)
        act = rng_a.integers(0, p.n_actions, len(a))
        assert np.array_equal(act, rng_b.integers(0, p.n_actions, len(b)))
        p.decide(a, act, rng_a)
        plain.decide(b, act, rng_b)
        for name in a.arrays:
            np.testing.assert_array_equal(a[name], b[name])
    assert p.done(a).all()


def test_plain_view_is_a_real_reference():
    """The reference really is the numpy code: its methods are its own, not the kernels'."""
    for name in ("decider", "candidates", "agent_view", "schedule_makespan"):
        assert getattr(PlainAgentView, name) is not getattr(type(make("vrp-agent")), name)
    p = make("vrp-agent", features="order")
    assert dataclasses.asdict(PlainAgentView(p.params).params) == dataclasses.asdict(p.params)
