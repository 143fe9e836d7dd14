"""Measure learned routing at one vrp size: train on the agent-centric view, then the policy
test (500 episodes on a test seed never used in training) against greedy and the exact
optimum where the plan search can run. Appends one JSON row to docs/results/scaling/.

    python scripts/scaling.py --n 3 --m 5 --episodes 10000 [--interrupt] [--iterations 1]
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gpp import evaluation as ev  # noqa: E402
from gpp.baselines.optimal import MAX_ROWS, count_plans  # noqa: E402
from gpp.learning.lookahead import LookaheadPolicy  # noqa: E402
from gpp.learning.rollout_pi import learn_advantages  # noqa: E402
from gpp.problems import make  # noqa: E402


def peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, required=True)
    ap.add_argument("--m", type=int, required=True)
    ap.add_argument("--episodes", type=int, default=5000, help="training episodes per round")
    ap.add_argument("--iterations", type=int, default=1, help="rollout policy-iteration rounds")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--interrupt", action="store_true", help="interruptible options")
    ap.add_argument("--seed", type=int, default=1, help="training seed")
    ap.add_argument("--test-episodes", type=int, default=500)
    ap.add_argument("--test-seed", type=int, default=12345)
    ap.add_argument("--no-lookahead", action="store_true", help="skip the lookahead policies")
    ap.add_argument("--out", default=str(ROOT / "docs/results/scaling/results.jsonl"))
    args = ap.parse_args()

    ov = {"n": args.n, "m": args.m, "interrupt": args.interrupt}
    problem = make("vrp-agent", **ov)
    plain = make("vrp-agent", n=args.n, m=args.m)  # the project's greedy: no interruption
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
    train_peak = peak_mib()
    table = res.learner.table
    keys, _ = table.items()
    states = int(np.unique(keys // problem.n_actions).size)

    start = ev.start_states(problem, args.test_episodes, args.test_seed)
    tests, timing = {}, {}

    def run(name, prob, policy):
        t = time.perf_counter()
        tests[name] = ev.run_policy(prob, policy, start, name=name, seed=args.test_seed)
        timing[name] = time.perf_counter() - t

    run("greedy", plain, ev.greedy_policy)
    if args.interrupt:
        run("greedy_interrupt", problem, ev.greedy_policy)
    learned = ev.table_policy(table.view())
    run("learned", problem, learned)
    if not args.no_lookahead:
        run("greedy_rollout", problem, LookaheadPolicy([ev.greedy_policy]))
        both = LookaheadPolicy([ev.table_policy(table.view()), ev.greedy_policy])
        run("learned_lookahead", problem, both)
    if count_plans(args.n, args.m) * args.test_episodes <= MAX_ROWS:
        vrp = make("vrp", n=args.n, m=args.m, c=2, r_nloiter=0.0, r_ndualalloc=0.0)
        t = time.perf_counter()
        tests["optimal"] = ev.optimal_test(vrp, start)
        timing["optimal"] = time.perf_counter() - t

    g = tests["greedy"]
    rows = {}
    for name, tr in tests.items():
        both_done = tr.completed & g.completed
        row = {
            "length": float(tr.length[tr.completed].mean()),
            "timeouts": tr.timeouts,
            "vs_greedy": float(tr.length[both_done].mean() / g.length[both_done].mean() - 1),
            "test_s": timing[name],
            "per_episode_worse_than_greedy": int((tr.steps > g.steps).sum()),
        }
        if "optimal" in tests:
            o = tests["optimal"]
            ok = tr.completed & o.completed
            row["vs_optimal"] = float(tr.length[ok].mean() / o.length[ok].mean() - 1)
        rows[name] = row
    cmd = "python scripts/scaling.py " + " ".join(sys.argv[1:])
    out = {
        "size": f"{args.n}x{args.m}",
        "command": cmd,
        "interrupt": args.interrupt,
        "train_episodes": res.episodes,
        "train_decisions": res.decisions,
        "train_s": train_s,
        "train_peak_mib": train_peak,
        "peak_mib": peak_mib(),
        "agent_view_states": problem.n_states,
        "agent_view_actions": problem.n_actions,
        "stored_entries": table.stored,
        "stored_states": states,
        "sparse_bytes": table.nbytes,
        "bytes_per_stored_state": table.nbytes / max(states, 1),
        "dense_bytes_agent_view": problem.n_states * problem.n_actions * 8,
        "joint_view_entries_c3": ((args.m + 1) ** args.n) ** 2 * 3 ** (args.n * args.m),
        "test_episodes": args.test_episodes,
        "test_seed": args.test_seed,
        "fallback_share": learned.fallbacks / max(learned.decisions, 1),
        "policies": rows,
    }
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(json.dumps(out) + "\n")
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
