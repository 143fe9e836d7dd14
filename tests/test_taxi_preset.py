"""Taxi in the fleet learns something worth having (issue 9): `gpp train taxi` at a small
budget gives a table no worse than greedy and a lookahead clearly better, and what the
actors run on taxi (the preset's behaviour) never reads a waiting fare's hidden
destination."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gpp import evaluation as ev
from gpp.config import make_config, run_defaults
from gpp.learning.observed_lookahead import ObservedLookahead
from gpp.learning.rollout_pi import AdvantageRollout, LookaheadBehaviour
from gpp.problems.taxi import WAITING
from gpp.train import build_policy, build_rollout, make_problem

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def preset(**change):
    return make_config({**run_defaults("taxi"), **change})


def other_destinations(problem, state, seed=99):
    """The same states with every waiting fare's true destination moved elsewhere."""
    other = state.copy()
    draw = np.random.default_rng(seed).random(other["dest"].shape) * problem.params.w
    waiting = (other["status"] == WAITING)[..., None]
    other["dest"] = np.where(waiting, draw, other["dest"])
    assert not np.allclose(other["dest"], state["dest"])
    return other


def test_gpp_train_taxi_at_its_defaults_is_no_worse_than_greedy(tmp_path):
    """On main before the preset (q_lambda defaults) the fleet's table was +75% against
    greedy; here the preset at a small budget, as a real `gpp train` process."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "cli", "train", "taxi", "--episodes", "128", "--quiet"]
    r = subprocess.run(
        [*cmd, "--out", str(out), "--no-estimate"],
        capture_output=True, text=True, timeout=420, env=ENV, cwd=ROOT,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["config"]["learner"] == "rollout_pi"
    rows = {row["policy"]: row for row in metrics["policy_test"]}
    assert set(rows) == {"learned", "learned_lookahead", "greedy", "route"}
    assert rows["learned"]["episodes"] == 100 and rows["learned"]["timeouts"] == 0
    # Noise: 100 paired test episodes give the table a standard error of about 1 point
    # (measured: -1.6% at 128-500 episodes); +75% is far outside it.
    assert rows["learned"]["gap_to_greedy"] < 0.02, rows["learned"]
    assert rows["learned_lookahead"]["gap_to_greedy"] < -0.05, rows["learned_lookahead"]
    # Action 0 is the route plan (reference=route): measured 9.3% shorter than greedy on
    # 500 test episodes, 11.0% on these 100.
    assert rows["route"]["gap_to_greedy"] < -0.06, rows["route"]


def test_the_preset_makes_advantage_rows_against_greedy():
    """Action 0 is greedy's option (greedy_first), so every decision gives rows: on the
    plain joint view slot 0 is "every cab idle", never valid, and nothing was learned."""
    config = preset(batch=8)
    problem = make_problem(config.problem, config.overrides)
    policy = build_policy(config, problem)
    assert isinstance(policy, LookaheadBehaviour) and policy.observed
    rollout = build_rollout(config, problem, policy, seed=3)
    assert isinstance(rollout, AdvantageRollout)
    rows = rollout.step()
    assert len(rows) > 8 and np.isfinite(rows.r).all()
    assert (rows.a == 0).sum() == 8 and (rows.r[rows.a == 0] == 0).all()


@pytest.mark.parametrize("crn", [False, True])
@pytest.mark.parametrize("variant", ["loiter", "noloiter"])
def test_the_fleets_lookahead_never_reads_a_waiting_fares_destination(variant, crn):
    """The actors' behaviour on taxi (build_policy of the preset): the same observable
    state with other true destinations gives the same scores and decisions, and a
    destination no rollout may read (NaN) changes nothing either; with common random
    numbers (lookahead_crn) as without."""
    config = preset(overrides={"greedy_first": True, "variant": variant}, lookahead_crn=crn)
    problem = make_problem(config.problem, config.overrides)
    policy = build_policy(config, problem)
    assert policy.crn is crn and policy.lookahead(ev.greedy_policy).crn is crn
    state = ev.start_states(problem, 6, 4)
    q = np.random.default_rng(0).normal(size=(problem.n_states, problem.n_actions))
    s = problem.observe(state)
    poisoned = state.copy()
    waiting = (poisoned["status"] == WAITING)[..., None]
    poisoned["dest"] = np.where(waiting, np.nan, poisoned["dest"])
    picks = []
    for version in (state, other_destinations(problem, state), poisoned):
        np.testing.assert_array_equal(problem.observe(version), s)
        choice = policy.act(q, s, version, np.arange(6), np.random.default_rng(5))
        assert np.isfinite(choice.scores[:, 0]).all()
        picks.append(choice)
    for other in picks[1:]:
        np.testing.assert_array_equal(other.scores, picks[0].scores)
        np.testing.assert_array_equal(other.action, picks[0].action)
    # What the test-time lookahead row runs is the observed lookahead too.
    assert isinstance(policy.lookahead(ev.table_policy(q)), ObservedLookahead)


def test_the_sum_objective_scores_length_plus_distance():
    """ObservedLookahead(objective="sum"), what scripts/taxi_preset_sweep.py --objective sum
    gives the actors: normalised length plus distance of the completion, the makespan
    breaking ties only."""
    from gpp.learning.lookahead import run_to_end

    problem = make_problem("taxi", {"greedy_first": True})
    sim = ev.start_states(problem, 5, 2)
    run_to_end(problem, sim, ev.greedy_policy, np.random.default_rng(0), problem.t_max)
    m = problem.episode_metrics(sim)
    score = ObservedLookahead([ev.greedy_policy], objective="sum")._score(problem, sim)
    np.testing.assert_allclose(score, m["length"] + m["distance"], rtol=1e-5)
    import dataclasses

    from gpp.config import TrainConfig
    from gpp.learning.observed_lookahead import OBJECTIVES

    (field,) = [f for f in dataclasses.fields(TrainConfig) if f.name == "lookahead_objective"]
    assert field.metadata["choices"] == OBJECTIVES  # the config offers what scores exist
    assert make_config({}).lookahead_objective == "length"  # what runs score by default
    config = preset(lookahead_objective="sum")
    policy = build_policy(config, make_problem(config.problem, config.overrides))
    assert policy.lookahead(ev.greedy_policy).objective == "sum"


def test_common_random_numbers_need_the_lookahead_policy():
    from gpp.params import ParamError

    with pytest.raises(ParamError, match="'lookahead_crn' = true needs policy=lookahead"):
        make_config({"problem": "vrp", "lookahead_crn": True})


def test_with_common_random_numbers_every_action_plans_on_the_same_destinations():
    """lookahead_crn: the hidden destinations each action's copy plans on are one draw per
    row and future, shared by the actions of the row (without it each has its own)."""
    problem = make_problem("taxi", {"greedy_first": True, "reference": "route"})
    state = ev.start_states(problem, 3, 8)
    seen = {}
    for crn in (False, True):
        look = ObservedLookahead([ev.greedy_policy], crn=crn)
        drawn = []
        original = look._hide

        def record(prob, batch, rng, original=original, drawn=drawn):
            original(prob, batch, rng)
            drawn.append(batch["dest"].copy())

        look._hide = record
        look.scores(problem, state, problem.observe(state), rng=np.random.default_rng(1))
        seen[crn] = drawn
    # Without crn: one batch of B x A rows, each row's destinations its own draw.
    (flat,) = seen[False]
    per_row = flat.reshape(3, problem.n_actions, *flat.shape[1:])
    assert not np.allclose(per_row[:, 0], per_row[:, 1])
    # With crn: the same one batch, every action of a row with the row's draws.
    (keyed,) = seen[True]
    per_row = keyed.reshape(3, problem.n_actions, *keyed.shape[1:])
    for a in range(1, problem.n_actions):
        np.testing.assert_array_equal(per_row[:, a], per_row[:, 0])


def test_an_objective_other_than_length_needs_hidden_state():
    """vrp's lookahead scores the makespan only: another objective is refused in one line."""
    from gpp.params import ParamError

    config = make_config(
        {
            "problem": "vrp-agent",
            "learner": "rollout_pi",
            "policy": "lookahead",
            "lookahead_objective": "sum",
        }
    )
    with pytest.raises(ParamError, match="applies to problems with hidden state"):
        build_policy(config, make_problem(config.problem, config.overrides))
