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

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gpp import evaluation as ev  # noqa: E402
from gpp.problems import make  # noqa: E402
from scripts.experiment_args import (  # noqa: E402
    add_policy_test_args,
    add_rollout_pi_args,
    check_policy_test_args,
)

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
    scaling = _scaling()
    train_world = CONDITIONS[args.train_condition]
    problem = make("vrp-agent", n=args.n, m=args.m, interrupt=args.interrupt, **train_world)
    res, train_s = scaling.train(args, problem)
    table = res.learner.table
    print(f"trained in {train_s:.0f} s ({res.decisions} decisions)", flush=True)
    cmd = "python scripts/generalisation.py " + " ".join(sys.argv[1:])
    home_terms: dict = {}
    names = args.conditions.split(",")
    # the training condition first: the others' drops are paired with its episodes
    names.sort(key=lambda c: c != args.train_condition)
    for name in names:
        world = CONDITIONS[name]
        prob = make("vrp-agent", n=args.n, m=args.m, interrupt=args.interrupt, **world)
        plain = make("vrp-agent", n=args.n, m=args.m, **world)
        start = ev.start_states(prob, args.test_episodes, args.test_seed)
        tests, timing, variants, exact_note, learned = scaling.policy_tests(
            args, prob, plain, table, start
        )
        if exact_note:
            print(f"exact: {exact_note}", flush=True)
        rows = scaling.compare_rows(tests)
        for key, seconds in timing.items():
            rows[key]["test_s"] = seconds
        # Episode i of every condition comes from the same seed stream position, so the
        # drop from the training condition is a paired difference, episode by episode.
        terms = {k: episode_terms(tests, k) for k in tests if k != "planner"}
        for key, t in terms.items():
            if "share" in t:
                rows[key]["share_of_exact"] = t["share"][0]
                rows[key]["share_of_exact_se"] = _se(t["share"][1])
            for stat, (_, here) in t.items():
                there = home_terms.get(key, {}).get(stat)
                if there is not None and name != args.train_condition:
                    rows[key][f"{stat}_drop_se"] = _se(there[1] - here)
        if name == args.train_condition:
            home_terms = terms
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
            "lookahead_variants": variants,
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


# Policies whose gain over greedy the report follows, with their column names. The route
# rollout learns nothing, so its drop is the layout's alone.
FOLLOWED = (
    ("learned", "learned"),
    ("learned_lookahead", "+ lookahead"),
    ("learned_route_lookahead", "+ route lookahead"),
    ("route_rollout", "route rollout (no table)"),
)
LENGTHS = (
    ("greedy", "greedy"),
    ("greedy_interrupt", "greedy_interrupt"),
    ("learned", "learned"),
    ("learned_lookahead", "+ lookahead"),
    ("route", "route"),
    ("learned_route_lookahead", "+ route lookahead"),
    ("exact", "exact upper"),
)


def gain(row: dict, key: str) -> tuple[float | None, float | None]:
    """1 - mean length / greedy's mean length, on the episodes both ran, and its paired
    standard error."""
    p = row["policies"].get(key, {})
    v = p.get("vs_greedy")
    return (None, None) if v is None else (-v, p.get("vs_greedy_se"))


def share(row: dict, key: str) -> tuple[float | None, float | None]:
    """The share of the exact upper bound's gain over greedy that ``key`` reaches (0 is
    greedy, 1 the exact bound; same 500 episodes) and its standard error (rows measured
    before it was stored: the ratio of the two gains, no error)."""
    p = row["policies"].get(key, {})
    if "share_of_exact" in p:
        return p["share_of_exact"], p.get("share_of_exact_se")
    g, room = gain(row, key)[0], gain(row, "exact")[0]
    return (None, None) if g is None or not room else (g / room, None)


def _ratio(a: np.ndarray, b: np.ndarray) -> tuple[float, np.ndarray]:
    """mean(a) / mean(b) and its per-episode influence (a - r b) / mean(b) (delta method):
    the standard error of the ratio, or of a difference of two ratios measured on paired
    episodes, is the influence's standard deviation over sqrt(episodes)."""
    r = float(a.mean() / b.mean())
    return r, (a - r * b) / b.mean()


def episode_terms(tests: dict, key: str) -> dict:
    """Policy ``key``'s gain over greedy (mean(G - X) / mean(G)) and, with the exact bound
    E, its share of the exact gain (mean(G - X) / mean(G - E)), each as (value, per-episode
    influence); empty if an episode timed out (they would not pair)."""
    g, x, e = tests["greedy"], tests[key], tests.get("exact")
    if not (g.completed.all() and x.completed.all()):
        return {}
    out = {"gain": _ratio(g.length - x.length, g.length)}
    if e is not None and e.completed.all() and (g.length - e.length).mean() > 0:
        out["share"] = _ratio(g.length - x.length, g.length - e.length)
    return out


def _se(influence: np.ndarray) -> float:
    return float(influence.std(ddof=1) / np.sqrt(influence.size))


def _drop(home: tuple, here: tuple, at_home: bool = False, se: float | None = None) -> str:
    """Home minus here, in points, with the paired standard error when the row has it."""
    if at_home or home[0] is None or here[0] is None:
        return "-"
    return f"{100 * (home[0] - here[0]):+.1f}" + ("" if se is None else f" ± {100 * se:.1f}")


def _cells(row: dict, home: dict | None, key: str, stat: str) -> tuple[str, str]:
    """Policy ``key``'s ``stat`` ("gain" or "share") in ``row`` and its drop from the
    training condition's row ``home``, as two table cells."""
    of = gain if stat == "gain" else share
    there = of(home, key) if home else (None,)
    se = row["policies"].get(key, {}).get(f"{stat}_drop_se")
    return _pct(*of(row, key)), _drop(there, of(row, key), row is home, se)


