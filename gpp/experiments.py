"""Reproducible experiments: the line searches of Section 4.9 and the taxi sweep of 5.7.

An experiment is a TOML file (the bundled ones live in ``gpp/experiments/``)::

    [experiment]
    name = "line_search_lambda"
    title = "Eligibility trace lambda (Figures 4.7, 4.8)"
    problem = "vrp"
    description = "..."

    [base]                      # TrainConfig fields shared by every run
    episodes = 5000
    [base.overrides]            # problem parameters shared by every run
    m = 3

    [sweep]                     # one run per value (a TrainConfig field or overrides.<name>)
    param = "lambda_"
    values = [0.1, 0.3, 0.5]

    [[run]]                     # and/or explicit runs, each with its own changes
    label = "linear [0.2, 0.8]"
    policy = "linear"
    overrides = { c = 4 }

    [test]
    episodes = 100
    seed = 0
    reject_outliers = true
    optimal = "auto"            # true | false | "auto" (deterministic vrp only)
    planner = "auto"            # OR-Tools baseline: true | false | "auto" (if installed)
    planner_time = 1.0          # seconds of local search per plan
    planner_episodes = 30       # the planner runs the first N test episodes (0 = all)
    metrics = ["length"]        # and/or "distance"

``run_experiment`` trains every run, policy-tests the learned greedy table policy, the
hand-coded greedy policy, (where defined) the exact optimum and (where OR-Tools is
installed) the routing planner of gpp/baselines/planner.py on the same start states,
and writes ``results.md``, ``results.json`` and PNG figures to ``<out>/<name>/``.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import math
import os
import platform
import re
import time
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from gpp import evaluation as ev
from gpp.params import ParamError, build, check_value, param
from gpp.problems import capabilities, make, params_class
from gpp.problems.base import Problem
from gpp.train import TrainConfig, TrainResult, make_config, train

METRICS = ("length", "distance")
_TRAIN_FIELDS = {f.name for f in dataclasses.fields(TrainConfig)}
_NAME = re.compile(r"^[A-Za-z0-9_-]+$")


# -- the experiment description ----------------------------------------------------------------
@dataclass(frozen=True)
class TestSpec:
    """The policy test run after training (Sections 4.9, 5.7.4)."""

    episodes: int = param(100, "test episodes h", lo=1, hi=100_000, integer=True)
    seed: int = param(0, "seed of the test start states", lo=0, hi=2**63 - 1, integer=True)
    timeout: int = param(
        0,
        "primitive steps per test episode; 0 = the problem's t_max",
        lo=0,
        hi=10**9,
        integer=True,
    )
    reject_outliers: bool = param(True, "also report means after 2-sigma outlier rejection")
    optimal: Any = param(
        "auto",
        "exact optimum baseline: auto = deterministic vrp only",
        choices=(True, False, "auto"),
    )
    planner: Any = param(
        "auto",
        "OR-Tools planner baseline: auto = when the ortools extra is installed",
        choices=(True, False, "auto"),
    )
    planner_time: float = param(
        1.0, "planner: seconds of local search per plan", lo=0.0, hi=3600.0, lo_open=True
    )
    planner_episodes: int = param(
        30,
        "planner: runs the first N test episodes (it plans one at a time); 0 = all",
        lo=0,
        hi=100_000,
        integer=True,
    )
    planner_search: str = param(
        "gls", "planner metaheuristic: gls (guided local search) or tabu", choices=("gls", "tabu")
    )
    metrics: tuple[str, ...] = ("length",)  # checked in _test_spec


@dataclass(frozen=True)
class RunSpec:
    """One training run: its label, the swept value (if any) and its full config dict."""

    label: str
    value: Any
    config: dict[str, Any]
    swept: bool = False  # a [sweep] value (drawn in the line-search plot)


@dataclass(frozen=True)
class Experiment:
    """A parsed, validated experiment file."""

    name: str
    title: str
    problem: str
    description: str
    path: Path
    sweep_param: str | None
    runs: tuple[RunSpec, ...]
    test: TestSpec
    seeds: int  # training seeds per run (seed, seed + 1, ...); test episodes are pooled
    source: str  # the TOML text, kept with the results


def experiments_dir() -> Path:
    """The directory of the bundled experiment files (package data)."""
    return Path(str(resources.files("gpp").joinpath("experiments")))


def names() -> list[str]:
    """Names of the bundled experiments."""
    return sorted(p.stem for p in experiments_dir().glob("*.toml"))


def resolve(path_or_name: str | os.PathLike) -> Path:
    """A bare name finds ``gpp/experiments/<name>.toml``; anything else is a path."""
    text = str(path_or_name)
    if _NAME.match(text):
        path = experiments_dir() / f"{text}.toml"
        if not path.is_file():
            raise ParamError(
                f"unknown experiment '{text}': choose one of {', '.join(names())} or give a path"
            )
        return path
    path = Path(text)
    if not path.is_file():
        raise ParamError(f"experiment file '{text}' does not exist")
    return path


def _table(data: Mapping[str, Any], key: str, where: str) -> dict[str, Any]:
    value = data.get(key, {})
    if not isinstance(value, Mapping):
        raise ParamError(f"'{key}' must be a table{where}")
    return dict(value)


def _only(table: Mapping[str, Any], allowed: set[str], what: str, where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ParamError(
            f"unknown field '{unknown[0]}' in [{what}]{where}: known fields are "
            f"{', '.join(sorted(allowed))}"
        )


def _train_field(name: str) -> str:
    return "lambda_" if name == "lambda" else name  # TOML users write the thesis name


def _changes(table: Mapping[str, Any], what: str, where: str) -> dict[str, Any]:
    """TrainConfig changes of a [base] or [[run]] table, names checked."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        name = _train_field(key)
        if name not in _TRAIN_FIELDS:
            raise ParamError(
                f"unknown parameter '{key}' in {what}{where}: TrainConfig fields are "
                f"{', '.join(sorted(_TRAIN_FIELDS))}"
            )
        if name == "problem":
            raise ParamError(f"parameter 'problem' in {what}{where} belongs in [experiment]")
        if name == "overrides" and not isinstance(value, Mapping):
            raise ParamError(f"parameter 'overrides' in {what}{where} must be a table")
        out[name] = dict(value) if name == "overrides" else value
    return out


