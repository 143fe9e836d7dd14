"""Rollout policy iteration (learner=rollout_pi) on the fleet, as real OS processes.

The actors run the rollouts (every slot of every decision simulated to the end) and send
the advantage rows as ordinary transition batches; the learner applies them with SMDP-Q.
One --sync actor must leave the learner with exactly the table of the in-process trainer
(the same loop, the same behaviour), and a 2-actor `gpp up` must learn a policy that beats
greedy on fresh test episodes.
"""

import json

import numpy as np
from procs import free_port
from test_distributed_fleet import actor_args, learner_args

from gpp.config import run_defaults
from gpp.learning.rollout_pi import AdvantageRollout, LookaheadBehaviour, advantages
from gpp.problems import make
from gpp.train import build_policy, build_rollout, load_checkpoint, make_config, train

SMALL = ["vrp-agent", "n=2", "m=3", "interrupt=true"]
RPI = ["--learner", "rollout_pi", "--policy", "lookahead", "--alpha-d", "0.05"]


def test_advantage_rows_are_terminated_zero_duration_targets():
    """Unit: each step returns one row per valid slot of every episode, r = (T_0 - T_a)/T_0."""
    cfg = make_config(
        {"problem": "vrp-agent", "learner": "rollout_pi", "policy": "lookahead", "batch": 8}
    )
    problem = make("vrp-agent", n=2, m=3)
    ro = build_rollout(cfg, problem, build_policy(cfg, problem), seed=3)
    assert isinstance(ro, AdvantageRollout) and isinstance(ro.policy, LookaheadBehaviour)
    s = problem.observe(ro.state)
    valid = problem.valid_actions(s)
    out = ro.step()
    assert out.terminated.all() and not out.truncated.any() and (out.k == 0).all()
    assert np.array_equal(out.s, out.s2)
    assert len(out) == int(valid.sum())  # every slot with a candidate, nothing else
    assert (out.r[out.a == 0] == 0).all()  # slot 0 is the reference
    ok, adv, action = advantages(np.array([[10.0, 8.0, np.inf], [np.inf, 5.0, 6.0]]))
    assert ok.tolist() == [[True, True, False], [False, False, False]]
    assert np.allclose(adv[0, :2], [0.0, 0.2]) and action.tolist() == [1, 1]


def test_rollout_pi_needs_the_lookahead_behaviour():
    import pytest

    from gpp.params import ParamError

    with pytest.raises(ParamError, match="rollout_pi and policy lookahead go together"):
        make_config({"problem": "vrp-agent", "learner": "rollout_pi"})
    with pytest.raises(ParamError, match="go together"):
        make_config({"problem": "vrp-agent", "policy": "lookahead"})


def test_sparse_and_dense_tables_learn_the_same_advantages():
    """The learner may keep the table sparse or dense: the same numbers either way."""
    base = {**run_defaults("vrp-agent"), "episodes": 120, "batch": 16, "seed": 2}
    # The coarse view: the preset's order view (87.6M states) fits only a sparse table.
    base["overrides"] = {**base["overrides"], "n": 2, "m": 3, "features": "coarse"}
    dense = train(make_config({**base, "table": "dense"}))
    sparse = train(make_config({**base, "table": "sparse"}))
    q = np.asarray(dense.snapshot.q)
    assert (q != 0).sum() > 20
    assert np.array_equal(np.asarray(sparse.snapshot.q), q)
    assert np.array_equal(sparse.lengths, dense.lengths)


def test_sync_actor_reproduces_the_in_process_rollout_pi_trainer(procs, tmp_path):
    """One --sync actor: the learner's table equals gpp.train.train's, bit for bit."""
    port, run = free_port(), "rpi"
    flags = ["--episodes", "300", "--batch", "32", "--seed", "5", *RPI]
    learner = procs.start("learner", *learner_args(run, port, tmp_path, *flags, *SMALL))
    actor = procs.start("actor0", *actor_args(run, port, 0), "--sync")
    tuned = run_defaults("vrp-agent")
    cfg = make_config(
        {
            **tuned,
            "learner": "rollout_pi",
            "policy": "lookahead",
            "alpha_d": 0.05,
            "overrides": {**tuned["overrides"], "n": 2, "m": 3, "interrupt": True},
            "episodes": 300,
            "batch": 32,
            "seed": 5,
        }
    )
    expected = train(cfg)
    assert procs.wait(learner, 120) == 0, procs.log("learner")
    assert procs.wait(actor, 30) == 0, procs.log("actor0")
    got = load_checkpoint(tmp_path / "ck" / "checkpoint.npz")
    assert got.config.learner == "rollout_pi"
    assert got.snapshot.version == expected.snapshot.version
    want = np.asarray(expected.snapshot.q)
    assert (want != 0).sum() > 100  # it learned something to compare
    assert np.array_equal(np.asarray(got.snapshot.q), want)
    assert np.array_equal(got.lengths[: len(expected.lengths)], expected.lengths)