def _pct(x, se=None) -> str:
    if x is None:
        return "-"
    s = f"{100 * x:.1f}%"
    return s + (f" ± {100 * se:.1f}" if se is not None else "")


def _table(header: list[str], lines: list[list[str]]) -> None:
    print("| " + " | ".join(header) + " |")
    print("|---|" + "---:|" * (len(header) - 1))
    for cells in lines:
        print("| " + " | ".join(cells) + " |")


def report(path: str) -> int:
    """Markdown tables of the rows in ``path``, per training run: lengths; every followed
    policy's gain over greedy and its drop from the training condition's (the issue's
    metric, in points); and the room each condition leaves (the exact bound's and the
    planner's own gain over greedy) with the share of it each policy reaches and that
    share's drop."""
    rows = [json.loads(line) for line in open(path) if line.strip()]
    runs: dict[str, list[dict]] = {}
    for r in rows:
        runs.setdefault(r["command"], []).append(r)
    for cmd, group in runs.items():
        home = next((r for r in group if r["condition"] == r["train_condition"]), None)
        have = {k for r in group for k in r["policies"]}
        lengths = [(k, h) for k, h in LENGTHS if k in have]
        followed = [(k, h) for k, h in FOLLOWED if k in have]
        print(f"\n`PYTHONPATH=. {cmd}`\n")

        def length(r, key):
            v = r["policies"].get(key, {}).get("length")
            return "-" if v is None else f"{v:.4f}"

        def planner(r):
            pl = r["policies"].get("planner")
            return f"{pl['length']:.4f} ({pl['episodes']})" if pl else "-"

        _table(
            ["test condition"] + [h for _, h in lengths] + ["planner (ep.)", "unseen", "load"],
            [
                [r["condition"]]
                + [length(r, k) for k, _ in lengths]
                + [planner(r), f"{100 * r['fallback_share']:.1f}%", f"{r['load1']:.1f}"]
                for r in group
            ],
        )
        print("\nGain over greedy (the issue's metric) and its drop from the training condition:\n")
        header = ["test condition"]
        for _, h in followed:
            header += [f"{h} gain", "drop"]
        vs_planner = "learned_route_lookahead" in have and "planner" in have
        _table(
            header + ["+ route lookahead vs planner"] * vs_planner,
            [
                [r["condition"]]
                + [cell for k, _ in followed for cell in _cells(r, home, k, "gain")]
                + [
                    _signed(
                        r["policies"].get("learned_route_lookahead", {}).get("vs_planner"),
                        r["policies"].get("learned_route_lookahead", {}).get("vs_planner_se"),
                    )
                ]
                * vs_planner
                for r in group
            ],
        )
        if "exact" in have:
            print(
                "\nRoom (the exact bound's and the planner's own gain over greedy) and the "
                "share of the exact bound's gain each policy reaches:\n"
            )
            header = ["test condition", "exact gain", "drop", "planner gain (episodes; share)"]
            for _, h in followed:
                header += [f"{h} share", "drop"]
            _table(
                header,
                [
                    [
                        r["condition"],
                        *_cells(r, home, "exact", "gain"),
                        _planner_gain(r),
                    ]
                    + [cell for k, _ in followed for cell in _cells(r, home, k, "share")]
                    for r in group
                ],
            )
        t = group[0]
        print(
            f"\nTraining: {t['train_condition']}, {t['train_episodes']} episodes, "
            f"{t['train_decisions']} decisions, {t['train_s']:.0f} s wall, "
            f"{t['stored_entries']} stored entries; measured "
            f"{group[0].get('measured_utc', '?')} to {group[-1].get('measured_utc', '?')} UTC"
        )
    return 0


def _signed(x, se=None) -> str:
    return "-" if x is None else f"{100 * x:+.1f}%" + (f" ± {100 * se:.1f}" if se else "")


def _planner_gain(r: dict) -> str:
    """The planner's gain over greedy on its own episodes (the first N), and in brackets
    the share of the exact bound's gain on those same episodes it reaches."""
    p = r["policies"]
    pl = p.get("planner")
    if not pl:
        return "-"
    text = f"{_pct(-pl['vs_greedy'], pl.get('vs_greedy_se'))} ({pl['episodes']} ep."
    g = p["greedy"].get("length_on_planner_episodes")
    e = p.get("exact", {}).get("length_on_planner_episodes")
    if g and e and g > e:
        text += f"; {_pct(-pl['vs_greedy'] / (1 - e / g))} of exact's"
    return text + ")"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--report", help="print markdown tables of a results file and exit")
    add_rollout_pi_args(ap, episodes=10000, iterations=1, n=3, m=5)
    ap.add_argument("--train-condition", default="uniform", choices=tuple(CONDITIONS))
    ap.add_argument("--conditions", default="uniform,clustered,depot,world4x,speed2x")
    add_policy_test_args(ap)
    ap.add_argument("--out", default=str(ROOT / "docs/results/generalisation/results.jsonl"))
    args = ap.parse_args()
    if args.report:
        return report(args.report)
    check_policy_test_args(ap, args)
    bad = [c for c in args.conditions.split(",") if c not in CONDITIONS]
    if bad:
        ap.error(f"unknown condition {bad[0]!r}: choose from {', '.join(CONDITIONS)}")
    return measure(args)


if __name__ == "__main__":
    sys.exit(main())
