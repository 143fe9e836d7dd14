"""The learning-curve and utility figures of an experiment, from its results or from its
committed results.json (``python -m gpp.figures DIR ...`` redraws them without training).

Both sources go through the same records: each run's learning log (mean episode length
over the last ``record_every`` episodes, utility, at each record), averaged over the
training seeds, and the greedy / optimal / planner policy tests of each problem config,
in primitive steps like the learning curve. Runs are grouped into one panel per problem
size (the size parameters that differ between runs: n, m, w, ...).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

SIZE_KEYS = ("n", "m", "w", "k", "capacity")
KINDS = ("greedy", "planner", "optimal")


@dataclass
class FigureRun:
    label: str
    problem: str
    overrides: dict[str, Any]
    episode: np.ndarray  # record grid (the first seed's)
    length: np.ndarray  # mean episode length per record, averaged over seeds
    utility: np.ndarray
    refs: dict[str, float] = field(default_factory=dict)  # kind -> mean steps


def _mean_over_seeds(logs: list[dict[str, Any]], key: str) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(logs[0]["episode"], np.float64)
    ys = [np.interp(x, np.asarray(g["episode"], float), np.asarray(g[key], float)) for g in logs]
    return x, np.mean(ys, axis=0) if ys else np.zeros(0)


def mean_steps(test: Any) -> float | None:
    """Mean primitive steps over a policy test's completed episodes (a PolicyTest or its
    results.json form)."""
    if test is None:
        return None
    get = test.get if isinstance(test, dict) else lambda k: getattr(test, k, None)
    steps, done = get("steps"), get("completed")
    if steps is None or done is None:
        return None
    steps, done = np.asarray(steps, np.float64), np.asarray(done, bool)
    return float(steps[done].mean()) if done.any() else None


def _key(problem: str, overrides: dict[str, Any]) -> str:
    return json.dumps([problem, dict(overrides)], sort_keys=True, default=str)


def runs_from_json(data: dict[str, Any]) -> list[FigureRun]:
    """The figure records of a results.json (schema 1)."""
    refs = {}
    for b in data.get("baselines") or []:
        name, over = b["problem"]
        refs[_key(name, over)] = {k: mean_steps(b.get(k)) for k in KINDS}
    out = []
    for r in data["runs"]:
        cfg = r["config"]
        logs = [t["log"] for t in r["train"] if t.get("log") and t["log"].get("episode")]
        if not logs:
            continue
        x, length = _mean_over_seeds(logs, "length_mean")
        _, utility = _mean_over_seeds(logs, "utility")
        over = dict(cfg.get("overrides") or {})
        ref = refs.get(_key(cfg["problem"], over), {})
        out.append(
            FigureRun(
                r["label"], cfg["problem"], over, x, length, utility,
                {k: v for k, v in ref.items() if v is not None},
            )
        )  # fmt: skip
    return out


def runs_from_result(result: Any) -> list[FigureRun]:
    """The figure records of a finished gpp.experiments.ExperimentResult."""
    out = []
    for r in result.runs:
        logs = [{k: np.asarray(v).tolist() for k, v in t.log.items()} for t in r.trains]
        logs = [g for g in logs if g.get("episode")]
        if not logs:
            continue
        x, length = _mean_over_seeds(logs, "length_mean")
        _, utility = _mean_over_seeds(logs, "utility")
        b = r.baselines
        refs = {k: mean_steps(getattr(b, k, None)) for k in KINDS}
        out.append(
            FigureRun(
                r.spec.label, r.config.problem, dict(r.config.overrides or {}), x, length,
                utility, {k: v for k, v in refs.items() if v is not None},
            )
        )  # fmt: skip
    return out


def panels(runs: list[FigureRun], values: str = "length", swept: str | None = None) -> list:
    """One gpp.plots.Panel per problem size, in the order the sizes first appear (a swept
    parameter is what the runs of a panel compare, never a panel of its own)."""
    from gpp.plots import Panel

    varying = [
        k
        for k in SIZE_KEYS
        if k != swept and len({json.dumps(r.overrides.get(k), default=str) for r in runs}) > 1
    ]
    groups: dict[tuple, list[FigureRun]] = {}
    for r in runs:
        groups.setdefault((r.problem, *(r.overrides.get(k) for k in varying)), []).append(r)
    out = []
    for key, members in groups.items():
        sizes = {k: members[0].overrides.get(k) for k in SIZE_KEYS}
        title = " ".join([key[0]] + [f"{k}={v}" for k, v in sizes.items() if v is not None])
        panel = Panel(title)
        for r in members:
            panel.curves[r.label] = (r.episode, getattr(r, values))
        if values == "length":
            panel.refs = _refs(members)
        out.append(panel)
    return out


def _refs(members: list[FigureRun]) -> list[tuple[str, float, str]]:
    """Each distinct reference level once; where a kind has several levels in one panel
    (greedy on compass moves vs on options), the label says which runs it belongs to."""
    found: dict[str, dict[float, list[FigureRun]]] = {}
    for r in members:
        for kind, v in r.refs.items():
            found.setdefault(kind, {}).setdefault(round(v, 9), []).append(r)
    out = []
    for kind in KINDS:
        levels = found.get(kind, {})
        for v, rs in levels.items():
            label = kind
            if len(levels) > 1:
                view = {str(r.overrides.get("view", "smdp")) for r in rs}
                label = f"{kind} ({', '.join(sorted(view))} view)"
            out.append((label, float(v), kind))
    return out


def draw(
    runs: list[FigureRun], out: Path, name: str, seeds: int | None, swept: str | None = None
) -> list[Path]:
    """learning_curves.png and utility.png in ``out``."""
    from gpp import plots

    if not runs:
        return []
    of = f" (mean of {seeds} seed(s))" if seeds else ""
    note = "each point: mean over the last record_every episodes"
    return [
        plots.learning_panels(
            panels(runs, "length", swept), out / "learning_curves.png",
            title=f"{name}: learning curve{of}; lines: greedy, planner and optimum on the "
            "test start states", note=note,
        ),
        plots.learning_panels(
            panels(runs, "utility", swept), out / "utility.png",
            title=f"{name}: utility{of}", ylabel="utility (Eq. 3.18)",
        ),
    ]  # fmt: skip


def replot(folder: Path) -> list[Path]:
    """Redraw one experiment's learning curve and utility figures from its results.json."""
    data = json.loads((Path(folder) / "results.json").read_text())
    exp = data.get("experiment", {})
    return draw(runs_from_json(data), Path(folder), exp.get("name", Path(folder).name),
                exp.get("seeds"), exp.get("sweep_param"))  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m gpp.figures",
        description="redraw learning_curves.png and utility.png from results.json files",
    )
    ap.add_argument("folders", nargs="+", help="experiment output folders (with results.json)")
    args = ap.parse_args(argv)
    for folder in args.folders:
        if not (Path(folder) / "results.json").is_file():
            print(f"python -m gpp.figures: error: no results.json in {folder}", file=sys.stderr)
            return 2
        for path in replot(Path(folder)):
            print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