def test_two_actor_fleet_learns_a_policy_that_beats_greedy(procs, tmp_path):
    """`gpp up` with 2 actors: learned and learned+lookahead beat greedy on fresh seeds."""
    port = free_port()
    summary = tmp_path / "summary.json"
    up = procs.start(
        "up",
        "up",
        *SMALL,
        *RPI,
        "--episodes",
        "1500",
        "--batch",
        "64",
        "--port",
        str(port),
        "--run",
        "rpi-up",
        "--checkpoint-dir",
        str(tmp_path / "ck"),
        "--summary",
        str(summary),
        "--no-record",
        "--no-progress",
    )
    assert procs.wait(up, 150) == 0, procs.log("up")
    rows = {r["policy"]: r for r in json.loads(summary.read_text())["policy_test"]}
    assert set(rows) >= {"learned", "learned_lookahead", "greedy", "exact_upper"}
    assert all(r["timeouts"] == 0 for r in rows.values())
    assert rows["learned"]["gap_to_greedy"] < 0, rows["learned"]
    assert rows["learned_lookahead"]["gap_to_greedy"] < rows["learned"]["gap_to_greedy"]
    # The lookahead cannot be worse than its greedy base; the table takes it near optimal.
    assert rows["learned_lookahead"]["gap_to_exact_upper"] < 0.03, rows["learned_lookahead"]


def test_gpp_up_taxi_names_the_route_plan_as_its_running_baseline(procs, tmp_path):
    """The taxi preset's action 0 is the route plan, so the learner's periodic test (its
    stats, the progress line, the summary's test_gap) compares with the plan and says so;
    the final policy test still has the real greedy row beside the plan's."""
    port = free_port()
    summary = tmp_path / "summary.json"
    up = procs.start(
        "up", "up", "taxi", "--episodes", "64", "--batch", "16", "--actors", "1",
        "--test-episodes", "20", "--port", str(port), "--run", "taxi-up",
        "--checkpoint-dir", str(tmp_path / "ck"), "--summary", str(summary),
        "--no-record", "--no-progress",
    )  # fmt: skip
    assert procs.wait(up, 150) == 0, procs.log("up")
    s = json.loads(summary.read_text())
    assert s["test_baseline"] == "route", s.get("test_baseline")
    rows = {r["policy"]: r for r in s["policy_test"]}
    assert set(rows) == {"learned", "learned_lookahead", "greedy", "route"}
    assert rows["greedy"]["length_mean"] != rows["route"]["length_mean"]
    assert rows["route"]["gap_to_greedy"] < 0, rows["route"]


def test_following_the_table_acts_on_its_choice_and_learns_from_the_same_scores():
    """lookahead_follow=table (DAgger): the action is the table's own (slot 0 where it has
    no row), while the rows are the lookahead's, the same as when following it."""
    import pytest

    from gpp.evaluation import table_policy
    from gpp.params import ParamError

    problem = make("vrp-agent", n=3, m=3, interrupt=True)
    q = np.zeros((problem.n_states, problem.n_actions))
    state = problem.reset(np.random.default_rng([5, 0]), 64)
    s = problem.observe(state)
    q[s[:32], 2] = 1.0  # half the episodes in states where the table prefers slot 2
    lead = LookaheadBehaviour(problem, follow="lookahead")
    table = LookaheadBehaviour(problem, follow="table")
    a = lead.act(q, s, state, np.zeros(64, np.int64), np.random.default_rng(1))
    b = table.act(q, s, state, np.zeros(64, np.int64), np.random.default_rng(1))
    assert np.array_equal(a.scores, b.scores, equal_nan=True)
    own = table_policy(q)(problem, state, s)
    assert np.array_equal(b.action, own) and b.greedy.all()
    valid = problem.valid_actions(s)
    assert (b.action[:32][valid[:32, 2]] == 2).all()
    # The lookahead's choice differs from the table's somewhere, or this shows nothing.
    assert (a.action != b.action).any()
    with pytest.raises(ParamError, match="'lookahead_follow' = 'table' needs policy=lookahead"):
        make_config({"problem": "vrp-agent", "lookahead_follow": "table"})


def test_the_presets_lookahead_follow_gives_way_to_another_named_policy():
    """The vrp-agent preset follows its table; a run naming another policy is not refused
    for that (it was: `gpp train vrp-agent --learner smdp_q --policy pi3`), one that names
    both still is."""
    import pytest

    from gpp.api import _config
    from gpp.params import ParamError

    assert run_defaults("vrp-agent")["lookahead_follow"] == "table"
    cfg = _config("vrp-agent", {"learner": "smdp_q", "policy": "pi3"}, {"n": 2, "m": 3})
    assert cfg.policy == "pi3" and cfg.lookahead_follow == "lookahead"
    assert _config("vrp-agent", {}, None).lookahead_follow == "table"
    with pytest.raises(ParamError, match="'lookahead_follow' = 'table' needs policy=lookahead"):
        _config(
            "vrp-agent", {"learner": "smdp_q", "policy": "pi3", "lookahead_follow": "table"}, None
        )


def test_a_fleet_following_its_table_learns_a_table_that_beats_greedy(procs, tmp_path):
    """`gpp up --lookahead-follow table`: real launcher, learner and 2 actors; the table the
    actors act on while it learns beats greedy on fresh test episodes."""
    summary = tmp_path / "summary.json"
    up = procs.start(
        "up", "up", *SMALL, "--lookahead-follow", "table", "--episodes", "1500",
        "--port", str(free_port()), "--run", "follow-up", "--checkpoint-dir",
        str(tmp_path / "ck"), "--summary", str(summary), "--no-record", "--no-progress",
    )  # fmt: skip
    assert procs.wait(up, 150) == 0, procs.log("up")
    rows = {r["policy"]: r for r in json.loads(summary.read_text())["policy_test"]}
    assert rows["learned"]["gap_to_greedy"] < 0, rows["learned"]
    assert all(r["timeouts"] == 0 for r in rows.values())
