"""Simulator throughput: primitive environment steps per second, one core.

    python bench/sim_throughput.py [--seconds 0.5] [--repeats 5]

For vrp 2x3 (SMDP options, closed form and stepped; MDP moves) and taxi at B = 1, 64 and
1024 episodes per call, with uniformly random decisions and automatic resets. Every
figure is the median of ``repeats`` timed windows measured in this one run, so the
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
import time

import numpy as np

from gpp.problems import make

try:
    from bench.machine import load_note, loadavg
except ImportError:  # run as a script from bench/
    from machine import load_note, loadavg

CONFIGS = [
    ("vrp 2x3 smdp (closed-form options)", "vrp", {"n": 2, "m": 3}),
    ("vrp 2x3 smdp (stepped options)", "vrp", {"n": 2, "m": 3, "jump": False}),
    ("vrp 2x3 mdp (compass moves)", "vrp", {"n": 2, "m": 3, "view": "mdp"}),
    ("taxi 2x3 smdp (loiter)", "taxi", {}),
    ("taxi 2x3 smdp (noloiter)", "taxi", {"variant": "noloiter"}),
]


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
    (out / "sim_throughput.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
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
    (out / "sim_throughput.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
