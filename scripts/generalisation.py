"""Generalisation of a learned vrp-agent table: train in one world, test in others.

Trains the rollout-policy-iteration table as scripts/scaling.py does (same learner,
seeds and options), in the training condition (default: uniform layout, Example 6's
world), then runs the policy test of scripts/scaling.py in every test condition: 500
episodes on the test seed, greedy, learned, learned + lookahead, greedy + lookahead, the
exact optimum and the OR-Tools planner on the first --planner-episodes. One JSON row per
test condition is appended to --out as soon as it is measured, with the 1-minute load
average at that moment.

    python scripts/generalisation.py --n 3 --m 5 --episodes 10000 --interrupt
        [--train-condition uniform] [--conditions uniform,clustered,depot,world4x,speed2x]
    python scripts/generalisation.py --report docs/results/generalisation/results.jsonl

Conditions (problem parameters over the vrp defaults): uniform {}; clustered
{layout: clustered} (3 centres, spread 0.05 w); depot {layout: depot}; world4x
{w: 24000} (4 times the side, same 100 m done radius); speed2x {v: 60}; speedhalf
{v: 15}.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gpp import evaluation as ev  # noqa: E402
from gpp.baselines.exact import check_size  # noqa: E402
from gpp.learning.lookahead import LookaheadPolicy  # noqa: E402
from gpp.learning.rollout_pi import learn_advantages  # noqa: E402
from gpp.params import ParamError  # noqa: E402
from gpp.problems import make  # noqa: E402
from scripts.experiment_args import add_rollout_pi_args  # noqa: E402

CONDITIONS = {
    "uniform": {},
    "clustered": {"layout": "clustered"},
    "depot": {"layout": "depot"},
    "world4x": {"w": 24000.0},
    "speed2x": {"v": 60.0},
    "speedhalf": {"v": 15.0},
}


def _scaling():
    spec = importlib.util.spec_from_file_location("scaling_script", ROOT / "scripts/scaling.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def measure(args) -> int:
    compare_rows = _scaling().compare_rows
    train_world = CONDITIONS[args.train_condition]
    problem = make("vrp-agent", n=args.n, m=args.m, interrupt=args.interrupt, **train_world)
    t0 = time.perf_counter()
    res = learn_advantages(
        problem,
        episodes=args.episodes,
        batch=args.batch,
        iterations=args.iterations,
        seed=args.seed,
        table="sparse",
    )
    train_s = time.perf_counter() - t0
    table = res.learner.table
    print(f"trained in {train_s:.0f} s ({res.decisions} decisions)", flush=True)
    cmd = "python scripts/generalisation.py " + " ".join(sys.argv[1:])
    for name in args.conditions.split(","):
        world = CONDITIONS[name]
        prob = make("vrp-agent", n=args.n, m=args.m, interrupt=args.interrupt, **world)
        plain = make("vrp-agent", n=args.n, m=args.m, **world)
        start = ev.start_states(prob, args.test_episodes, args.test_seed)
        tests, timing = {}, {}

        def run(key, pr, policy, start=start, tests=tests, timing=timing):
            t = time.perf_counter()
            tests[key] = ev.run_policy(pr, policy, start, name=key, seed=args.test_seed)
            timing[key] = time.perf_counter() - t

        run("greedy", plain, ev.greedy_policy)
        if args.interrupt:
            run("greedy_interrupt", prob, ev.greedy_policy)
        learned = ev.table_policy(table.view())
        run("learned", prob, learned)
        if not args.no_lookahead:
            run("greedy_rollout", prob, LookaheadPolicy([ev.greedy_policy]))
            run(
                "learned_lookahead",
                prob,
                LookaheadPolicy([ev.table_policy(table.view()), ev.greedy_policy]),
            )
        vrp = plain.base
        try:
            check_size(args.n, args.m, args.test_episodes)
            t = time.perf_counter()
            tests["exact"] = ev.exact_test(vrp, start)
            timing["exact"] = time.perf_counter() - t
        except ParamError as e:
            print(f"exact: {e}", flush=True)
        if args.planner_episodes > 0:
            from gpp.baselines.planner import PlannerSpec

            spec = PlannerSpec(time=args.planner_time, episodes=args.planner_episodes)
            t = time.perf_counter()
            tests["planner"] = ev.planner_test(vrp, start, spec, seed=args.test_seed)
            timing["planner"] = time.perf_counter() - t
        rows = compare_rows(tests)
        for key, seconds in timing.items():
            rows[key]["test_s"] = seconds
        out = {
            "size": f"{args.n}x{args.m}",
            "command": cmd,
            "interrupt": args.interrupt,
            "train_condition": args.train_condition,
            "train_world": train_world,
            "condition": name,
            "world": world,
            "train_episodes": res.episodes,
            "train_decisions": res.decisions,
            "train_s": train_s,
            "stored_entries": table.stored,
            "test_episodes": args.test_episodes,
            "test_seed": args.test_seed,
            "planner_episodes": len(tests["planner"].length) if "planner" in tests else 0,
            "fallback_share": learned.fallbacks / max(learned.decisions, 1),
            "load1": os.getloadavg()[0],
            "measured_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
            "policies": rows,
        }
        path = Path(args.out)
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "a") as f:
            f.write(json.dumps(out) + "\n")
        g = rows["learned"]["vs_greedy"]
        print(f"{name}: learned vs greedy {g:+.2%} (load {out['load1']:.1f})", flush=True)
    return 0


def _pct(x, se=None) -> str:
    if x is None:
        return "-"
    s = f"{100 * x:+.1f}%"
    return s + (f" ± {100 * se:.1f}" if se is not None else "")


def report(path: str) -> int:
    """Markdown tables of the rows in ``path``: per training run, every test condition's
    gains over greedy and their drop from the training condition's, in points."""
    rows = [json.loads(line) for line in open(path) if line.strip()]
    runs: dict[str, list[dict]] = {}
    for r in rows:
        runs.setdefault(r["command"], []).append(r)
    for cmd, group in runs.items():
        home = next((r for r in group if r["condition"] == r["train_condition"]), None)
        print(f"\n`PYTHONPATH=. {cmd}`\n")
        print(
            "| test condition | greedy | greedy_interrupt | learned | learned + lookahead | "
            "exact upper | planner (ep.) | learned gain over greedy | drop (points) | "
            "+ lookahead gain | drop (points) | learned vs planner | + lookahead vs planner "
            "| load |"
        )
        print("|---|" + "---:|" * 13)
        for r in group:
            p = r["policies"]

            def gain(key, r=r):
                v = r["policies"].get(key, {}).get("vs_greedy")
                return None if v is None else -v

            def drop(key, r=r, home=home):
                if home is None or gain(key) is None or gain(key, home) is None:
                    return "-"
                return f"{100 * (gain(key, home) - gain(key)):+.1f}"

            def length(key, p=p):
                v = p.get(key, {}).get("length")
                return "-" if v is None else f"{v:.4f}"

            la = p.get("learned_lookahead", {})
            pl = p.get("planner")
            pl_s = f"{pl['length']:.4f} ({pl['episodes']})" if pl else "-"
            print(
                f"| {r['condition']} | {length('greedy')} | {length('greedy_interrupt')} | "
                f"{length('learned')} | {length('learned_lookahead')} | {length('exact')} | "
                f"{pl_s} | {_pct(gain('learned'), p['learned'].get('vs_greedy_se'))} | "
                f"{drop('learned')} | "
                f"{_pct(gain('learned_lookahead'), la.get('vs_greedy_se'))}"
                f" | {drop('learned_lookahead')} | "
                f"{_pct(p['learned'].get('vs_planner'), p['learned'].get('vs_planner_se'))} | "
                f"{_pct(la.get('vs_planner'), la.get('vs_planner_se'))}"
                f" | {r['load1']:.1f} |"
            )
        t = group[0]
        print(
            f"\nTraining: {t['train_condition']}, {t['train_episodes']} episodes, "
            f"{t['train_decisions']} decisions, {t['train_s']:.0f} s wall, "
            f"{t['stored_entries']} stored entries; unseen-state share per condition: "
            + ", ".join(f"{r['condition']} {100 * r['fallback_share']:.1f}%" for r in group)
        )
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--report", help="print markdown tables of a results file and exit")
    add_rollout_pi_args(ap, episodes=10000, iterations=1, n=3, m=5)
    ap.add_argument("--train-condition", default="uniform", choices=tuple(CONDITIONS))
    ap.add_argument("--conditions", default="uniform,clustered,depot,world4x,speed2x")
    ap.add_argument("--no-lookahead", action="store_true")
    ap.add_argument("--planner-episodes", type=int, default=50)
    ap.add_argument("--planner-time", type=float, default=1.0)
    ap.add_argument("--out", default=str(ROOT / "docs/results/generalisation/results.jsonl"))
    args = ap.parse_args()
    if args.report:
        return report(args.report)
    bad = [c for c in args.conditions.split(",") if c not in CONDITIONS]
    if bad:
        ap.error(f"unknown condition {bad[0]!r}: choose from {', '.join(CONDITIONS)}")
    return measure(args)


if __name__ == "__main__":
    sys.exit(main())
