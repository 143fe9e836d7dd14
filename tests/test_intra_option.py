"""Intra-option learning (TrainConfig.intra_option): off, training is bit for bit what it
was before the flag existed; on, every extra update is the executed option restarted from
a state it passed through, with the rest of its reward and duration."""

import hashlib

import numpy as np
import pytest

from gpp.config import make_config
from gpp.learning.intra_option import IntraOption, check_supported
from gpp.params import ParamError
from gpp.problems import make
from gpp.train import train

RUN = {
    "problem": "vrp",
    "overrides": {
        "n": 2,
        "m": 3,
        "c": 5,
        "cost_scale": "relative",
        "r_nloiter": 0.0,
        "r_ndualalloc": 0.0,
    },
    "learner": "smdp_q",
    "policy": "pi3",
    "alpha": 0.5,
    "alpha_d": 0.05,
    "gamma": 0.99,
    "eta": 0.5,
    "epsilon_min": 0.2,
    "epsilon_max": 0.9,
    "episodes": 1000,
    "batch": 64,
    "seed": 3,
    "record_every": 1000,
}
# sha256 of the episode lengths of RUN, recorded on commit 30e90a6, before the flag and
# gpp/learning/intra_option.py existed: the same lengths mean the same decisions, episode
# for episode. The table's exact bytes depend on the CPU's floating-point paths (on
# another machine, same numpy, the last bits of a few values differed while every length
# was equal), so its digest is taken after rounding to 8 decimals (|Q| < 1 here), recorded
# 2026-12-19 on numpy 2.2.6 and 2.4.6 alike.
BEFORE_LENGTHS = "681df24eab37a2c7ff73f02c2cd27c6291ca86404b0ede44325e6aff077417ec"
BEFORE_Q_8 = "929e97b8236d925e12929a5b9ac7a311b4071ae282e9d493ad8f59965b1a2023"


def _digest(a) -> str:
    return hashlib.sha256(np.ascontiguousarray(np.asarray(a), np.float64).tobytes()).hexdigest()


def test_flag_off_learns_bit_for_bit_as_before():
    cfg = make_config(RUN)
    assert cfg.intra_option is False
    res = train(cfg)
    assert _digest(res.lengths) == BEFORE_LENGTHS
    assert _digest(np.round(np.asarray(res.snapshot.q), 8)) == BEFORE_Q_8
    assert "intra_option_updates" not in res.extra


def test_flag_on_adds_updates_from_the_same_trajectories():
    off = train(make_config(RUN))
    on = train(make_config({**RUN, "intra_option": True}))
    assert on.extra["intra_option_updates"] > 0
    assert not np.array_equal(np.asarray(on.snapshot.q), np.asarray(off.snapshot.q))


@pytest.mark.parametrize("size", [(2, 3), (2, 4)])
def test_every_extra_update_is_the_executed_option_from_a_state_it_passed(size):
    n, m = size
    gamma = 0.99
    p = make("vrp", n=n, m=m, c=4, cost_scale="relative", r_nloiter=-1.0, r_ndualalloc=-1.0)
    io = IntraOption(p)
    rng = np.random.default_rng(0)
    state = p.reset(rng, 200)
    checked = 0
    for _ in range(6):
        live = ~p.done(state)
        if not live.any():
            break
        s = p.observe(state)
        valid = p.valid_actions(s)
        # Random valid options, so dual allocations and idle agents occur too.
        action = np.array([rng.choice(np.flatnonzero(v)) for v in valid])
        pre = state.copy()
        dec = io.decide(state, action, rng, gamma)
        s2 = p.observe(state)
        extra = io.pop()
        rows, tau, s_mid, mid = io.passed(pre, s, action, dec)
        assert len(extra) == len(rows)
        np.testing.assert_array_equal(extra.s, s_mid)
        np.testing.assert_array_equal(extra.a, action[rows])
        np.testing.assert_array_equal(extra.s2, s2[rows])
        np.testing.assert_array_equal(extra.terminated, dec.terminated[rows])
        assert np.all((tau > 0) & (tau < dec.duration[rows]))
        np.testing.assert_array_equal(p.observe(mid), s_mid)
        # Distinct per decision and never the option's own start state.
        pairs = set(zip(rows.tolist(), s_mid.tolist(), strict=True))
        assert len(pairs) == len(rows)
        assert np.all(s_mid != s[rows])
        # Restarting the option from the passed-through full state gives the same end,
        # in the remaining time, with the remaining reward.
        again = mid.copy()
        d2 = p.decide(again, action[rows], np.random.default_rng(1), gamma)
        np.testing.assert_allclose(d2.duration, extra.k, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(d2.reward, extra.r, rtol=1e-9, atol=1e-9)
        np.testing.assert_array_equal(d2.terminated, extra.terminated)
        np.testing.assert_array_equal(p.observe(again), extra.s2)
        np.testing.assert_allclose(again["pos"], state["pos"][rows], atol=1e-6)
        checked += len(rows)
        p.reset_where(state, p.done(state), rng)
    assert checked > 100


def test_the_wrapped_decision_is_the_problems_own():
    p = make("vrp", n=2, m=3)
    a, b = p.reset(np.random.default_rng(4), 50), None
    b = a.copy()
    act = p.greedy(a)
    d1 = p.decide(a, act, np.random.default_rng(9), 0.99)
    d2 = IntraOption(p).decide(b, act, np.random.default_rng(9), 0.99)
    for key in ("pos", "done", "alloc", "t", "dist"):
        np.testing.assert_array_equal(a[key], b[key])
    np.testing.assert_array_equal(d1.reward, d2.reward)
    np.testing.assert_array_equal(d1.duration, d2.duration)


@pytest.mark.parametrize(
    ("problem", "over", "learner"),
    [
        ("taxi", {}, "smdp_q"),
        ("vrp", {"time": "stepped"}, "smdp_q"),
        ("vrp", {"task": "wandering"}, "smdp_q"),
        ("vrp", {"view": "mdp"}, "smdp_q"),
        ("vrp", {}, "q_lambda"),
    ],
)
def test_unsupported_settings_are_refused_in_one_line(problem, over, learner):
    with pytest.raises(ParamError) as e:
        check_supported(make(problem, **over), learner)
    assert "intra_option" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ParamError):
        train(
            make_config(
                {
                    **RUN,
                    "problem": problem,
                    "overrides": over,
                    "learner": learner,
                    "intra_option": True,
                    "episodes": 10,
                }
            )
        )
