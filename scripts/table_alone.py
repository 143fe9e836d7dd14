"""The learned table alone on vrp-agent: one training variant, then the policy test.

Trains ``learn_advantages`` with the variant's options and tests the table (one look-up
per agent decision) against greedy, interruptible greedy and the exact optimum's
achievable upper bound on the test episodes (seed 12345 unless told), the same start
states and gaps as scripts/scaling.py (its ``compare_rows``). Appends one JSON row.

    python scripts/table_alone.py --n 2 --m 3 --episodes 20000 --iterations 2 --interrupt \\
        [--fresh] [--follow table] [--alpha-d 0.05] --variant NAME
    python scripts/table_alone.py --report docs/results/table_alone/results.jsonl

``--report`` prints the rows of a results file as the markdown table of
docs/results/table_alone.md (rows of scripts/scaling.py --no-lookahead included).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gpp import evaluation as ev  # noqa: E402
from gpp.learning.rollout_pi import learn_advantages  # noqa: E402
from gpp.problems import make  # noqa: E402
from scripts.experiment_args import add_rollout_pi_args  # noqa: E402
from scripts.scaling import compare_rows, peak_mib  # noqa: E402


def _pct(x) -> str:
    return "-" if x is None else f"{x:+.1%}"


def report(path: str) -> None:
    print(
        "| size | variant | training episodes | learned | vs exact upper | vs greedy (± 1 s.e.) "
        "| vs greedy_interrupt | training s (load) | states stored | no preference | command |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for line in open(path):
        r = json.loads(line)
        pol = r["policies"]
        le, gi = pol["learned"], pol.get("greedy_interrupt")
        vs_gi = le["length"] / gi["length"] - 1 if gi else None
        load = r.get("load_1min_start")
        train = f"{r['train_s']:.1f}" + (f" ({load:.1f})" if load is not None else "")
        # Rows from before the paired s.e. to exact was recorded have none.
        se_exact = f" ± {le['vs_exact_se']:.1%}" if le.get("vs_exact_se") is not None else ""
        print(
            f"| {r['size']} | {r.get('variant', 'baseline (scaling.py)')} "
            f"| {r['train_episodes']:,} | {le['length']:.4f} "
            f"| {_pct(le.get('vs_exact'))}{se_exact} "
            f"| {_pct(le['vs_greedy'])} ± {le['vs_greedy_se']:.1%} "
            f"| {_pct(vs_gi)} | {train} "
            f"| {r['stored_states']:,} | {r['fallback_share']:.0%} "
            f"| `PYTHONPATH=. {r['command']}` |"
        )


def main() -> int:
    if len(sys.argv) == 3 and sys.argv[1] == "--report":
        report(sys.argv[2])
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_rollout_pi_args(ap, episodes=10000, iterations=2)
    ap.add_argument("--fresh", action="store_true", help="a new table every round")
    ap.add_argument("--follow", default="lookahead", choices=("lookahead", "table"))
    ap.add_argument(
        "--features", default="coarse", help="vrp-agent view: features= of agent_view.FEATURES"
    )
    ap.add_argument("--k", type=int, default=3, help="vrp-agent candidate slots")
    ap.add_argument("--alpha", type=float, default=0.5)
    ap.add_argument("--alpha-d", type=float, default=0.05)
    ap.add_argument("--variant", required=True, help="name of the row")
    ap.add_argument("--out", default=str(ROOT / "docs/results/table_alone/results.jsonl"))
    args = ap.parse_args()

    view = {"features": args.features, "k": args.k}
    problem = make("vrp-agent", n=args.n, m=args.m, interrupt=args.interrupt, **view)
    plain = make("vrp-agent", n=args.n, m=args.m, **view)
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    res = learn_advantages(
        problem,
        episodes=args.episodes,
        batch=args.batch,
        iterations=args.iterations,
        seed=args.seed,
        alpha=args.alpha,
        alpha_d=args.alpha_d,
        fresh=args.fresh,
        follow=args.follow,
    )
    train_s = time.perf_counter() - t0
    table = res.learner.table
    keys, _ = table.items()
    start = ev.start_states(problem, args.test_episodes, args.test_seed)
    learned = ev.table_policy(table.view())
    tests = {
        "greedy": ev.run_policy(plain, ev.greedy_policy, start, name="greedy", seed=args.test_seed),
        "learned": ev.run_policy(problem, learned, start, name="learned", seed=args.test_seed),
    }
    if args.interrupt:
        tests["greedy_interrupt"] = ev.run_policy(
            problem, ev.greedy_policy, start, name="greedy_interrupt", seed=args.test_seed
        )
    tests["exact"] = ev.exact_test(plain.base, start)
    out = {
        "size": f"{args.n}x{args.m}",
        "variant": args.variant,
        "command": "python scripts/table_alone.py " + shlex.join(sys.argv[1:]),
        "train_episodes": res.episodes,
        "train_decisions": res.decisions,
        "train_s": train_s,
        "load_1min_start": load,
        "load_1min_end": os.getloadavg()[0],
        "peak_mib": peak_mib(),
        "stored_entries": table.stored,
        "stored_states": int(np.unique(keys // problem.n_actions).size),
        "fallback_share": learned.fallbacks / max(learned.decisions, 1),
        "test_episodes": args.test_episodes,
        "test_seed": args.test_seed,
        "policies": compare_rows(tests),
    }
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(json.dumps(out) + "\n")
    pol = out["policies"]
    print(
        f"{out['size']} {args.variant}: learned {pol['learned']['length']:.4f} "
        f"vs exact {pol['learned']['vs_exact']:+.2%} vs greedy {pol['learned']['vs_greedy']:+.2%}"
        f" | train {train_s:.1f}s, {out['stored_states']} states, load {load:.2f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
