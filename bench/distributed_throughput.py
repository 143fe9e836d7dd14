"""Distributed vs in-process throughput on the same config, measured side by side.

    python bench/distributed_throughput.py [--episodes 1000000] [--repeats 3] [--out FILE]

For each repeat: the single-process trainer (``gpp.train.train``), then a learner with 1
and with 2 actors as real OS processes over Zenoh on 127.0.0.1 (the learner's embedded
router). Reported, as medians over repeats: transitions/s applied by the learner (first to
last applied batch; in-process: all transitions over the training wall time), learner
updates/s (Q updates over the time spent inside ``Learner.update``), bytes on the wire per
transition, and snapshot latency from learner publish to actor adoption (p50/p99 over the
actors' adoptions). Writes docs/benchmarks/distributed.md. Not a test: numbers depend on
the machine (this one has os.cpu_count() cores, shared by all processes).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.machine import load_note, loadavg  # noqa: E402
from gpp.config import run_defaults  # noqa: E402
from gpp.train import make_config, make_problem, train  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def in_process(episodes: int) -> dict[str, float]:
    cfg = make_config({**run_defaults("vrp"), "episodes": episodes})
    problem = make_problem(cfg.problem, cfg.overrides)
    t0 = time.perf_counter()
    result = train(cfg, problem=problem)
    wall = time.perf_counter() - t0
    n = result.learner.total_updates  # smdp_q: one Q update per transition
    return {"transitions_per_s": n / wall, "updates_per_s": result.updates_per_second}


def distributed(episodes: int, actors: int) -> dict[str, float]:
    port, run = free_port(), f"bench{actors}"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    gpp = [sys.executable, "-m", "cli"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        learner = subprocess.Popen(
            [*gpp, "learner", "--run", run, "--listen", f"tcp/127.0.0.1:{port}", "--quiet"]
            + ["--no-checkpoint", "--episodes", str(episodes), "--summary", str(tmp / "l.json")],
            env=env,
            stdout=subprocess.DEVNULL,
        )
        procs = [
            subprocess.Popen(
                [*gpp, "actor", "--run", run, "--id", str(i)]
                + ["--connect", f"tcp/127.0.0.1:{port}", "--summary", str(tmp / f"a{i}.json")],
                env=env,
                stdout=subprocess.DEVNULL,
            )
            for i in range(actors)
        ]
        try:
            learner.wait(timeout=600)
            for p in procs:
                p.wait(timeout=30)
        finally:
            for p in [*procs, learner]:
                if p.poll() is None:
                    p.kill()
                    p.wait()
        s = json.loads((tmp / "l.json").read_text())
        a = [json.loads((tmp / f"a{i}.json").read_text()) for i in range(actors)]
    sent = sum(x["sent_transitions"] for x in a)
    return {
        "transitions_per_s": s["transitions_per_s"],
        "updates_per_s": s["updates_per_s"],
        "bytes_per_transition": sum(x["sent_bytes"] for x in a) / max(sent, 1),
        "idle_share": s.get("idle_share"),
        "adopt_p50_ms": statistics.median(x["adoption_ms_p50"] or 0 for x in a),
        "adopt_p99_ms": max(x["adoption_ms_p99"] or 0 for x in a),
        "gap_to_greedy": next(
            r.get("gap_to_greedy") for r in s["policy_test"] if r["policy"] == "learned"
        ),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "docs/benchmarks/distributed.md"))
    args = ap.parse_args()
    rows: dict[str, list[dict[str, float]]] = {"in-process": [], "1 actor": [], "2 actors": []}
    load0 = loadavg()
    for r in range(args.repeats):
        rows["in-process"].append(in_process(args.episodes))
        rows["1 actor"].append(distributed(args.episodes, 1))
        rows["2 actors"].append(distributed(args.episodes, 2))
        print(f"repeat {r + 1}/{args.repeats}: " + json.dumps({k: v[-1] for k, v in rows.items()}))

    def med(name: str, key: str) -> float | None:
        vals = [x[key] for x in rows[name] if x.get(key) is not None]
        return statistics.median(vals) if vals else None

    load1 = loadavg()
    base = med("in-process", "transitions_per_s")
    lines = [
        "# Distributed throughput (bench/distributed_throughput.py)",
        "",
        f"Default run (vrp 2x3 SMDP, smdp_q, pi3, batch 1024), {args.episodes:,} episodes per "
        f"measurement, medians of {args.repeats} repeats measured side by side in one run on "
        f"{platform.machine()} with {os.cpu_count()} cores (learner, actors and the in-process "
        f"trainer share them). Measured {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}. "
        f"Command: `python bench/distributed_throughput.py --episodes {args.episodes} "
        f"--repeats {args.repeats}`.",
        "",
        load_note(load0, load1),
        "",
        "| run | transitions/s | vs in-process | learner updates/s | bytes/transition "
        "| snapshot adoption p50 / p99 ms | learner idle |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name in rows:
        tps, ups = med(name, "transitions_per_s"), med(name, "updates_per_s")
        bpt = med(name, "bytes_per_transition")
        p50, p99 = med(name, "adopt_p50_ms"), med(name, "adopt_p99_ms")
        idle = med(name, "idle_share")
        lines.append(
            f"| {name} | {tps:,.0f} | {100 * tps / base:.0f}% | {ups:,.0f} | "
            + (f"{bpt:.1f} | {p50:.1f} / {p99:.1f} |" if bpt else "- | - |")
            + (f" {100 * idle:.0f}% |" if idle is not None else " - |")
        )
    lines += [
        "",
        "transitions/s: transitions applied by the learner per second of wall time (first to "
        "last applied batch; in-process: over the whole training loop, rollout included). "
        "learner updates/s: Q updates per second spent inside `Learner.update` only. "
        "Adoption latency: learner publish time to actor adoption (same machine clock). "
        "Learner idle: share of the learner's wall time spent waiting with nothing to apply "
        "(near 0: the learner is the limit).",
        "",
    ]
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