def _merge(base: Mapping[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in changes.items():
        if key == "overrides":
            out["overrides"] = {**(base.get("overrides") or {}), **value}
        else:
            out[key] = value
    return out


def _set_param(config: dict[str, Any], name: str, value: Any) -> dict[str, Any]:
    """Set a swept parameter: a TrainConfig field or ``overrides.<problem parameter>``."""
    if name.startswith("overrides."):
        return _merge(config, {"overrides": {name[len("overrides.") :]: value}})
    return _merge(config, {name: value})


def _check_run(problem: str, config: Mapping[str, Any], where: str) -> TrainConfig:
    """Validate a run's config and its problem parameters without building the problem."""
    cfg = make_config({**config, "problem": problem}, where=where)
    build(params_class(problem), cfg.overrides, where=where)
    return cfg


def _test_spec(table: Mapping[str, Any], where: str) -> TestSpec:
    table = dict(table)
    metrics = table.pop("metrics", ["length"])
    if isinstance(metrics, str):
        metrics = [metrics]
    bad = [m for m in metrics if m not in METRICS] if isinstance(metrics, list) else [metrics]
    if bad or not metrics:
        raise ParamError(
            f"parameter 'metrics' = {metrics!r} in [test]{where} is not allowed: "
            f"must be a list of {', '.join(METRICS)}"
        )
    spec = build(TestSpec, table, where=f" in [test]{where}")
    return dataclasses.replace(spec, metrics=tuple(metrics))


def load(path_or_name: str | os.PathLike) -> Experiment:
    """Read and validate an experiment; every error is one line naming the field."""
    path = resolve(path_or_name)
    where = f" of {path}"
    try:
        source = path.read_text()
        data = tomllib.loads(source)
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise ParamError(f"cannot read experiment file {path}: {e}") from None
    _only(data, {"experiment", "base", "sweep", "run", "test"}, "top level", where)
    meta = _table(data, "experiment", where)
    _only(meta, {"name", "title", "problem", "description", "seeds"}, "experiment", where)
    name = str(meta.get("name", path.stem))
    if not _NAME.match(name):
        raise ParamError(f"parameter 'name' = {name!r} in [experiment]{where} must match {_NAME}")
    if "problem" not in meta:
        raise ParamError(f"parameter 'problem' is missing from [experiment]{where}")
    problem = str(meta["problem"])
    params_class(problem)  # unknown problem -> ParamError
    base = _changes(_table(data, "base", where), "[base]", where)
    _check_run(problem, base, f" in [base]{where}")

    runs: list[RunSpec] = []
    sweep_param = None
    if "sweep" in data:
        sweep = _table(data, "sweep", where)
        _only(sweep, {"param", "values", "labels"}, "sweep", where)
        if "param" not in sweep or "values" not in sweep:
            raise ParamError(f"[sweep]{where} needs 'param' and 'values'")
        sweep_param = _train_field(str(sweep["param"]))
        target = sweep_param.removeprefix("overrides.")
        if sweep_param == target and sweep_param not in _TRAIN_FIELDS - {"problem", "overrides"}:
            raise ParamError(
                f"parameter 'param' = {sweep['param']!r} in [sweep]{where} is not a TrainConfig "
                "field or overrides.<problem parameter>"
            )
        values = sweep["values"]
        labels = sweep.get("labels", [f"{target}={v}" for v in values or []])
        if not isinstance(values, list) or not values or len(labels) != len(values):
            raise ParamError(
                f"parameter 'values' in [sweep]{where} must be a non-empty list "
                "(with as many 'labels' if given)"
            )
        for label, value in zip(labels, values, strict=True):
            config = _set_param(base, sweep_param, value)
            _check_run(problem, config, f" in [sweep] value {value!r}{where}")
            runs.append(RunSpec(str(label), value, config, swept=True))
    tables = data.get("run", [])
    if not isinstance(tables, list) or not all(isinstance(t, Mapping) for t in tables):
        raise ParamError(f"'run'{where} must be an array of tables: write [[run]]")
    for i, table in enumerate(tables):
        table = dict(table)
        label = table.pop("label", None)
        if label is None:
            raise ParamError(f"parameter 'label' is missing from [[run]] number {i + 1}{where}")
        run_where = f" in run '{label}'{where}"
        changes = _changes(table, f"run '{label}'", where)
        config = _merge(base, changes)
        _check_run(problem, config, run_where)
        runs.append(RunSpec(str(label), _describe_changes(changes), config))
    if not runs:
        raise ParamError(f"experiment{where} has no runs: add a [sweep] or [[run]] tables")
    labels = [r.label for r in runs]
    if len(set(labels)) != len(labels):
        raise ParamError(f"run labels{where} must be unique: {labels}")
    test = _test_spec(_table(data, "test", where), where)
    return Experiment(
        name=name,
        title=str(meta.get("title", name)),
        problem=problem,
        description=str(meta.get("description", "")).strip(),
        path=path,
        sweep_param=sweep_param,
        runs=tuple(runs),
        test=test,
        seeds=_seeds(meta.get("seeds", 1), where),
        source=source,
    )


def _seeds(value: Any, where: str) -> int:
    meta = {"lo": 1, "hi": 1000, "integer": True}
    return int(check_value("seeds", value, meta))


def _describe_changes(changes: Mapping[str, Any]) -> str:
    parts = []
    for key, value in changes.items():
        if key == "overrides":
            parts += [f"{k}={v}" for k, v in value.items()]
        else:
            parts.append(f"{key}={value}")
    return ", ".join(parts) or "base"


# -- running -----------------------------------------------------------------------------------
@dataclass
class Baselines:
    """Greedy, (if defined) optimal and (if installed) planner policy tests on one problem
    config's start states."""

    start: Any
    greedy: ev.PolicyTest
    optimal: ev.PolicyTest | None
    optimal_note: str  # why the optimum is missing, or ""
    planner: ev.PolicyTest | None = None
    planner_note: str = ""


@dataclass
class RunResult:
    """One trained run and its policy test."""

    spec: RunSpec
    config: TrainConfig  # of the first seed
    trains: list[TrainResult]  # one per training seed
    tests: list[ev.PolicyTest]  # one per training seed, on the same start states
    baselines: Baselines
    describe: dict[str, Any]

    @property
    def test(self) -> ev.PolicyTest:
        """The per-seed tests pooled into one (seeds x test episodes)."""
        return pool(self.tests, f"learned ({self.spec.label})")

    @property
    def wall_time(self) -> float:
        return float(sum(t.wall_time for t in self.trains))

    @property
    def updates_per_second(self) -> float:
        return float(np.mean([t.updates_per_second for t in self.trains]))


@dataclass
class ExperimentResult:
    """Everything ``run_experiment`` measured, plus where it wrote the files."""

    experiment: Experiment
    runs: list[RunResult]
    rows: list[dict[str, Any]]
    out_dir: Path
    files: list[Path] = field(default_factory=list)
    scale: float = 1.0
    wall_time: float = 0.0


def pool(tests: list[ev.PolicyTest], name: str) -> ev.PolicyTest:
    """Concatenate policy tests episode-wise (for several training seeds)."""
    return ev.PolicyTest(
        policy=name,
        steps=np.concatenate([t.steps for t in tests]),
        length=np.concatenate([t.length for t in tests]),
        distance=np.concatenate([t.distance for t in tests]),
        completed=np.concatenate([t.completed for t in tests]),
        timeout=tests[0].timeout,
    )


def _problem_key(config: TrainConfig) -> str:
    return json.dumps([config.problem, dict(config.overrides or {})], sort_keys=True, default=str)


def _baselines(problem: Problem, test: TestSpec) -> Baselines:
    timeout = test.timeout or None
    start = ev.start_states(problem, test.episodes, test.seed)
    greedy = ev.run_policy(
        problem, ev.greedy_policy, start, name="greedy", seed=test.seed, timeout=timeout
    )
    optimal, note = None, ""
    if test.optimal is False:
        note = "not requested"
    elif test.optimal == "auto" and not capabilities(problem.name).exact_optimum:
        stochastic = not capabilities(problem.name).deterministic(problem.params)
        note = f"not applicable: {problem.name} " + (
            "is stochastic (no exact baseline)" if stochastic else "has no exact baseline"
        )
    else:
        try:
            optimal = ev.optimal_test(problem, start, timeout)
        except ParamError as e:
            if test.optimal is True:
                raise ParamError(
                    f"parameter 'optimal' = true in [test] is not possible: {e}"
                ) from None
            note = f"not applicable: {e}"
    planner, planner_note = _planner_baseline(problem, test, start, timeout)
    return Baselines(start, greedy, optimal, note, planner, planner_note)


def _planner_baseline(
    problem: Problem, test: TestSpec, start: Any, timeout: int | None
) -> tuple[ev.PolicyTest | None, str]:
    from gpp.baselines import planner as pl

    if test.planner is False:
        return None, "not requested"
    try:
        pl.require_ortools()
        pl.check_problem(problem)
    except ParamError as e:
        if test.planner is True:
            raise ParamError(f"parameter 'planner' = true in [test] is not possible: {e}") from None
        return None, f"not applicable: {e}"
    spec = pl.PlannerSpec(
        time=test.planner_time, episodes=test.planner_episodes, search=test.planner_search
    )
    return ev.planner_test(problem, start, spec, seed=test.seed, timeout=timeout), ""


def _train_budget(config: Mapping[str, Any], scale: float) -> dict[str, Any]:
    episodes = int(config.get("episodes", TrainConfig.episodes))
    return {**config, "episodes": max(1, round(episodes * scale))}


def run_experiment(
    path_or_name: str | os.PathLike,
    out_dir: str | os.PathLike = "runs/experiments",
    scale: float = 1.0,
    progress: Callable[[str], None] | None = print,
    plots: bool = True,
) -> ExperimentResult:
    """Train and test every run of an experiment, then write its tables and figures.

    ``scale`` multiplies every run's learning episodes (at least 1) so that tests can run
    tiny budgets; the test episodes are not scaled.
    """
    if not (isinstance(scale, int | float) and math.isfinite(scale) and scale > 0):
        raise ParamError(f"parameter 'scale' = {scale!r} is out of range: must be > 0")
    exp = load(path_or_name)
    say = progress or (lambda _msg: None)
    t0 = time.perf_counter()
    cache: dict[str, tuple[Problem, Baselines]] = {}
    runs: list[RunResult] = []
    for i, spec in enumerate(exp.runs):
        config = make_config(
            {**_train_budget(spec.config, scale), "problem": exp.problem},
            where=f" in run '{spec.label}' of {exp.path}",
        )
        key = _problem_key(config)
        if key not in cache:
            problem = make(config.problem, **dict(config.overrides or {}))
            cache[key] = (problem, _baselines(problem, exp.test))
        problem, base = cache[key]
        say(
            f"[{i + 1}/{len(exp.runs)}] {exp.name}: {spec.label}: {config.episodes} episodes"
            f" x {exp.seeds} seed(s)"
        )
        trains, tests = [], []
        for k in range(exp.seeds):
            cfg = dataclasses.replace(config, seed=config.seed + k)
            trains.append(train(cfg, problem=problem))
            tests.append(
                ev.run_policy(
                    problem,
                    ev.table_policy(trains[-1].snapshot.q),
                    base.start,
                    name="learned",
                    seed=exp.test.seed,
                    timeout=exp.test.timeout or None,
                )
            )
        run = RunResult(spec, config, trains, tests, base, problem.describe())
        runs.append(run)
        row = _row(run, exp.test)
        say(
            f"    {run.wall_time:.1f} s, {run.updates_per_second:,.0f} updates/s: "
            f"learned {_pm(row, 'length')}, {row['timeouts']} timeouts; "
            f"greedy {row['greedy_length']:.4f}"
        )
    rows = [_row(r, exp.test) for r in runs]
    result = ExperimentResult(exp, runs, rows, Path(out_dir) / exp.name, scale=scale)
    result.wall_time = time.perf_counter() - t0
    result.files = write_outputs(result, plots=plots)
    say(f"wrote {', '.join(str(p) for p in result.files)}")
    return result


def _gap(
    test: ev.PolicyTest, ref: ev.PolicyTest | None, metric: str, per_seed: int | None = None
) -> float:
    """Relative gap of the means on the episodes both policies completed (paired).

    ``test`` pools seeds of ``per_seed`` episodes each; a baseline run on fewer episodes
    (the planner) ran the first ones, so each seed's block is cut to that prefix."""
    if ref is None:
        return float("nan")
    per_seed = per_seed or len(ref.completed)
    seeds = len(test.completed) // per_seed
    n = len(ref.completed)
    idx = (np.arange(seeds)[:, None] * per_seed + np.arange(n)[None, :]).ravel()
    ref_values, ref_done = np.tile(getattr(ref, metric), seeds), np.tile(ref.completed, seeds)
    both = test.completed[idx] & ref_done
    if not both.any():
        return float("nan")
    return float(getattr(test, metric)[idx][both].mean() / ref_values[both].mean() - 1.0)


def score(test: ev.PolicyTest, metric: str) -> float:
    """Mean over ALL test episodes, timeouts counted at the value they reached: used to pick
    the best run so that a policy cannot win by timing out on its hard cases."""
    return float(np.mean(getattr(test, metric)))


def _pm(row: Mapping[str, Any], metric: str) -> str:
    return f"{row[f'{metric}_mean']:.4f} ± {row[f'{metric}_std']:.4f}"


def _row(run: RunResult, test: TestSpec) -> dict[str, Any]:
    """The numbers of one run's table row (NaN where not defined)."""
    row: dict[str, Any] = {"label": run.spec.label, "value": run.spec.value}
    base = run.baselines
    pooled = run.test
    for metric in METRICS:
        plain = pooled.summary(metric)
        robust = pooled.summary(metric, reject_outliers=True)
        per_seed = [t.summary(metric)["mean"] for t in run.tests]
        row[f"{metric}_seed_means"] = per_seed
        row[f"{metric}_seed_std"] = float(np.std(per_seed)) if len(per_seed) > 1 else float("nan")
        row[f"{metric}_mean"] = plain["mean"]
        row[f"{metric}_std"] = plain["std"]
        row[f"{metric}_median"] = plain["median"]
        row[f"{metric}_mean_2sigma"] = robust["mean"] if test.reject_outliers else float("nan")
        row[f"{metric}_rejected_2sigma"] = robust["rejected"] if test.reject_outliers else 0
        row[f"{metric}_score"] = score(pooled, metric)
        row[f"greedy_{metric}"] = base.greedy.summary(metric)["mean"]
        row[f"optimal_{metric}"] = (
            base.optimal.summary(metric)["mean"] if base.optimal is not None else float("nan")
        )
        row[f"gap_to_greedy_{metric}"] = _gap(pooled, base.greedy, metric)
        row[f"gap_to_optimal_{metric}"] = _gap(pooled, base.optimal, metric)
        row[f"planner_{metric}"] = (
            base.planner.summary(metric)["mean"] if base.planner is not None else float("nan")
        )
        row[f"gap_to_planner_{metric}"] = _gap(
            pooled, base.planner, metric, per_seed=len(base.greedy.completed)
        )
    row.update(
        completed=int(pooled.completed.sum()),
        timeouts=pooled.timeouts,
        seeds=len(run.tests),
        greedy_timeouts=base.greedy.timeouts,
        planner_episodes=len(base.planner.completed) if base.planner is not None else 0,
        latency_ms_median=float(
            np.median([t.extra.get("latency_ms_median", np.nan) for t in run.tests])
        ),
        episodes=int(run.config.episodes),
        wall_time=run.wall_time,
        updates_per_second=run.updates_per_second,
    )
    return row


def machine_info() -> dict[str, Any]:
    """Where the numbers were measured (no host name: results are committed)."""
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }


def now_utc() -> str:
    return dt.datetime.now(dt.UTC).replace(microsecond=0).isoformat()


# -- outputs -----------------------------------------------------------------------------------
def command(exp: Experiment, out_dir: Path, scale: float) -> str:
    """The command line that reproduces the results."""
    bundled = exp.path.resolve().parent == experiments_dir().resolve()
    parts = ["gpp", "experiment", exp.name if bundled else str(exp.path)]
    if scale != 1.0:
        parts += ["--scale", f"{scale:g}"]
    # The default writes a new run folder runs/<id>/<name>; anywhere else (docs/results
    # for the committed results) is said.
    if out_dir.parent.parent != Path("runs"):
        parts += ["--out", str(out_dir.parent)]
    return " ".join(parts)


def best_run(result: ExperimentResult) -> RunResult:
    """The run with the lowest mean of the first metric over all test episodes (timeouts
    counted at the value they reached), ties to the earlier run."""
    metric = result.experiment.test.metrics[0]
    return min(result.runs, key=lambda r: score(r.test, metric))


def _finite(obj: Any) -> Any:
    """JSON-safe copy: numpy to Python, non-finite floats to null (strict JSON has no NaN)."""
    if isinstance(obj, Mapping):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist())
    if isinstance(obj, np.generic):
        return _finite(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _test_json(test: ev.PolicyTest) -> dict[str, Any]:
    return {
        "policy": test.policy,
        "extra": test.extra,
        "timeout": test.timeout,
        "timeouts": test.timeouts,
        "summary": {m: test.summary(m, reject_outliers=True) for m in METRICS},
        "steps": test.steps,
        "length": test.length,
        "distance": test.distance,
        "completed": test.completed,
    }


def _config_json(config: TrainConfig) -> dict[str, Any]:
    out = dataclasses.asdict(config)
    out["overrides"] = dict(config.overrides or {})
    return out


def write_json(result: ExperimentResult, path: Path, files: list[Path]) -> Path:
    exp = result.experiment
    seen: dict[str, Baselines] = {}
    for run in result.runs:
        seen.setdefault(_problem_key(run.config), run.baselines)
    data = {
        "schema": 1,
        "experiment": {
            "name": exp.name,
            "title": exp.title,
            "problem": exp.problem,
            "description": exp.description,
            "file": exp.path.name,
            "sweep_param": exp.sweep_param,
            "seeds": exp.seeds,
            "source": exp.source,
        },
        "command": command(exp, result.out_dir, result.scale),
        "scale": result.scale,
        "date": now_utc(),
        "machine": machine_info(),
        "wall_time": result.wall_time,
        "test": dataclasses.asdict(exp.test),
        "best": best_run(result).spec.label,
        "rows": result.rows,
        "runs": [
            {
                "label": run.spec.label,
                "value": run.spec.value,
                "config": _config_json(run.config),
                "problem": run.describe,
                "train": [
                    {
                        "seed": t.config.seed,
                        "wall_time": t.wall_time,
                        "updates_per_second": t.updates_per_second,
                        "episodes": len(t.lengths),
                        "log": t.log,
                        "extra": t.extra,
                    }
                    for t in run.trains
                ],
                "test": [_test_json(t) for t in run.tests],
            }
            for run in result.runs
        ],
        "baselines": [
            {
                "problem": json.loads(key),
                "greedy": _test_json(b.greedy),
                "optimal": _test_json(b.optimal) if b.optimal is not None else None,
                "optimal_note": b.optimal_note,
                "planner": _test_json(b.planner) if b.planner is not None else None,
                "planner_note": b.planner_note,
            }
            for key, b in seen.items()
        ],
        "files": [p.name for p in files],
    }
    path.write_text(json.dumps(_finite(data), indent=1, allow_nan=False) + "\n")
    return path


def _f(v: Any, pct: bool = False) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{100 * v:+.1f}%" if pct else f"{v:.4f}"


def _metric_table(result: ExperimentResult, metric: str) -> list[str]:
    exp = result.experiment
    param_head = exp.sweep_param or "changes"
    # The planner columns appear when some run has a planner row (OR-Tools installed).
    planned = any(r.baselines.planner is not None for r in result.runs)
    heads = [
        "run",
        param_head,
        "learned mean ± std",
        "seed std",
        "median",
        "2σ mean (rejected)",
        "timeouts",
        "greedy",
        "optimal",
        "vs greedy",
        "vs optimal",
        "episodes",
        "train s",
        "updates/s",
        "ms/decision",
    ]
    if planned:
        heads[heads.index("vs greedy") : heads.index("vs greedy")] = ["planner (episodes)"]
        heads[heads.index("episodes") : heads.index("episodes")] = ["vs planner"]
    lines = ["| " + " | ".join(heads) + " |", "|" + "|".join("---" for _ in heads) + "|"]
    for row in result.rows:
        two_sigma = (
            f"{_f(row[f'{metric}_mean_2sigma'])} ({row[f'{metric}_rejected_2sigma']})"
            if exp.test.reject_outliers
            else "-"
        )
        cells = [
            row["label"],
            str(row["value"]),
            f"{_f(row[f'{metric}_mean'])} ± {_f(row[f'{metric}_std'])}",
            _f(row[f"{metric}_seed_std"]),
            _f(row[f"{metric}_median"]),
            two_sigma,
            f"{row['timeouts']}/{row['completed'] + row['timeouts']}",
            _f(row[f"greedy_{metric}"]),
            _f(row[f"optimal_{metric}"]),
            _f(row[f"gap_to_greedy_{metric}"], pct=True),
            _f(row[f"gap_to_optimal_{metric}"], pct=True),
            str(row["episodes"]),
            f"{row['wall_time']:.1f}",
            f"{row['updates_per_second']:,.0f}",
            f"{row['latency_ms_median']:.3g}",
        ]
        if planned:
            cells.insert(
                heads.index("planner (episodes)"),
                f"{_f(row[f'planner_{metric}'])} ({row['planner_episodes']})",
            )
            cells.insert(heads.index("vs planner"), _f(row[f"gap_to_planner_{metric}"], pct=True))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _baseline_lines(result: ExperimentResult) -> list[str]:
    seen: dict[str, tuple[str, Baselines]] = {}
    for run in result.runs:
        seen.setdefault(_problem_key(run.config), (run.spec.label, run.baselines))
    lines = []
    for key, (label, b) in seen.items():
        overrides = json.loads(key)[1]
        where = ", ".join(f"{k}={v}" for k, v in overrides.items()) or "problem defaults"
        if len(seen) > 1:
            lines.append(f"Problem config of run '{label}' ({where}):")
            lines.append("")
        for test in (b.greedy, b.optimal, b.planner):
            if test is None:
                continue
            parts = []
            for m in result.experiment.test.metrics:
                s, robust = test.summary(m), test.summary(m, reject_outliers=True)
                parts.append(
                    f"{m} {_f(s['mean'])} ± {_f(s['std'])} (median {_f(s['median'])}, "
                    f"2σ mean {_f(robust['mean'])})"
                )
            lines.append(
                f"- {test.policy}: {'; '.join(parts)}; {test.timeouts} timeouts"
                + _latency_note(test)
            )
        if b.optimal is None:
            lines.append(f"- optimal: {b.optimal_note}")
        if b.planner is None:
            lines.append(f"- planner: {b.planner_note}")
        lines.append("")
    return lines


def _latency_note(test: ev.PolicyTest) -> str:
    """Episodes used and decision latency of a baseline (the planner's description too)."""
    x = test.extra
    if "latency_ms_median" not in x:
        return ""
    out = (
        f"; {len(test.completed)} episodes; decision latency median "
        f"{x['latency_ms_median']:.3g} ms, p95 {x['latency_ms_p95']:.3g} ms ({x['latency_kind']})"
    )
    if "replans" in x:
        out += (
            f"; {x['replans']} plans of median {x['plan_ms_median']:.3g} ms over "
            f"{x['decisions']} decisions; {x['description']}"
        )
    return out


def write_markdown(result: ExperimentResult, path: Path, figures: list[Path]) -> Path:
    exp = result.experiment
    first = result.runs[0]
    best = best_run(result)
    metric_names = {
        "length": "normalised episode length (makespan in world widths; lower is better)",
        "distance": "normalised cumulative distance (all vehicles, in world widths)",
    }
    d = first.describe
    lines = [
        f"# {exp.title}",
        "",
        exp.description,
        "",
        "Reproduce with:",
        "",
        "```",
        command(exp, result.out_dir, result.scale),
        "```",
        "",
        f"Measured {now_utc()} on {machine_info()['platform']} "
        f"({machine_info()['cpu_count']} CPUs), total wall time {result.wall_time:.0f} s"
        + (f", learning episodes scaled by {result.scale:g}" if result.scale != 1.0 else "")
        + ".",
        "",
        f"Problem: {d['problem']} ({d['view']} view, {d['states']} abstract states, "
        f"{d['actions']} {'options' if d['view'] == 'smdp' else 'actions'}); learner "
        f"{first.config.learner}, {exp.seeds} training seed(s) per run (seed "
        f"{first.config.seed} onwards). Policy test: {exp.test.episodes} start states from seed "
        f"{exp.test.seed}, the same for every policy; timeout "
        f"{first.test.timeout} primitive steps. The learned policy is greedy on the final "
        "Q table (ties to the lowest action).",
        "",
    ]
    for metric in exp.test.metrics:
        lines += [f"## Policy test: {metric_names[metric]}", ""]
        lines += _metric_table(result, metric)
        lines.append("")
    lines += [
        "Means, stds and medians are over the completed test episodes of all training seeds "
        "pooled; timed-out episodes are counted, not averaged. 'seed std' is the standard "
        "deviation of the per-seed means (how much of a difference between runs is noise). "
        "'2σ mean' drops values beyond two standard deviations (the "
        "thesis's outlier rejection). 'vs greedy' / 'vs optimal' compare means on the episodes "
        "both policies completed. Training wall time includes rollouts; updates/s counts "
        "learner updates only. 'ms/decision' is the learned policy's median decision latency "
        "(batched over the test episodes: one call's time over the decisions it made). "
        "'planner' is OR-Tools routing (see Baselines for its settings), run on the first "
        "test episodes only (how many in brackets; 'vs planner' pairs on those).",
        "",
        f"Best run: **{best.spec.label}** (lowest mean {exp.test.metrics[0]} over all test "
        "episodes, timeouts counted at the value they reached).",
        "",
        "## Baselines (same start states)",
        "",
    ]
    lines += _baseline_lines(result)
    lines += ["## Figures", ""]
    lines += [f"![{p.stem}]({p.name})" for p in figures]
    lines += ["", "## Experiment file", "", "```toml", exp.source.strip(), "```", ""]
    path.write_text("\n".join(lines))
    return path


def mean_lengths(run: RunResult) -> np.ndarray:
    """Per-episode learning length averaged over the training seeds."""
    return np.mean([t.lengths.astype(np.float64) for t in run.trains], axis=0)


def mean_utility(run: RunResult) -> tuple[np.ndarray, np.ndarray]:
    """Utility averaged over seeds on the first seed's record grid (records of different
    seeds fall on slightly different episode counts: a batch finishes several at once)."""
    x = run.trains[0].log["episode"]
    ys = [np.interp(x, t.log["episode"], t.log["utility"]) for t in run.trains]
    return x, np.mean(ys, axis=0)


def write_figures(result: ExperimentResult) -> list[Path]:
    from gpp import figures, plots

    exp = result.experiment
    out = result.out_dir
    # One panel per problem size with the baselines as lines; the same code redraws them
    # from results.json (python -m gpp.figures DIR).
    files = figures.draw(
        figures.runs_from_result(result), out, exp.name, exp.seeds, exp.sweep_param
    )
    best = best_run(result)
    tests = [dataclasses.replace(best.test, policy=f"learned ({best.spec.label})")]
    tests += [t for t in (best.baselines.greedy, best.baselines.optimal) if t is not None]
    swept = [r for r in result.runs if r.spec.swept]
    for metric in exp.test.metrics:
        files.append(
            plots.policy_histogram(
                tests,
                out / f"histogram_{metric}.png",
                metric,
                title=f"{exp.name}: best run vs baselines",
            )
        )
        if swept:
            rows = [_row(r, exp.test) for r in swept]
            greedy = [row[f"greedy_{metric}"] for row in rows]
            optimal = [row[f"optimal_{metric}"] for row in rows]
            files.append(
                plots.line_search(
                    [r.spec.value for r in swept],
                    [row[f"{metric}_mean"] for row in rows],
                    [row[f"{metric}_std"] for row in rows],
                    greedy[0] if len(set(greedy)) == 1 else greedy,
                    None
                    if all(math.isnan(v) for v in optimal)
                    else (optimal[0] if len(set(optimal)) == 1 else optimal),
                    out / f"line_search_{metric}.png",
                    xlabel=exp.sweep_param or "parameter",
                    ylabel=plots.METRIC_LABELS[metric],
                    title=f"{exp.name}: policy test "
                    f"({exp.seeds} seed(s) x {exp.test.episodes} episodes)",
                )
            )
    return files


def write_outputs(result: ExperimentResult, plots: bool = True) -> list[Path]:
    """results.md, results.json and (``plots``) the PNG figures under ``result.out_dir``."""
    result.out_dir.mkdir(parents=True, exist_ok=True)
    figures = write_figures(result) if plots else []
    md = write_markdown(result, result.out_dir / "results.md", figures)
    js = write_json(result, result.out_dir / "results.json", [md, *figures])
    return [md, js, *figures]
