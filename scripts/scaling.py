"""Measure learned routing at one vrp size: train on the agent-centric view, then the policy
test (500 episodes on a test seed never used in training) against greedy, the exact
continuous-time optimum where it runs (gpp/baselines/exact.py) and the OR-Tools planner
(gpp/baselines/planner.py) on the first --planner-episodes of the same start states.
Appends one JSON row to docs/results/scaling/.

    python scripts/scaling.py --n 3 --m 5 --episodes 10000 [--interrupt] [--iterations 1]
        [--task wandering | --env windy | --p-fail 0.1] [--planner-episodes 50]
        [--samples 1,4,8] [--crn-samples 4] [--route regret]

--samples and --crn-samples add one learned + lookahead row per K futures averaged per
action (independent, or on common random numbers); --route adds the insertion-route base
(gpp/learning/route_base.py) alone, the lookahead over it alone, and the lookahead over
{learned, greedy, route}. None of them uses the planner.

Every policy's decision latency is recorded: for the batched policies (greedy, learned,
lookahead) a call's wall time divided by the decisions it made, for the planner each
episode's decision timed on its own. A decision is one agent's choice on the agent view
(greedy, learned, lookahead) and one joint allocation for the planner.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gpp import evaluation as ev  # noqa: E402
from gpp.baselines.exact import check_size  # noqa: E402
from gpp.learning.lookahead import LookaheadPolicy  # noqa: E402
from gpp.learning.rollout_pi import learn_advantages  # noqa: E402
from gpp.learning.route_base import RouteBase  # noqa: E402
from gpp.params import ParamError  # noqa: E402
from gpp.problems import make  # noqa: E402
from scripts.experiment_args import (  # noqa: E402
    add_policy_test_args,
    add_rollout_pi_args,
    check_policy_test_args,
)


def peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def compare_rows(tests: dict) -> dict:
    """Per policy: mean length, timeouts, gaps to greedy, exact (upper and lower) and the
    planner, each paired on the episodes both ran (the planner ran only the first N), and
    the decision latency. ``tests`` maps names to PolicyTests; needs "greedy"."""
    g = tests["greedy"]
    rows = {}
    for name, tr in tests.items():
        n = len(tr.length)  # the planner's episodes are the first n of everyone's
        gn = ev.PolicyTest(
            "greedy", g.steps[:n], g.length[:n], g.distance[:n], g.completed[:n], g.timeout
        )
        row = {
            "episodes": n,
            "length": float(tr.length[tr.completed].mean()) if tr.completed.any() else None,
            "distance": float(tr.distance[tr.completed].mean()) if tr.completed.any() else None,
            "timeouts": tr.timeouts,
            "distance_vs_greedy": ev.paired_gap(tr, gn, "distance")[0],
            "per_episode_worse_than_greedy": int(
                ((tr.length > gn.length + 1e-9) & tr.completed & gn.completed).sum()
            ),
        }
        row["vs_greedy"], row["vs_greedy_se"] = ev.paired_gap(tr, gn)
        for key in (
            "latency_ms_median",
            "latency_ms_p95",
            "latency_kind",
            "decisions_timed",
            "plan_ms_median",
            "replans",
        ):
            if key in tr.extra:
                row[key] = tr.extra[key]
        if "exact" in tests:
            e = tests["exact"]
            # Paired, so the s.e. is far smaller than the greedy gap's: says whether a gap
            # near the 3% target is told apart from it.
            row["vs_exact"], row["vs_exact_se"] = ev.paired_gap(tr, e)
            lower = ev.PolicyTest(
                "exact_lower",
                e.steps,
                np.asarray(e.extra["lower_length"]),
                e.distance,
                e.completed,
                e.timeout,
            )
            row["vs_exact_lower"] = ev.paired_gap(tr, lower)[0]
        if "planner" in tests:
            pl = tests["planner"]
            k = len(pl.length)
            sub = ev.PolicyTest(
                tr.policy,
                tr.steps[:k],
                tr.length[:k],
                tr.distance[:k],
                tr.completed[:k],
                tr.timeout,
            )
            row["vs_planner"], row["vs_planner_se"] = ev.paired_gap(sub, pl)
            row["length_on_planner_episodes"] = (
                float(sub.length[sub.completed].mean()) if sub.completed.any() else None
            )
        rows[name] = row
    return rows


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()]


def train(args, problem):
    """Rollout policy iteration on the sparse table with the flags of
    experiment_args.add_rollout_pi_args: (result, wall seconds)."""
    t0 = time.perf_counter()
    res = learn_advantages(
        problem,
        episodes=args.episodes,
        batch=args.batch,
        iterations=args.iterations,
        seed=args.seed,
        table="sparse",
    )
    return res, time.perf_counter() - t0


def policy_tests(args, problem, plain, table, start):
    """Every policy of the test on the same start states: greedy (on ``plain``, the view
    without interruption), greedy_interrupt, learned (``table``), the lookaheads the flags
    of experiment_args.add_policy_test_args ask for, the exact optimum and the planner.
    Returns (tests, wall seconds per test, lookahead variants, why exact was refused or
    None, the learned policy, which counts its unseen states)."""
    tests, timing, variants = {}, {}, {}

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
        if args.route:
            run("route", problem, RouteBase(args.route))
            run("route_rollout", problem, LookaheadPolicy([RouteBase(args.route)]))
            variants["route_rollout"] = {"samples": 1, "crn": False, "bases": ["route"]}
        kinds = [(False, "learned_lookahead", ["learned", "greedy"])]
        if args.route:
            kinds.append((True, "learned_route_lookahead", ["learned", "greedy", "route"]))
        for with_route, stem, names in kinds:
            for k, crn in [(k, False) for k in _ints(args.samples)] + [
                (k, True) for k in _ints(args.crn_samples)
            ]:
                name = stem + (f"_k{k}" if k > 1 or crn else "") + ("_crn" * crn)
                bases = [ev.table_policy(table.view()), ev.greedy_policy]
                if with_route:
                    bases.append(RouteBase(args.route))
                run(name, problem, LookaheadPolicy(bases, samples=k, crn=crn))
                variants[name] = {"samples": k, "crn": crn, "bases": names}
                if args.protect > 0 and k > 1:
                    # The incumbent is the first base: the route base where there is one.
                    order = bases[-1:] + bases[:-1] if with_route else bases
                    z_name = f"{name}_z{args.protect:g}"
                    look = LookaheadPolicy(order, samples=k, crn=crn, protect=args.protect)
                    run(z_name, problem, look)
                    variants[z_name] = {
                        "samples": k,
                        "crn": crn,
                        "bases": (names[-1:] + names[:-1]) if with_route else names,
                        "protect": args.protect,
                        "kept": look.kept,
                        "decided": look.decided,
                    }
    # The exact optimum and the planner run on the wrapped vrp (joint options): same
    # simulator, parameters and start states as the agent view.
    vrp = plain.base
    exact_note = None
    if not args.no_exact:
        try:
            check_size(args.n, args.m, args.test_episodes)
            t = time.perf_counter()
            tests["exact"] = ev.exact_test(vrp, start)
            timing["exact"] = time.perf_counter() - t
        except ParamError as e:
            exact_note = str(e)
    if args.planner_episodes > 0:
        from gpp.baselines.planner import PlannerSpec

        spec = PlannerSpec(time=args.planner_time, episodes=args.planner_episodes)
        t = time.perf_counter()
        tests["planner"] = ev.planner_test(vrp, start, spec, seed=args.test_seed)
        timing["planner"] = time.perf_counter() - t

    return tests, timing, variants, exact_note, learned


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_rollout_pi_args(ap, episodes=5000, iterations=1)
    ap.add_argument("--task", default=None, help="vrp task model (static, wandering, ...)")
    ap.add_argument("--env", default=None, help="vrp environment (static, windy, ...)")
    ap.add_argument("--p-fail", type=float, default=None, help="action failure probability")
    ap.add_argument("--time", default=None, help="continuous (the default) or stepped")
    ap.add_argument(
        "--k", type=int, default=None, help="candidate slots per agent decision (vrp-agent k)"
    )
    add_policy_test_args(ap)
    ap.add_argument("--out", default=str(ROOT / "docs/results/scaling/results.jsonl"))
    args = ap.parse_args()

    world = {
        k: v
        for k, v in (
            ("task", args.task),
            ("env", args.env),
            ("p_fail", args.p_fail),
            ("time", args.time),
            ("k", args.k),
        )
        if v is not None
    }
    check_policy_test_args(ap, args)
    problem = make("vrp-agent", n=args.n, m=args.m, interrupt=args.interrupt, **world)
    # the project's greedy: no interruption
    plain = make("vrp-agent", n=args.n, m=args.m, **world)
    res, train_s = train(args, problem)
    train_peak = peak_mib()
    table = res.learner.table
    keys, _ = table.items()
    states = int(np.unique(keys // problem.n_actions).size)

    start = ev.start_states(problem, args.test_episodes, args.test_seed)
    tests, timing, variants, exact_note, learned = policy_tests(args, problem, plain, table, start)
    rows = compare_rows(tests)
    for name, seconds in timing.items():
        rows[name]["test_s"] = seconds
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
        "world": world,
        "time": problem.params.time,
        "test_episodes": args.test_episodes,
        "planner_episodes": len(tests["planner"].length) if "planner" in tests else 0,
        "planner": tests["planner"].extra.get("description") if "planner" in tests else None,
        "exact_lower_length": (
            float(np.mean(tests["exact"].extra["lower_length"])) if "exact" in tests else None
        ),
        "exact_share": tests["exact"].extra["exact_share"] if "exact" in tests else None,
        "exact_refused": exact_note,
        "test_seed": args.test_seed,
        "fallback_share": learned.fallbacks / max(learned.decisions, 1),
        "load1": os.getloadavg()[0],
        "measured_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
        "policies": rows,
        "lookahead_variants": variants,
    }
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(json.dumps(out) + "\n")
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
