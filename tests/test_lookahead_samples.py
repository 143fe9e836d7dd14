"""The lookahead's averaged futures (samples = K, common random numbers) and the
insertion-route base policy."""

import numpy as np
import pytest

from gpp import evaluation as ev
from gpp.keyed_noise import noise_for
from gpp.learning.lookahead import LookaheadPolicy, run_to_end
from gpp.learning.route_base import RouteBase, plan_routes
from gpp.problems import make
from gpp.problems.base import Batch, Decision, Problem


def test_one_sample_is_the_single_batch_lookahead():
    """K = 1 (the default) scores every (row, action) in one batch on one generator
    seeded by (seed, decision): the lookahead the published rows were measured with."""
    p = make("vrp-agent", n=2, m=3, interrupt=True, p_fail=0.1)
    start = ev.start_states(p, 20, 5)
    s = p.observe(start)
    got = LookaheadPolicy([ev.greedy_policy], seed=7).scores(p, start, s)

    B, A = len(start), p.n_actions
    rng = np.random.default_rng([7, 0])
    first = start.take(np.repeat(np.arange(B), A))
    p.decide(first, np.tile(np.arange(A), B), rng, budget=np.maximum(p.t_max - first["t"], 0))
    run_to_end(p, first, ev.greedy_policy, rng, p.t_max)
    m = p.episode_metrics(first)
    want = m["steps"] + 1e-6 * m["distance"] / (1.0 + m["distance"].max())
    want = np.where(p.valid_actions(s), want.reshape(B, A), np.inf)
    np.testing.assert_array_equal(got, want)
    again = LookaheadPolicy([ev.greedy_policy], seed=7, samples=1, crn=False)
    np.testing.assert_array_equal(again.scores(p, start, s), got)


def test_futures_agree_on_a_deterministic_world():
    """Static vrp draws nothing: K futures, with or without common numbers, all give the
    single future's completion (up to the sub-1e-6 distance tie-breaker)."""
    p = make("vrp-agent", n=2, m=4, interrupt=True)
    start = ev.start_states(p, 16, 3)
    s = p.observe(start)
    one = LookaheadPolicy([ev.greedy_policy]).scores(p, start, s)
    for crn in (False, True):
        many = LookaheadPolicy([ev.greedy_policy], samples=3, crn=crn).scores(p, start, s)
        np.testing.assert_array_equal(np.isfinite(many), np.isfinite(one))
        ok = np.isfinite(one)
        np.testing.assert_allclose(many[ok], one[ok], atol=2e-6, rtol=0)


class _NoisyStep(Problem):
    """One decision ends the episode after ``action`` plus a uniform draw of time: the
    completion of every action differs by exactly the action only if its draw is common."""

    name, smdp, n_agents, n_tasks, n_states, n_actions, t_max = "noisy", True, 1, 1, 1, 3, 100

    def reset(self, rng, batch):
        return Batch({"t": np.zeros(batch), "done": np.zeros((batch, 1), bool)})

    def observe(self, state):
        return np.zeros(len(state), np.int64)

    def greedy(self, state):
        return np.zeros(len(state), np.int64)

    def decide(self, state, action, rng, gamma=1.0, budget=None):
        live = ~self.done(state)
        u = noise_for(state, rng).random(len(state))  # how a problem offers common numbers
        state["t"] = np.where(live, state["t"] + action + u, state["t"])
        state["done"] = state["done"] | live[:, None]
        return Decision(np.zeros(len(state)), live * 1.0, live, np.zeros(len(state), bool))


def test_common_random_numbers_give_every_action_of_a_row_the_same_future():
    p = _NoisyStep()
    state = p.reset(None, 50)
    s = p.observe(state)
    crn = LookaheadPolicy([ev.greedy_policy], samples=4, crn=True).scores(p, state, s)
    # (atol: the distance tie-breaker adds under 1e-6)
    np.testing.assert_allclose(
        crn - crn[:, :1], np.broadcast_to([0.0, 1.0, 2.0], crn.shape), atol=2e-6
    )
    # The rows themselves still get different futures, and K of them are averaged.
    assert np.ptp(crn[:, 0]) > 0.05
    indep = LookaheadPolicy([ev.greedy_policy], samples=4, crn=False).scores(p, state, s)
    assert np.abs(indep - indep[:, :1] - [0.0, 1.0, 2.0]).max() > 0.05


