"""The gpp command line, run as a real process: tables, and one-line errors with exit 2."""

import json
import subprocess
import sys

import pytest


def gpp(*args):
    return subprocess.run(
        [sys.executable, "-m", "gpp.cli", *args], capture_output=True, text=True, timeout=120
    )


def test_policy_test_prints_greedy_and_optimal():
    r = gpp("policy-test", "vrp", "n=2", "m=3", "--episodes", "20")
    assert r.returncode == 0, r.stderr
    assert "greedy" in r.stdout and "optimal" in r.stdout and "vs optimal" in r.stdout
    r = gpp("policy-test", "vrp", "m=2", "--episodes", "10", "--json")
    rows = json.loads(r.stdout)["rows"]
    assert {row["policy"] for row in rows} == {"greedy", "optimal"}
    assert rows[1]["length_mean"] <= rows[0]["length_mean"]


@pytest.mark.parametrize("problem", ["maze", "taxi"])
def test_policy_test_at_a_default_without_an_optimum_leaves_it_out(problem):
    """Issue 11: `gpp policy-test maze` and `taxi` failed at their defaults."""
    r = gpp("policy-test", problem, "--episodes", "10", "--json")
    assert r.returncode == 0, r.stderr
    assert "no exact optimum" in r.stderr  # said, on stderr: --json stays parseable
    assert {row["policy"] for row in json.loads(r.stdout)["rows"]} == {"greedy"}


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["policy-test", "nosuch"], "unknown problem 'nosuch'"),
        (["policy-test", "vrp", "n=-1"], "parameter 'n' = -1 is out of range"),
        (["policy-test", "vrp", "p_fail=2"], "parameter 'p_fail'"),
        (["policy-test", "vrp", "agent=boat"], "parameter 'agent'"),
        (["policy-test", "vrp", "m"], "name=value"),
        (["policy-test", "vrp", "--episodes", "0"], "parameter 'episodes'"),
        # Asked for by name the undefined optimum is an error; by default it is left out.
        (["policy-test", "vrp", "p_fail=0.1", "--policies", "greedy,optimal"], "deterministic"),
        (["policy-test", "maze", "w=2"], "parameter 'w'"),
        (["problems", "nosuch"], "unknown problem"),
        (["nosuchcommand"], "invalid choice"),
        (["learner", "--autonomy", "2"], "parameter 'autonomy'"),
        (["learner", "--human-bound", "-1"], "parameter 'human_bound'"),
        # A name=value where the problem goes is a problem parameter of the default problem.
        (["up", "m=-1"], "parameter 'm' = -1 is out of range"),
        (["train", "m=-1"], "parameter 'm' = -1 is out of range"),
        (["actor", "--id", "0", "m=-1"], "parameter 'm' = -1 is out of range"),
        (["policy-test", "m=-1"], "parameter 'm' = -1 is out of range"),
        (["train", "--nosuch"], "unrecognized arguments: --nosuch"),
        ([], "command"),
    ],
)
def test_bad_input_gets_one_line_and_exit_2(args, needle):
    r = gpp(*args)
    assert r.returncode == 2
    assert needle in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_problems_lists_parameters_with_ranges():
    r = gpp("problems", "vrp")
    assert r.returncode == 0
    assert "p_fail" in r.stdout and "[0, 1]" in r.stdout


def test_arguments_in_any_order_of_the_usage_line():
    """Options before, between and after the positionals all mean the same run."""
    runs = [
        ("policy-test", "--episodes", "5", "vrp", "m=2", "--json"),
        ("policy-test", "vrp", "--episodes", "5", "m=2", "--json"),
        ("policy-test", "m=2", "--episodes", "5", "--json"),
    ]
    seen = []
    for args in runs:
        r = gpp(*args)
        assert r.returncode == 0, (args, r.stderr)
        out = json.loads(r.stdout)
        seen.append((out["problem"]["problem"], out["params"]["m"], out["episodes"]))
    assert seen == [("vrp", 2, 5)] * len(runs)


def test_version():
    from gpp import __version__

    r = gpp("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"gpp {__version__}"
