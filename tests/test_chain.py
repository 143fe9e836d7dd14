"""The chain walk, the worked example of adding a problem: registered, seeded, learnable,
and its value iteration agrees with the closed form."""

import numpy as np
import pytest

from gpp.problems import capabilities, make
from gpp.train import make_config, train


def test_value_iteration_is_the_closed_form():
    chain = make("chain", length=6)
    q = chain.value_iteration(gamma=0.9)
    s = np.arange(chain.goal)
    np.testing.assert_allclose(q[s, 1], 0.9 ** (chain.goal - 1 - s))
    assert capabilities("chain").value_iteration and capabilities("chain").deterministic(
        chain.params
    )


def test_seeded_episodes_are_deterministic():
    chain = make("chain", length=5, p_fail=0.3)
    runs = []
    for _ in range(2):
        rng = np.random.default_rng(3)
        state = chain.reset(rng, 16)
        trace = [chain.decide(state, chain.greedy(state), rng).reward.copy() for _ in range(20)]
        runs.append(np.stack(trace))
    assert np.array_equal(*runs)


def test_q_lambda_learns_the_optimal_policy():
    # pi_3 seeds exploration with the heuristic; with ties broken towards action 0 (left)
    # an unseeded table would first learn to walk away from the goal.
    cfg = {"problem": "chain", "episodes": 200, "batch": 16, "policy": "pi3"}
    result = train(make_config(cfg))
    q = result.snapshot.q
    assert (q[:-1].argmax(axis=1) == 1).all()


def test_bad_parameter_is_one_line():
    from gpp.params import ParamError

    with pytest.raises(ParamError, match="parameter 'length'"):
        make("chain", length=1)
