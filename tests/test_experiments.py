"""Experiments end to end with tiny budgets: files, tables, figures, JSON and validation."""

import argparse
import json
import math

import pytest

from cli.experiment import register
from gpp import experiments
from gpp.params import ParamError

PNG = b"\x89PNG\r\n\x1a\n"


def write(tmp_path, text, name="exp.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


SWEEP = """
[experiment]
name = "tiny_sweep"
title = "Tiny lambda sweep"
problem = "vrp"
seeds = 2
[base]
episodes = 200
batch = 64
[base.overrides]
m = 2
[sweep]
param = "lambda"
values = [0.2, 0.8]
[test]
episodes = 20
optimal = "auto"
"""


def check_outputs(result, n_runs, figures):
    out = result.out_dir
    for name in ("results.md", "results.json", *figures):
        assert (out / name).is_file(), name
    for name in figures:
        data = (out / name).read_bytes()
        assert data[:8] == PNG and len(data) > 1000, name
    md = (out / "results.md").read_text()
    table = [line for line in md.splitlines() if line.startswith("| ")]
    metrics = result.experiment.test.metrics
    assert len(table) == (1 + n_runs) * len(metrics)  # per metric: header + one row per run
    assert f"gpp experiment {result.experiment.name}" in md or "gpp experiment /" in md
    data = json.loads((out / "results.json").read_text())
    assert json.loads(json.dumps(data)) == data
    assert len(data["rows"]) == len(data["runs"]) == n_runs
    for row in data["rows"]:
        assert math.isfinite(row["length_mean"]) and math.isfinite(row["greedy_length"])
        assert math.isfinite(row["wall_time"]) and row["updates_per_second"] > 0
    assert data["machine"]["cpu_count"] >= 1 and data["date"]
    return md, data


def test_sweep_experiment_writes_tables_and_figures(tmp_path):
    path = write(tmp_path, SWEEP)
    result = experiments.run_experiment(path, out_dir=tmp_path / "out", scale=0.5, progress=None)
    figures = [
        "learning_curves.png",
        "utility.png",
        "histogram_length.png",
        "line_search_length.png",
    ]
    md, data = check_outputs(result, 2, figures)
    assert [r["value"] for r in data["rows"]] == [0.2, 0.8]
    assert data["runs"][0]["config"]["episodes"] == 100  # 200 x scale 0.5
    assert len(data["runs"][0]["train"]) == 2 and data["rows"][0]["seeds"] == 2
    # Deterministic vrp: the exact optimum is there and no worse than greedy.
    row = data["rows"][0]
    assert math.isfinite(row["optimal_length"]) and row["optimal_length"] <= row["greedy_length"]
    assert "--scale 0.5" in md


TAXI = """
[experiment]
name = "tiny_taxi"
problem = "taxi"
[base]
episodes = 20
batch = 8
shaping = "human_sim"
w = 0.1
[base.overrides]
r_nloiter = -1.0
[[run]]
label = "loiter"
overrides = { variant = "loiter" }
[[run]]
label = "noloiter"
overrides = { variant = "noloiter" }
[test]
episodes = 8
timeout = 300
metrics = ["length", "distance"]
"""


def test_runs_experiment_reports_both_metrics_and_no_optimum_for_taxi(tmp_path):
    result = experiments.run_experiment(write(tmp_path, TAXI), out_dir=tmp_path, progress=None)
    md, data = check_outputs(
        result, 2, ["learning_curves.png", "histogram_length.png", "histogram_distance.png"]
    )
    assert "cumulative distance" in md
    assert all(row["optimal_length"] is None for row in data["rows"])  # stochastic: n/a
    assert all("not applicable" in b["optimal_note"] for b in data["baselines"])
    assert data["runs"][1]["config"]["overrides"] == {"r_nloiter": -1.0, "variant": "noloiter"}


def test_runs_experiment_with_tiny_scale(tmp_path):
    runs = """
[experiment]
name = "tiny_runs"
problem = "vrp"
[base]
episodes = 50
batch = 32
[base.overrides]
m = 2
[[run]]
label = "constant"
greedy_prob = 0.5
[[run]]
label = "linear [0.2, 0.8]"
policy = "linear"
epsilon_min = 0.2
epsilon_max = 0.8
[[run]]
label = "three tasks"
overrides = { m = 3 }
[test]
episodes = 10
optimal = false
"""
    result = experiments.run_experiment(
        write(tmp_path, runs), out_dir=tmp_path, scale=0.2, progress=None
    )
    _, data = check_outputs(result, 3, ["learning_curves.png", "histogram_length.png"])
    assert not (result.out_dir / "line_search_length.png").exists()
    assert data["rows"][1]["value"] == "policy=linear, epsilon_min=0.2, epsilon_max=0.8"
    assert len(data["baselines"]) == 2  # m = 2 and m = 3: greedy computed once for each
    assert data["runs"][2]["config"]["overrides"] == {"m": 3}


def test_every_bundled_experiment_loads():
    names = experiments.names()
    assert {"line_search_lambda", "line_search_epsilon", "sweeping", "shaping"} <= set(names)
    for name in names:
        exp = experiments.load(name)
        assert exp.runs and exp.name == name


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        (SWEEP.replace('param = "lambda"', 'param = "lambada"'), "'lambada'"),
        (SWEEP.replace("batch = 64", "btach = 64"), "unknown parameter 'btach'"),
        (SWEEP.replace("batch = 64", "batch = 0"), "parameter 'batch'"),
        (SWEEP.replace("m = 2", "m = 99"), "parameter 'm'"),
        (SWEEP.replace("m = 2", "mm = 2"), "unknown parameter 'mm'"),
        (SWEEP.replace("values = [0.2, 0.8]", "values = [0.2, 2.0]"), "parameter 'lambda_'"),
        (SWEEP.replace('problem = "vrp"', 'problem = "boat"'), "unknown problem 'boat'"),
        (SWEEP.replace('optimal = "auto"', 'optimal = "maybe"'), "parameter 'optimal'"),
        (SWEEP.replace("[test]", "[test]\nmetrics = ['speed']"), "parameter 'metrics'"),
        (SWEEP.replace("seeds = 2", "seeds = 0"), "parameter 'seeds'"),
        (SWEEP.replace("[test]", "[tset]"), "unknown field 'tset'"),
        (SWEEP.replace('title = "Tiny lambda sweep"', 'titel = "x"'), "unknown field 'titel'"),
        (SWEEP.replace("[sweep]", "[sweep]\nlabels = ['a']"), "'values'"),
        (SWEEP.replace("[base]", "[base]\nproblem = 'maze'"), "belongs in [experiment]"),
        ("[experiment]\nproblem = 'vrp'\n", "no runs"),
        ("[experiment]\nproblem = 'vrp'\n[[run]]\nepisodes = 3\n", "parameter 'label'"),
        ("not toml [", "cannot read experiment file"),
    ],
)
def test_bad_experiment_files_are_rejected_naming_the_field(tmp_path, text, needle):
    with pytest.raises(ParamError) as info:
        experiments.load(write(tmp_path, text))
    message = str(info.value)
    assert needle in message and "\n" not in message


