"""Truthful interfaces: every default that `--help` (and `gpp problems`) prints is the value
the command then runs with, read back from what the real process wrote."""

import functools
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "400"}  # no wrapped help lines
GPP = [sys.executable, "-m", "gpp.cli"]
# Small budgets for the runs themselves; their defaults are checked separately below.
BUDGET = {"episodes": "30", "record_every": "10"}
RUN_ONLY = ["--test-episodes", "2", "--quiet"]


def gpp(*args, timeout=120):
    return subprocess.run([*GPP, *args], capture_output=True, text=True, timeout=timeout, env=ENV)


def literal(text: str):
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


@functools.cache
def help_text(command: str) -> str:
    r = gpp(command, "--help")
    assert r.returncode == 0, r.stderr
    return r.stdout


def help_defaults(command: str, problem: str | None = None) -> dict[str, object]:
    """{dest name: default shown} for every `--flag ... (default X)` line of `--help`.

    A default that depends on the problem is shown as `default X; maze, taxi: Y`: X is the
    default problem's, Y that of the problems listed.
    """
    entries: list[str] = []
    for line in help_text(command).splitlines():  # a flag's help may start on the line below it
        if re.match(r"\s{2}-", line) or not entries:
            entries.append(line)
        else:
            entries[-1] += " " + line.strip()
    shown = {}
    for line in entries:
        m = re.match(r"\s+--([\w-]+)\b.*\(default ([^)]*)\)\s*$", line)
        if not m:
            continue
        name, text = m.group(1).replace("-", "_"), m.group(2)
        parts = [p.strip() for p in text.split(";")]
        value = parts[0]
        for part in parts[1:]:
            who, _, other = part.partition(":")
            if problem in [w.strip() for w in who.split(",")]:
                value = other.strip()
        shown[name] = literal(value)
    return shown


def as_flag_name(field: str) -> str:
    return field.rstrip("_")


def train_and_read_config(tmp_path, *args) -> dict:
    out = tmp_path / "run"
    flags = [x for k, v in BUDGET.items() for x in (f"--{k.replace('_', '-')}", v)]
    r = gpp("train", *args, *flags, *RUN_ONLY, "--out", str(out), timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads((out / "metrics.json").read_text())["config"]


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    """The config each problem's default `gpp train` ran with (None: no problem named)."""
    cache = {}

    def get(problem):
        if problem not in cache:
            tmp = tmp_path_factory.mktemp(problem or "default")
            cache[problem] = train_and_read_config(tmp, *([problem] if problem else []))
        return cache[problem]

    return get


@pytest.mark.parametrize("problem", [None, "maze", "taxi"])
def test_train_help_defaults_are_the_ones_that_run(ran, problem):
    config = ran(problem)
    shown = help_defaults("train", problem or "vrp")
    learning = {as_flag_name(k): v for k, v in config.items() if k not in ("problem", "overrides")}
    assert set(learning) - set(BUDGET) <= set(shown), "every learning flag shows its default"
    wrong = {
        k: (shown[k], v)
        for k, v in learning.items()
        if k not in BUDGET and k in shown and shown[k] != v
    }
    assert wrong == {}, "flag: (shown by --help, what ran)"


def test_train_help_episode_budget_is_the_one_that_runs(tmp_path):
    """The budget itself: a default run announces it before it starts learning."""
    p = subprocess.Popen(
        [*GPP, "train", "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=ENV,
        text=True,
        cwd=tmp_path,  # its run folder runs/<id> goes there, not into the tree
    )
    try:
        first = p.stdout.readline()
    finally:
        p.kill()
        p.wait()
    m = re.search(r"for ([\d,]+) episodes, batch ([\d,]+)", first)
    assert m, first
    shown = help_defaults("train", "vrp")
    assert shown["episodes"] == int(m.group(1).replace(",", ""))
    assert shown["batch"] == int(m.group(2).replace(",", ""))


@pytest.mark.parametrize("problem", ["vrp", "taxi"])
def test_problems_shows_the_problem_parameters_train_runs_with(ran, problem):
    config = ran(None if problem == "vrp" else problem)
    r = gpp("problems", problem)
    assert r.returncode == 0, r.stderr
    shown = {}
    for line in r.stdout.splitlines():
        m = re.match(r"\s+(\w+)\s+default (\S+)(?:.*train, learner, up: (\S+?)\))?", line)
        if m:
            shown[m.group(1)] = literal(m.group(3) or m.group(2))
    assert config["overrides"], "the preset's problem parameters are what ran"
    wrong = {k: (shown.get(k), v) for k, v in config["overrides"].items() if shown.get(k) != v}
    assert wrong == {}, f"parameter: (shown by gpp problems {problem} for train, what ran)"


def test_config_file_keeps_the_tuned_defaults_of_its_problem(tmp_path, ran):
    """A TOML file that names only the problem and a budget runs what `gpp train` runs for
    that problem in everything else."""
    exp = tmp_path / "exp.toml"
    exp.write_text('problem = "vrp"\nepisodes = 30\nrecord_every = 10\n[overrides]\nm = 2\n')
    out = tmp_path / "run"
    r = gpp("train", "--config", str(exp), *RUN_ONLY, "--out", str(out), timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    config = json.loads((out / "metrics.json").read_text())["config"]
    default = ran(None)
    assert config["overrides"] == {**default["overrides"], "m": 2}
    assert {k: v for k, v in config.items() if k != "overrides"} == {
        k: v for k, v in default.items() if k != "overrides"
    }


@pytest.mark.parametrize("command", ["learner", "up"])
def test_fleet_commands_show_the_same_learning_defaults_as_train(command):
    """learner and up resolve their learning flags exactly as train does (one function);
    tests/test_distributed_fleet.py reads back what a fleet ran."""
    train = help_defaults("train", "vrp")
    other = help_defaults(command, "vrp")
    shared = {k: v for k, v in train.items() if k in other}
    assert {"learner", "policy", "episodes", "batch"} <= set(shared)
    assert {k: other[k] for k in shared} == shared


def test_policy_test_help_defaults_are_the_ones_that_run():
    r = gpp("policy-test", "--policies", "greedy", "--json")
    assert r.returncode == 0, r.stderr
    ran = json.loads(r.stdout)
    shown = help_defaults("policy-test")
    assert shown["episodes"] == ran["episodes"] and shown["seed"] == ran["seed"]
