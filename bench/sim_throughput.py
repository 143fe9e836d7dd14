"""Simulator throughput: primitive environment steps per second, one core.

    python bench/sim_throughput.py [--seconds 0.5] [--repeats 5]

For vrp 2x3 (SMDP options in closed form, in both time models, and step by step: the
reference and the stochastic variants; MDP moves) and taxi at B = 1, 64 and 1024 episodes
per call, with uniformly random decisions and automatic resets; the variants that run
their options step by step in the compiled loop also in the numpy loop it replaced
(B = 1024). Every figure is the median of ``repeats`` timed windows measured in this one run, so the
configurations are compared side by side on the same (shared, noisy) machine. Writes
docs/benchmarks/sim_throughput.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import sys
import time

import numpy as np

# The checkout's gpp, not an installed copy (a script's own folder is first on sys.path).
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
from gpp.problems import make  # noqa: E402

try:
    from bench.machine import load_note, loadavg
except ImportError:  # run as a script from bench/
    from machine import load_note, loadavg

VRP23 = {"n": 2, "m": 3}
# The closed form (``jump``) covers line agents in a static world with p_fail = 0, in both
# time models; everything else runs its options primitive step by primitive step, and so
# does ``jump=false`` (the reference the closed form is tested against).
CONFIGS = [
    ("vrp 2x3 smdp (closed-form options)", "vrp", VRP23),
    ("vrp 2x3 smdp time=stepped (closed form)", "vrp", {**VRP23, "time": "stepped"}),
    ("vrp 2x3 smdp jump=false (step by step)", "vrp", {**VRP23, "jump": False}),
    ("vrp 2x3 smdp env=windy (step by step)", "vrp", {**VRP23, "env": "windy"}),
    ("vrp 2x3 smdp p_fail=0.1 (step by step)", "vrp", {**VRP23, "p_fail": 0.1}),
    ("vrp 2x3 smdp task=wandering (step by step)", "vrp", {**VRP23, "task": "wandering"}),
    ("vrp 2x3 smdp agent=grid (step by step)", "vrp", {**VRP23, "agent": "grid"}),
    ("vrp 2x3 smdp agent=uav (step by step)", "vrp", {**VRP23, "agent": "uav"}),
    ("vrp 2x3 mdp (compass moves)", "vrp", {**VRP23, "view": "mdp"}),
    ("taxi 2x3 smdp (loiter)", "taxi", {}),
    ("taxi 2x3 smdp (noloiter)", "taxi", {"variant": "noloiter"}),
]
BOUND = 3.0  # issue 12: every problem within 3x of the closed form per decision


def window(problem, batch: int, seconds: float, seed: int) -> tuple[float, float]:
    rng = np.random.default_rng(seed)
    state = problem.reset(rng, batch)
    steps = decisions = 0
    start = time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        action = rng.integers(0, problem.n_actions, batch)
        d = problem.decide(state, action, rng, gamma=0.99)
        steps += int(d.duration.sum())
        decisions += int((d.duration > 0).sum())
        ended = d.terminated | d.truncated
        if ended.any():
            problem.reset_where(state, ended, rng)
    return steps / elapsed, decisions / elapsed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=0.5)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default="docs/benchmarks")
    args = ap.parse_args()
    load0 = loadavg()
    rows = []
    numpy_rows = []
    for label, name, params in CONFIGS:
        try:
            problem = make(name, **params)
        except Exception as exc:  # a problem not built yet is reported, not fatal
            print(f"{label}: skipped ({exc})")
            continue
        for batch in (1, 64, 1024):
            samples = [window(problem, batch, args.seconds, seed) for seed in range(args.repeats)]
            sps = statistics.median(s for s, _ in samples)
            dps = statistics.median(d for _, d in samples)
            rows.append(
                {
                    "config": label,
                    "batch": batch,
                    "steps_per_s": sps,
                    "decisions_per_s": dps,
                    "repeats": args.repeats,
                }
            )
            print(f"{label:38s} B={batch:5d}  {sps:12,.0f} steps/s  {dps:11,.0f} decisions/s")
        if uses_compiled_steps(problem):
            # The numpy loop the compiled one replaced, side by side in this run (B = 1024).
            problem.compiled = False
            samples = [window(problem, 1024, args.seconds, seed) for seed in range(args.repeats)]
            problem.compiled = True
            dps = statistics.median(d for _, d in samples)
            numpy_rows.append({"config": label, "decisions_per_s": dps})
            print(f"{label:38s} B= 1024  numpy loop {dps:11,.0f} decisions/s")
    load1 = loadavg()
    print(f"load average: start {load0}, end {load1}")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {
        "command": "python bench/sim_throughput.py",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cpus": os.cpu_count(),
        "machine": platform.machine(),
        "seconds_per_window": args.seconds,
        "when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "loadavg_start": load0,
        "loadavg_end": load1,
    }
    (out / "sim_throughput.json").write_text(
        json.dumps({"meta": meta, "rows": rows, "numpy_loop": numpy_rows}, indent=1)
    )
    lines = [
        "# Simulator throughput",
        "",
        f"Measured {meta['when']} with `{meta['command']}` (Python {meta['python']}, numpy "
        f"{meta['numpy']}, {meta['cpus']} cores, one process). Median of {args.repeats} "
        f"windows of {args.seconds} s each, random decisions, automatic resets.",
        "",
        load_note(load0, load1),
        "",
        "| configuration | B | primitive steps/s | decisions/s |",
        "|---|---:|---:|---:|",
    ]
    lines += [
        f"| {r['config']} | {r['batch']} | {r['steps_per_s']:,.0f} | {r['decisions_per_s']:,.0f} |"
        for r in rows
    ]
    lines += ["", *ratio_lines(rows), "", *numpy_lines(rows, numpy_rows)]
    page = out / "sim_throughput.md"
    notes = kept_notes(page.read_text()) if page.exists() else []
    page.write_text("\n".join(lines + ([""] + notes if notes else [])) + "\n")


def kept_notes(text: str) -> list[str]:
    """The page's hand-written sections (its first ``## `` heading on), which this script
    does not generate and so keeps under the new table: until 2026-12-25 a run dropped
    them, and with them the notes on how far one run's ratios can be trusted."""
    lines = text.splitlines()
    start = next((i for i, line in enumerate(lines) if line.startswith("## ")), len(lines))
    return lines[start:]