def test_bad_names_and_scale_are_rejected(tmp_path):
    with pytest.raises(ParamError, match="unknown experiment 'nosuch'.*line_search_lambda"):
        experiments.load("nosuch")
    with pytest.raises(ParamError, match="does not exist"):
        experiments.load(tmp_path / "missing.toml")
    with pytest.raises(ParamError, match="parameter 'scale'"):
        experiments.run_experiment("sweeping", out_dir=tmp_path, scale=0, progress=None)
    with pytest.raises(ParamError, match="optimal"):
        bad = SWEEP.replace('problem = "vrp"', 'problem = "taxi"').replace('"auto"', "true")
        experiments.run_experiment(
            write(tmp_path, bad), out_dir=tmp_path, scale=0.05, progress=None
        )


def test_cli_registers_experiment_subcommand(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="gpp")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["experiment", "--list"])
    assert args.func(args) == 0
    assert "line_search_lambda" in capsys.readouterr().out
    args = parser.parse_args(["experiment"])
    with pytest.raises(ParamError, match="NAME"):
        args.func(args)
    path = write(tmp_path, SWEEP)
    args = parser.parse_args(["experiment", str(path), "--scale", "0.05", "--out", str(tmp_path)])
    assert args.func(args) == 0
    assert (tmp_path / "tiny_sweep" / "results.md").is_file()
