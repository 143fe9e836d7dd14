"""Taxi (Example 7): learned policies against greedy and OR-Tools re-planning at every event.

For one variant (loiter or noloiter) at the problem defaults (2 cabs x 3 fares, p_fail =
0.05, destinations hidden until pickup, continuous time unless --time stepped), trains
and policy-tests on the same seeded start states (test seed 12345, never used in
training):

- greedy: the project's heuristic (nearest cab-fare pair first on estimated cost);
- qlambda: the thesis's taxi learner (Section 5.7: Q(lambda), lambda 0.7, pi3 with
  epsilon [0.3, 0.8], eta 0.8, prioritized sweeping, simulated human reward w = 0.5,
  R_nloiter = -1; the settings of gpp/experiments/taxi_w_sweep_*.toml, its best w);
- rpi: the rollout-policy-iteration table of gpp/learning/rollout_pi.py on the joint view
  with action 0 standing for greedy's option (gpp/learning/greedy_first.py)
  (per abstract state, the mean advantage of each option over greedy measured by
  simulation; training rollouts see the realised destinations, as any simulated outcome
  does; the table itself sees only the abstract state);
- lookahead / rpi_lookahead: the rollout over {greedy} / {rpi, greedy} at decision time,
  on copies whose hidden destinations are re-drawn (gpp/learning/observed_lookahead.py,
  --samples draws averaged), scored by episode length; lookahead_distance: the same over
  greedy scored by cumulative distance;
- route: the route plan on expected destinations (gpp/learning/taxi_route.py);
  route_lookahead: the rollout over it on sampled destinations (--samples,
  --lookahead-crn, --lookahead-objective, --lookahead-distance-weight, --lookahead-protect);
  rpi_route / rpi_route_lookahead: the table learned over the plan, alone and rolled out;
  route_rpi_lookahead: the same rollout with the plan as the first base (--lookahead-protect
  keeps the plan's option, not the table's);
- planner: OR-Tools pickup-and-delivery re-planned at every decision (every pickup, which
  reveals a destination, and every delivery), --planner-time s per plan, first
  --planner-episodes episodes.

Appends one JSON row to --out (default docs/results/taxi/results.jsonl) with every
policy's length and distance, gaps to greedy and the planner paired on the episodes both
ran, decision latency, and the load average.

    python scripts/taxi_compare.py --variant loiter [--policies greedy,qlambda,...]
    python scripts/taxi_compare.py --report docs/results/taxi/results.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gpp import evaluation as ev  # noqa: E402
from gpp.config import make_config  # noqa: E402
from gpp.keyed_noise import row_keys, set_keys  # noqa: E402
from gpp.learning.greedy_first import GreedyFirst  # noqa: E402
from gpp.learning.observed_lookahead import OBJECTIVES, ObservedLookahead  # noqa: E402
from gpp.learning.rollout_pi import learn_advantages  # noqa: E402
from gpp.learning.taxi_route import TaxiRouteBase, expected_trip  # noqa: E402
from gpp.problems import make  # noqa: E402
from gpp.train import train  # noqa: E402

POLICIES = (
    "greedy",
    "qlambda",
    "rpi",
    "lookahead",
    "rpi_lookahead",
    "lookahead_distance",
    "route",
    "route_clairvoyant",
    "rpi_route",
    "route_lookahead",
    "rpi_route_lookahead",
    "route_rpi_lookahead",
    "planner",
)


class ClairvoyantRoute(TaxiRouteBase):
    """The route plan told every waiting fare's true destination: not a policy a cab can
    run (C5), only a measure of what hiding the destinations costs the plan."""

    name = "route_clairvoyant"

    def costs(self, problem, state):
        agent_cost, task_cost, head, todo, allowed = super().costs(problem, state)
        pick, dest = state["task"], state["dest"]
        trip = problem._metric(dest - pick)  # (B, m)
        s = expected_trip(problem)
        waiting = todo[:, None, :]
        agent_cost = np.where(waiting, agent_cost - s + trip[:, None, :], agent_cost)
        after = problem._metric(dest[:, :, None, :] - pick[:, None, :, :])
        return agent_cost, after + trip[:, None, :], head, todo, allowed


def measure(args) -> int:
    world = {"variant": args.variant}
    if args.time:
        world["time"] = args.time
    problem = make("taxi", **world)
    start = ev.start_states(problem, args.test_episodes, args.test_seed)
    if args.common_noise:
        # Every policy meets the same action failures at the same (episode, time): paired
        # gaps measure the policies, not their draws. Lookaheads never read these keys.
        set_keys(start, row_keys(args.test_seed, 0xC0, rows=len(start)))
    wanted = args.policies.split(",")
    tests: dict[str, ev.PolicyTest] = {}
    info: dict[str, dict] = {}

    def run(name, policy, prob=problem, start=start):
        t = time.perf_counter()
        tests[name] = ev.run_policy(prob, policy, start, name=name, seed=args.test_seed)
        info.setdefault(name, {})["test_s"] = time.perf_counter() - t
        print(
            f"{name}: length {tests[name].length.mean():.4f} "
            f"distance {tests[name].distance.mean():.4f} ({info[name]['test_s']:.0f} s)",
            flush=True,
        )

    run("greedy", ev.greedy_policy)
    if "qlambda" in wanted:
        cfg = make_config(
            {
                "problem": "taxi",
                "overrides": {**world, "r_nloiter": -1.0},
                "learner": "q_lambda",
                "lambda_": 0.7,
                "policy": "pi3",
                "epsilon_min": 0.3,
                "epsilon_max": 0.8,
                "eta": 0.8,
                "sweeping": True,
                "shaping": "human_sim",
                "w": 0.5,
                "episodes": args.ql_episodes,
                "batch": 512,
                "seed": args.seed,
            }
        )
        t = time.perf_counter()
        # Trained with R_nloiter = -1 (see the experiment files), tested on the plain
        # problem: the penalty changes rewards only, not the simulation.
        res = train(cfg)
        info["qlambda"] = {"train_s": time.perf_counter() - t, "train_episodes": cfg.episodes}
        pol = ev.table_policy(res.snapshot.q)
        run("qlambda", pol)
        info["qlambda"]["fallback_share"] = pol.fallbacks / max(pol.decisions, 1)
    rpi = None

    # Action 0 of the wrapped problem is greedy's option, the reference rollout_pi scores
    # every action against.
    def learn(name, wrapper, episodes, **how):
        """A rollout-policy-iteration table on ``wrapper`` (its action 0 the reference)."""
        t = time.perf_counter()
        r = learn_advantages(
            wrapper, episodes=episodes, batch=256, seed=args.seed, table="sparse", **how
        )
        info[name] = {
            "train_s": time.perf_counter() - t,
            "train_episodes": r.episodes,
            "train_decisions": r.decisions,
            "stored_entries": r.learner.table.stored,
        }
        return r.learner.table

    def run_table(name, table, wrapper):
        pol = ev.table_policy(table.view())
        run(name, pol, wrapper)
        info[name]["fallback_share"] = pol.fallbacks / max(pol.decisions, 1)

    def route_lookahead(bases):
        return ObservedLookahead(
            bases,
            samples=args.samples,
            objective=args.lookahead_objective,
            crn=args.lookahead_crn,
            protect=args.lookahead_protect,
            distance_weight=args.lookahead_distance_weight,
        )

    joint = GreedyFirst(problem)
    if {"rpi", "rpi_lookahead"} & set(wanted):
        rpi = learn("rpi", joint, args.rpi_episodes)
        if "rpi" in wanted:
            run_table("rpi", rpi, joint)
    if "route" in wanted:
        run("route", TaxiRouteBase(weight=args.route_weight))
        for w in args.route_weights:
            # The sweep that chose the default weight, on validation seeds (taxi.md).
            run(f"route_w{w:g}", TaxiRouteBase(weight=w))
    if "route_clairvoyant" in wanted:
        run("route_clairvoyant", ClairvoyantRoute(weight=args.route_weight))
    if "rpi_route" in wanted:
        # Action 0 is the route plan's option: the table learns where deviating pays.
        on_route = GreedyFirst(problem, reference=TaxiRouteBase(weight=args.route_weight))
        table = learn(
            "rpi_route",
            on_route,
            args.rpi_route_episodes or args.rpi_episodes,
            observed=args.rpi_observed,
            objective=args.rpi_objective,
            samples=args.rpi_samples,
            crn=args.rpi_crn,
        )
        run_table("rpi_route", table, on_route)
        if "rpi_route_lookahead" in wanted:
            # The rollout over {table, plan}: with TEST_LOOKAHEAD's settings, the policy
            # test's learned_lookahead row of the preset (gpp/learning/greedy_first.py).
            bases = [ev.table_policy(table.view()), TaxiRouteBase(weight=args.route_weight)]
            run("rpi_route_lookahead", route_lookahead(bases), on_route)
        if "route_rpi_lookahead" in wanted:
            # The same bases with the plan first: --lookahead-protect keeps the plan's option.
            bases = [TaxiRouteBase(weight=args.route_weight), ev.table_policy(table.view())]
            run("route_rpi_lookahead", route_lookahead(bases), on_route)
    if "route_lookahead" in wanted:
        # Every joint option followed by the plan to the end, on sampled destinations.
        run("route_lookahead", route_lookahead([TaxiRouteBase(weight=args.route_weight)]))
    if "lookahead" in wanted:
        run("lookahead", ObservedLookahead([ev.greedy_policy], samples=args.samples))
    if "rpi_lookahead" in wanted and rpi is not None:
        bases = [ev.table_policy(rpi.view()), ev.greedy_policy]
        run("rpi_lookahead", ObservedLookahead(bases, samples=args.samples), joint)
    if "lookahead_distance" in wanted:
        run(
            "lookahead_distance",
            ObservedLookahead([ev.greedy_policy], samples=args.samples, objective="distance"),
        )
    if "planner" in wanted and args.planner_episodes > 0:
        from gpp.baselines.planner import PlannerSpec

        spec = PlannerSpec(time=args.planner_time, episodes=args.planner_episodes)
        t = time.perf_counter()
        tests["planner"] = ev.planner_test(problem, start, spec, seed=args.test_seed)
        info.setdefault("planner", {})["test_s"] = time.perf_counter() - t
        print(f"planner: length {tests['planner'].length.mean():.4f}", flush=True)

    rows = {}
    for name, tr in tests.items():
        ok = tr.completed
        row = {
            "episodes": len(tr.length),
            "timeouts": tr.timeouts,
            "length": float(tr.length[ok].mean()) if ok.any() else None,
            "distance": float(tr.distance[ok].mean()) if ok.any() else None,
            **info.get(name, {}),
        }
        for key in (
            "latency_ms_median",
            "latency_ms_p95",
            "latency_kind",
            "replans",
            "plan_ms_median",
            "plan_fallbacks",
            "description",
        ):
            if key in tr.extra:
                row[key] = tr.extra[key]
        for metric in ("length", "distance"):
            row[f"{metric}_vs_greedy"], row[f"{metric}_vs_greedy_se"] = ev.paired_gap(
                tr, tests["greedy"], metric
            )
            if "planner" in tests:
                row[f"{metric}_vs_planner"], row[f"{metric}_vs_planner_se"] = ev.paired_gap(
                    tr, tests["planner"], metric
                )
        rows[name] = row
    out = {
        "command": "python scripts/taxi_compare.py " + " ".join(sys.argv[1:]),
        "variant": args.variant,
        "params": {k: v for k, v in vars(problem.params).items() if not k.startswith("_")},
        "test_episodes": args.test_episodes,
        "test_seed": args.test_seed,
        "common_noise": args.common_noise,
        "samples": args.samples,
        "lookahead_objective": args.lookahead_objective,
        "lookahead_crn": args.lookahead_crn,
        "lookahead_protect": args.lookahead_protect,
        "lookahead_distance_weight": args.lookahead_distance_weight,
        "route_weight": args.route_weight,
        "rpi_route_training": {
            "episodes": args.rpi_route_episodes or args.rpi_episodes,
            "observed": args.rpi_observed,
            "objective": args.rpi_objective,
            "samples": args.rpi_samples,
            "crn": args.rpi_crn,
        },
        "load1": os.getloadavg()[0],
        "measured_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
        "policies": rows,
    }
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(json.dumps(out, default=str) + "\n")
    return 0


def _pct(x, se=None) -> str:
    if x is None:
        return "-"
    return f"{100 * x:+.1f}%" + (f" ± {100 * se:.1f}" if se is not None else "")


def report(path: str) -> int:
    for line in open(path):
        if not line.strip():
            continue
        r = json.loads(line)
        print(f"\n### {r['variant']} (load {r['load1']:.1f}, {r['measured_utc']} UTC)\n")
        print(f"`PYTHONPATH=. {r['command']}`\n")
        print(
            "| policy | episodes | length | distance | length vs greedy | distance vs greedy "
            "| length vs planner | distance vs planner | ms/decision (median / p95) | train s |"
        )
        print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        for name, p in r["policies"].items():
            lat = (
                f"{p['latency_ms_median']:.3g} / {p['latency_ms_p95']:.3g}"
                if "latency_ms_median" in p
                else "-"
            )
            tr = f"{p['train_s']:.0f}" if "train_s" in p else "-"
            print(
                f"| {name} | {p['episodes']} | {p['length']:.4f} | {p['distance']:.4f} | "
                f"{_pct(p['length_vs_greedy'], p['length_vs_greedy_se'])} | "
                f"{_pct(p['distance_vs_greedy'], p['distance_vs_greedy_se'])} | "
                f"{_pct(p.get('length_vs_planner'), p.get('length_vs_planner_se'))} | "
                f"{_pct(p.get('distance_vs_planner'), p.get('distance_vs_planner_se'))} | "
                f"{lat} | {tr} |"
            )
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--report", help="print markdown tables of a results file and exit")
    ap.add_argument("--variant", choices=("loiter", "noloiter"), default="loiter")
    ap.add_argument("--time", choices=("continuous", "stepped"), default=None)
    ap.add_argument("--policies", default=",".join(POLICIES))
    ap.add_argument("--seed", type=int, default=1, help="training seed")
    ap.add_argument("--ql-episodes", type=int, default=4000)
    ap.add_argument("--rpi-episodes", type=int, default=2000)
    ap.add_argument("--samples", type=int, default=4, help="lookahead draws per action")
    ap.add_argument("--rpi-route-episodes", type=int, default=None, help="default: --rpi-episodes")
    ap.add_argument(
        "--rpi-observed",
        action="store_true",
        help="rpi_route's training rollouts plan on sampled destinations, not the true ones",
    )
    ap.add_argument(
        "--rpi-objective", choices=OBJECTIVES, default="length", help="with --rpi-observed"
    )
    ap.add_argument("--rpi-samples", type=int, default=1, help="rpi_route's futures per action")
    ap.add_argument(
        "--rpi-crn", action="store_true", help="rpi_route's futures common to a decision's actions"
    )
    ap.add_argument(
        "--lookahead-objective",
        choices=OBJECTIVES,
        default="length",
        help="what route_lookahead and rpi_route_lookahead score a completion by",
    )
    ap.add_argument(
        "--lookahead-crn",
        action="store_true",
        help="route_lookahead's futures common to a decision's actions (keyed noise)",
    )
    ap.add_argument(
        "--lookahead-protect",
        type=float,
        default=0.0,
        help="route_lookahead keeps the plan's own option unless another is better by this "
        "many paired standard errors (lookahead.py: protect)",
    )
    ap.add_argument(
        "--lookahead-distance-weight",
        type=float,
        default=1.0,
        help="with --lookahead-objective sum: the weight of distance against length",
    )
    ap.add_argument("--test-episodes", type=int, default=500)
    ap.add_argument(
        "--common-noise",
        action="store_true",
        help="key the test episodes' noise by episode and time, the same for every policy",
    )
    ap.add_argument("--test-seed", type=int, default=12345)
    ap.add_argument(
        "--route-weight",
        type=float,
        default=1.2,
        help="route plan's weight of total cost against makespan (taxi_route.py)",
    )
    ap.add_argument(
        "--route-weights",
        type=lambda v: [float(x) for x in v.split(",") if x],
        default=[],
        help="also run the route plan with each of these weights (comma-separated)",
    )
    ap.add_argument("--planner-episodes", type=int, default=100)
    ap.add_argument("--planner-time", type=float, default=0.2)
    ap.add_argument("--out", default=str(ROOT / "docs/results/taxi/results.jsonl"))
    args = ap.parse_args()
    if args.report:
        return report(args.report)
    bad = [p for p in args.policies.split(",") if p not in POLICIES]
    if bad:
        ap.error(f"unknown policy {bad[0]!r}: choose from {', '.join(POLICIES)}")
    return measure(args)


if __name__ == "__main__":
    sys.exit(main())
