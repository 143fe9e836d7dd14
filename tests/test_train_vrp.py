"""SMDP-Q on the routing problem, measured against the exact optimum; gpp train/test CLI."""

import json
import subprocess
import sys

import pytest

from gpp import evaluation as ev
from gpp.problems import make
from gpp.train import make_config, train

SEEDED = {
    "learner": "smdp_q",
    "policy": "pi3",
    "alpha": 0.5,
    "alpha_d": 0.05,
    "eta": 0.5,
    "epsilon_min": 0.2,
    "epsilon_max": 0.9,
    "batch": 1024,
    "seed": 0,
}


def gap_to_optimal(overrides, episodes):
    problem = make("vrp", **overrides)
    result = train(
        make_config({**SEEDED, "problem": "vrp", "overrides": overrides, "episodes": episodes}),
        problem=problem,
    )
    start = ev.start_states(problem, 500, 99)
    learned = ev.run_policy(problem, ev.table_policy(result.snapshot.q), start, name="learned")
    greedy = ev.run_policy(problem, ev.greedy_policy, start, name="greedy")
    optimal = ev.optimal_test(problem, start)
    assert learned.timeouts == 0
    rows = {r["policy"]: r for r in ev.compare([learned, greedy, optimal])}
    return rows["learned"]["gap_to_optimal"], rows["greedy"]["gap_to_optimal"]


def test_smdp_q_2x1_matches_the_exact_optimum():
    # rank levels tell which agent is nearer each task: the optimum is learnable exactly
    gap, _ = gap_to_optimal({"n": 2, "m": 1, "cost_scale": "rank"}, 50_000)
    assert gap <= 0.01


def test_smdp_q_2x2_beats_greedy_and_nears_the_optimum():
    # measured here: learned +3.7% vs optimal, greedy +15.9% (500 test episodes, seed 99)
    gap, greedy_gap = gap_to_optimal(
        {"n": 2, "m": 2, "c": 5, "cost_scale": "relative", "r_nloiter": 0, "r_ndualalloc": 0},
        300_000,
    )
    assert greedy_gap > 0.10
    assert gap < greedy_gap
    assert gap <= 0.05


@pytest.mark.parametrize("learner", ["smdp_q", "q_lambda"])
def test_gpp_train_and_test_cli(tmp_path, learner):
    out = tmp_path / "run"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "gpp.cli",
            "train",
            "vrp",
            "m=2",
            "--learner",
            learner,
            "--episodes",
            "3000",
            "--batch",
            "256",
            "--quiet",
            "--out",
            str(out),
            "--test-episodes",
            "30",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert "learned" in r.stdout and "optimal" in r.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    assert len(metrics["log"]["episode"]) > 0
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "gpp.cli",
            "test",
            str(out / "checkpoint.npz"),
            "--json",
            "--episodes",
            "30",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)["rows"]
    assert [row["policy"] for row in rows] == ["learned", "greedy", "optimal"]
    assert rows == metrics["policy_test"] or rows[0]["episodes"] == 30


def test_gpp_test_rejects_missing_checkpoint(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "gpp.cli", "test", str(tmp_path / "nope.npz")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "does not exist" in r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "gpp.cli", "train", "vrp", "--alpha", "2"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "'alpha'" in r.stderr and "Traceback" not in r.stderr
