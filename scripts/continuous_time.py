"""One row of docs/results/continuous_time.md: greedy, the stepped plan-search optimum, the
continuous plan-search optimum, the Held-Karp bounds and the learned policy on the same
seeded test episodes of static vrp n x m.

The learned policy is trained exactly as ``gpp train`` does with no arguments (SMDP-Q,
pi_3, relative cost bins, time-only reward) except for n, m, c and the episode budget,
on the continuous-time simulator (the default), with training seed 0; the test episodes
come from ``--test-seed`` (a different stream: gpp.evaluation.start_states).

    python scripts/continuous_time.py --n 2 --m 3 --c 5 --episodes 1000000
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from gpp.cli_train import DEFAULT_RUN, DEFAULT_VRP

from gpp import evaluation as ev
from gpp.train import make_config, make_problem, train


def gap(a: ev.PolicyTest, b: ev.PolicyTest) -> float:
    both = a.completed & b.completed
    return float(a.length[both].mean() / b.length[both].mean() - 1.0)


def exact_timing(args) -> None:
    """Wall time and bounds of the exact DP alone (greedy beside it for scale)."""
    import resource

    from gpp.baselines.exact import estimate, solve_exact

    cont = make_problem("vrp", {**DEFAULT_VRP, "n": args.n, "m": args.m, "c": args.c})
    start = ev.start_states(cont, args.test_episodes, args.test_seed)
    t0 = time.time()
    result = solve_exact(cont, start)
    seconds = time.time() - t0
    greedy = ev.run_policy(cont, ev.greedy_policy, start, name="greedy")
    out = {
        "n": args.n,
        "m": args.m,
        "episodes": args.test_episodes,
        "exact_s": round(seconds, 2),
        "estimate_s": round(estimate(args.n, args.m, args.test_episodes)[0], 2),
        "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
        "greedy": float(greedy.length.mean()),
        "exact_upper": float(result.upper["length"].mean()),
        "exact_lower": float(result.lower["length"].mean()),
        "exact_share": float(result.exact.mean()),
    }
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


def dt_sweep(args) -> None:
    """The stepped optimum's excess over the continuous one as the step shrinks."""
    overrides = {**DEFAULT_VRP, "n": args.n, "m": args.m, "c": args.c}
    cont = make_problem("vrp", overrides)
    start = ev.start_states(cont, args.test_episodes, args.test_seed)
    ref = ev.optimal_test(cont, start)
    rows = []
    for dt in (float(x) for x in args.dt_sweep.split(",")):
        # Same world time budget (t_max x dt) as the default 10 s steps.
        stepped = make_problem(
            "vrp", {**overrides, "time": "stepped", "dt": dt, "t_max": int(10_000 / dt)}
        )
        opt = ev.optimal_test(stepped, start)
        rows.append({"dt": dt, "plan_stepped": float(opt.length.mean()), "gap": gap(opt, ref)})
    out = {"n": args.n, "m": args.m, "plan_continuous": float(ref.length.mean()), "dt": rows}
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2)
    ap.add_argument("--m", type=int, default=3)
    ap.add_argument("--c", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=DEFAULT_RUN["episodes"])
    ap.add_argument("--test-episodes", type=int, default=500)
    ap.add_argument("--test-seed", type=int, default=2026)
    ap.add_argument("--json", default=None, help="also write the row here")
    ap.add_argument(
        "--dt-sweep",
        default=None,
        help="comma-separated dt (s): only the stepped plan-search optimum at each dt vs the "
        "continuous one (no training)",
    )
    ap.add_argument(
        "--exact-only", action="store_true", help="only time the Held-Karp optimum (no training)"
    )
    args = ap.parse_args()
    if args.exact_only:
        exact_timing(args)
        return
    if args.dt_sweep:
        dt_sweep(args)
        return

    overrides = {**DEFAULT_VRP, "n": args.n, "m": args.m, "c": args.c}
    config = make_config({**DEFAULT_RUN, "episodes": args.episodes, "overrides": overrides})
    cont = make_problem("vrp", overrides)
    stepped = make_problem("vrp", {**overrides, "time": "stepped"})
    assert cont.continuous and not stepped.continuous

    t0 = time.time()
    result = train(config, problem=cont)
    train_s = time.time() - t0
    start = ev.start_states(cont, args.test_episodes, args.test_seed)
    learned = ev.run_policy(cont, ev.table_policy(result.snapshot.q), start, name="learned")
    greedy = ev.run_policy(cont, ev.greedy_policy, start, name="greedy")
    plan_c = ev.optimal_test(cont, start)
    t0 = time.time()
    exact = ev.exact_test(cont, start)
    exact_s = time.time() - t0
    plan_s = ev.optimal_test(stepped, start)
    greedy_s = ev.run_policy(stepped, ev.greedy_policy, start, name="greedy")
    lower = exact.extra["lower_length"]

    row = {
        "n": args.n,
        "m": args.m,
        "c": args.c,
        "episodes": args.episodes,
        "train_s": round(train_s, 1),
        "test_episodes": args.test_episodes,
        "test_seed": args.test_seed,
        "greedy": float(greedy.length.mean()),
        "greedy_stepped": float(greedy_s.length.mean()),
        "plan_stepped": float(plan_s.length.mean()),
        "plan_continuous": float(plan_c.length.mean()),
        "exact_upper": float(exact.length.mean()),
        "exact_lower": float(lower.mean()),
        "exact_share": exact.extra["exact_share"],
        "exact_s": round(exact_s, 2),
        "learned": float(learned.length.mean()),
        "learned_timeouts": learned.timeouts,
        "fallback_share": learned.extra["fallbacks"] / max(learned.extra["decisions"], 1),
        "learned_vs_greedy": gap(learned, greedy),
        "learned_vs_plan_stepped": gap(learned, plan_s),
        "learned_vs_plan_continuous": gap(learned, plan_c),
        "learned_vs_exact_upper": gap(learned, exact),
        "learned_vs_exact_lower": float(learned.length.mean() / lower.mean() - 1.0),
        "plan_stepped_vs_plan_continuous": gap(plan_s, plan_c),
    }
    assert np.isfinite(exact.length).all()
    print(json.dumps(row, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(row, f, indent=1)


if __name__ == "__main__":
    main()
