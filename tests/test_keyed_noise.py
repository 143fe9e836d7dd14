"""Noise keyed by row (gpp/keyed_noise.py): rows with one key meet the same noise wherever
they sit in a batch and however it shrinks; other keys get other noise; the draws are
uniform and normal; a batch without keys draws from the generator as before."""

import numpy as np
import pytest

from gpp import evaluation as ev
from gpp.keyed_noise import KEY, KeyedNoise, row_keys, set_keys
from gpp.learning.lookahead import run_to_end
from gpp.problems import make
from gpp.problems.base import Batch


@pytest.mark.parametrize("world", [dict(p_fail=0.2), dict(env="windy"), dict(task="wandering")])
def test_a_key_gives_a_row_the_same_future_wherever_it_sits(world):
    p = make("vrp-agent", n=2, m=3, interrupt=True, **world)
    start = ev.start_states(p, 6, 4)
    # Row 0 twice, at the front and at the back of a batch whose other rows differ and
    # end at other times, so the simulator's sub-batches shrink around it.
    order = np.array([0, 1, 2, 3, 4, 5, 0])
    sim = start.take(order)
    keys = row_keys(9, rows=6)[order]
    set_keys(sim, keys)
    run_to_end(p, sim, ev.greedy_policy, np.random.default_rng(0), p.t_max)
    assert p.done(sim).all()
    for k in ("pos", "t", "dist", "task"):
        np.testing.assert_array_equal(sim[k][0], sim[k][-1])
    # Alone in its own batch, on another generator, the row still goes the same way.
    alone = start.take(np.array([0]))
    set_keys(alone, keys[:1])
    run_to_end(p, alone, ev.greedy_policy, np.random.default_rng(123), p.t_max)
    np.testing.assert_array_equal(alone["t"], sim["t"][:1])
    # Another key is another future.
    other = start.take(np.array([0]))
    set_keys(other, row_keys(10, rows=1))
    run_to_end(p, other, ev.greedy_policy, np.random.default_rng(0), p.t_max)
    assert not np.array_equal(other["pos"], alone["pos"])


def test_without_keys_the_generator_drives_the_simulator_as_before():
    p = make("vrp-agent", n=2, m=3, interrupt=True, p_fail=0.2)
    start = ev.start_states(p, 8, 4)
    a, b = start.copy(), start.copy()
    run_to_end(p, a, ev.greedy_policy, np.random.default_rng(5), p.t_max)
    run_to_end(p, b, ev.greedy_policy, np.random.default_rng(5), p.t_max)
    assert KEY not in a.arrays
    np.testing.assert_array_equal(a["t"], b["t"])
    c = start.copy()
    run_to_end(p, c, ev.greedy_policy, np.random.default_rng(6), p.t_max)
    assert not np.array_equal(a["pos"], c["pos"])


def test_keyed_draws_are_uniform_and_normal_and_differ_by_call_and_step():
    state = Batch({"t": np.zeros(20_000)})
    set_keys(state, row_keys(1, rows=20_000))
    noise = KeyedNoise(state)
    u = noise.random((20_000, 3))
    z = noise.standard_normal((20_000, 2))
    assert 0.0 <= u.min() and u.max() < 1.0
    assert abs(u.mean() - 0.5) < 0.01 and abs(u.var() - 1 / 12) < 0.003
    assert abs(z.mean()) < 0.02 and abs(z.std() - 1.0) < 0.02
    assert abs(np.corrcoef(u[:, 0], u[:, 1])[0, 1]) < 0.03
    again = KeyedNoise(state)  # the same integer step again: a cut step's second part
    assert not np.array_equal(again.random((20_000, 3)), u)
    state["t"] = state["t"] + 1.0
    later = KeyedNoise(state)
    assert abs(np.corrcoef(later.random((20_000, 3))[:, 0], u[:, 0])[0, 1]) < 0.03
    with pytest.raises(ValueError, match="20000 rows"):
        later.random((5, 3))


@pytest.mark.parametrize("samples", [1, 4])
def test_a_lookahead_never_replays_a_keyed_episodes_own_noise(samples):
    """A policy test may key its episodes (common noise for every policy); a lookahead
    without common numbers of its own then scores on the generator's futures, exactly as
    on the same episodes unkeyed, not on the episode's real future."""
    from gpp.learning.lookahead import LookaheadPolicy

    p = make("vrp", n=2, m=3, p_fail=0.2)
    start = ev.start_states(p, 8, 4)
    keyed = start.copy()
    set_keys(keyed, row_keys(3, rows=8))
    s = p.observe(start)
    look = LookaheadPolicy([ev.greedy_policy], samples=samples)
    plain = look.scores(p, start, s, rng=np.random.default_rng(7))
    with_keys = look.scores(p, keyed, s, rng=np.random.default_rng(7))
    np.testing.assert_array_equal(with_keys, plain)
    assert KEY in keyed.arrays  # the episode keeps its own keys