def test_samples_must_be_positive():
    with pytest.raises(ValueError, match="samples must be >= 1"):
        LookaheadPolicy([ev.greedy_policy], samples=0)


def test_routes_cover_every_open_unclaimed_task_once_and_keep_allocations():
    p = make("vrp-agent", n=4, m=6, interrupt=True)
    state = ev.start_states(p, 40, 2)
    # Move on a few decisions so some tasks are done and some agents allocated.
    rng = np.random.default_rng(0)
    for _ in range(5):
        p.decide(state, ev.greedy_policy(p, state, p.observe(state)), rng)
    for rule in ("cheapest", "regret"):
        route = plan_routes(p, state, rule)
        alloc = state["alloc"]
        np.testing.assert_array_equal(np.where(alloc > 0, route[:, :, 0], -1), alloc - 1)
        for b in range(len(state)):
            seen = route[b][route[b] >= 0]
            assert len(seen) == len(set(seen.tolist()))
            want = set(np.flatnonzero(~state["done"][b]).tolist())
            assert set(seen.tolist()) == want, (b, rule)


def test_lookahead_over_the_route_base_never_loses_to_it():
    """The rollout guarantee holds for any state-feedback base: per episode, on static
    instances, the lookahead over the route base is never longer than the base."""
    p = make("vrp-agent", n=3, m=5, interrupt=True)
    start = ev.start_states(p, 30, 11)
    base = ev.run_policy(p, RouteBase("regret"), start)
    look = ev.run_policy(p, LookaheadPolicy([RouteBase("regret")]), start)
    assert base.completed.all() and look.completed.all()
    assert (look.length <= base.length + 1e-9).all()
    assert look.length.mean() < base.length.mean()


class _FlatNoisy(_NoisyStep):
    """Every action ends the episode after the same uniform draw of 0-10 steps: no action
    is better, so any preference the lookahead shows is the noise's."""

    def decide(self, state, action, rng, gamma=1.0, budget=None):
        live = ~self.done(state)
        u = noise_for(state, rng).random(len(state)) * 10
        state["t"] = np.where(live, state["t"] + u, state["t"])
        state["done"] = state["done"] | live[:, None]
        return Decision(np.zeros(len(state)), live * 1.0, live, np.zeros(len(state), bool))


def _always_one(problem, state, s):
    return np.ones(len(state), np.int64)


def test_protect_keeps_the_incumbent_where_only_noise_prefers_another():
    p = _FlatNoisy()
    state = p.reset(None, 400)
    s = p.observe(state)
    plain = LookaheadPolicy([_always_one], samples=4)(p, state, s)
    guarded = LookaheadPolicy([_always_one], samples=4, protect=2.0)
    got = guarded(p, state, s)
    # Without protection the noisiest-lucky action wins: any of the three, about evenly.
    assert 0.2 < (plain == 1).mean() < 0.5
    # With it, another action wins only where it is 2 standard errors shorter: on 4
    # futures (3 degrees of freedom) that happens by chance about 7% of the time per rival.
    assert (got == 1).mean() > 0.8
    assert guarded.kept == int(((got == 1) & (plain != 1)).sum()) and guarded.decided == 400


def test_protect_takes_a_real_improvement_and_keeps_the_deterministic_guarantee():
    # Common numbers: action a ends after a + u, the same u for every a: the paired
    # difference to the incumbent (action 1) is exactly -1 for action 0, se 0.
    p = _NoisyStep()
    state = p.reset(None, 50)
    got = LookaheadPolicy([_always_one], samples=3, crn=True, protect=3.0)(
        p, state, p.observe(state)
    )
    assert (got == 0).all()
    # Static vrp: never longer than the base it protects, episode by episode.
    v = make("vrp-agent", n=2, m=3, interrupt=True)
    start = ev.start_states(v, 40, 2)
    base = ev.run_policy(v, ev.greedy_policy, start, seed=0)
    look = LookaheadPolicy([ev.greedy_policy], samples=2, protect=1.0)
    guarded = ev.run_policy(v, look, start, seed=0)
    assert (guarded.length <= base.length + 1e-9).all()
    assert guarded.length.mean() < base.length.mean()


def test_protect_needs_two_futures():
    with pytest.raises(ValueError, match="protect needs samples >= 2"):
        LookaheadPolicy([ev.greedy_policy], protect=1.0)
    with pytest.raises(ValueError, match="protect must be a finite number"):
        LookaheadPolicy([ev.greedy_policy], samples=2, protect=-1.0)