def uses_compiled_steps(problem) -> bool:
    """The problem runs its step-by-step options in the compiled loop (vrp: line and grid
    agents where the closed form does not apply)."""
    if not hasattr(problem, "compiled") or problem.can_jump():
        return False
    rng = np.random.default_rng(0)
    return bool(problem.compiled_steps(problem.reset(rng, 1), rng))


def numpy_lines(rows: list[dict], numpy_rows: list[dict]) -> list[str]:
    """The compiled step-by-step loop against the numpy loop, B = 1024, this run."""
    if not numpy_rows:
        return []
    at = {r["config"]: r["decisions_per_s"] for r in rows if r["batch"] == 1024}
    out = [
        "The compiled step-by-step options (gpp.kernels.option_steps) against the numpy loop "
        "they replaced (`FleetProblem._step_loop`, which taxi's traffic-bound cabs and nyc "
        "speeds still run), "
        "B = 1,024, measured side by side in this run:",
        "",
        "| configuration | numpy loop, decisions/s | compiled, decisions/s | speed-up |",
        "|---|---:|---:|---:|",
    ]
    for r in numpy_rows:
        fast = at[r["config"]]
        out.append(
            f"| {r['config']} | {r['decisions_per_s']:,.0f} | {fast:,.0f} | "
            f"{fast / r['decisions_per_s']:.1f}x |"
        )
    return out


def ratio_lines(rows: list[dict]) -> list[str]:
    """Per decision at the largest batch, each configuration against the closed form, as
    measured in this run (the issue's bound is BOUND times)."""
    big = max(r["batch"] for r in rows)
    at = {r["config"]: r["decisions_per_s"] for r in rows if r["batch"] == big}
    base_label = CONFIGS[0][0]
    base = at.get(base_label)
    if not base:
        return []
    out = [
        f"Decisions per second at B = {big:,} against {base_label} ({base:,.0f}/s), in this "
        f"run; issue 12's bound is {BOUND:g}x:",
        "",
        "| configuration | slower by | within the bound |",
        "|---|---:|---|",
    ]
    for label, dps in at.items():
        if label == base_label or not dps:
            continue
        ratio = base / dps
        out.append(f"| {label} | {ratio:.1f}x | {'yes' if ratio <= BOUND else 'no'} |")
    return out


if __name__ == "__main__":
    main()
