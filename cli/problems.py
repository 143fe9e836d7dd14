"""``gpp problems`` and ``gpp policy-test``: the registered problems, their parameters, and
baseline policies (greedy, exact optimum, random) on seeded episodes."""

from __future__ import annotations

import argparse
import json
import sys

from gpp.config import DEFAULT_PROBLEM, PRESETS, add_problem_args, make_problem_from_args
from gpp.params import ParamError, field_help

# The commands a problem preset of gpp.config applies to.
PRESET_USERS = "train, learner, up"
DEFAULT_POLICIES = "greedy,optimal"


def cmd_problems(args: argparse.Namespace) -> int:
    from gpp.problems import make, names, params_class

    if args.name is None:
        for name in names():
            d = make(name).describe()
            print(
                f"{name:6s} states={d['states']:<8} actions={d['actions']:<4} "
                f"{(params_class(name).__doc__ or '').strip().splitlines()[0]}"
            )
        return 0
    cls = params_class(args.name)
    preset = PRESETS[args.name].problem if args.name in PRESETS else {}
    print(f"{args.name}: {(cls.__doc__ or '').strip()}")
    for name, default, allowed, help_ in field_help(cls):
        tuned = ""
        if name in preset and preset[name] != default:
            tuned = f" ({PRESET_USERS}: {preset[name]})"
        print(f"  {name:15s} default {default!s:10s} {allowed:28s} {help_}{tuned}")
    return 0


def cmd_policy_test(args: argparse.Namespace) -> int:
    from gpp import evaluation as ev

    problem = make_problem_from_args(args)
    planner = _planner_spec(args, problem)  # before any work: bad input is one line, exit 2
    if args.episodes < 1:
        raise ParamError(f"parameter 'episodes' = {args.episodes} is out of range: must be >= 1")
    if args.timeout is not None and args.timeout < 1:
        raise ParamError(f"parameter 'timeout' = {args.timeout} is out of range: must be >= 1")
    start = ev.start_states(problem, args.episodes, args.seed)
    tests = []
    asked = args.policies is not None
    for name in (args.policies or DEFAULT_POLICIES).split(","):
        name = name.strip()
        if name == "optimal":
            try:
                tests.append(ev.optimal_test(problem, start, args.timeout))
            except ParamError as exc:
                # By default the column is left out where the optimum is not defined
                # (maze with p_fail > 0, dynamic taxi), and said; asked for, it is an error.
                if asked:
                    raise
                print(f"(no exact optimum: {exc})", file=sys.stderr)  # keeps --json clean
        elif name == "greedy":
            tests.append(
                ev.run_policy(
                    ev.heuristic_problem(problem),  # not a reference policy at action 0
                    ev.greedy_policy,
                    start,
                    name="greedy",
                    seed=args.seed,
                    timeout=args.timeout,
                )
            )
        elif name == "planner":
            tests.append(
                ev.planner_test(problem, start, planner, seed=args.seed, timeout=args.timeout)
            )
        elif name == "random":
            tests.append(
                ev.run_policy(
                    problem,
                    ev.random_policy(args.seed),
                    start,
                    name="random",
                    seed=args.seed,
                    timeout=args.timeout,
                )
            )
        else:
            raise ParamError(
                f"parameter 'policies' has unknown policy '{name}': must be greedy, optimal, "
                "planner or random"
            )
    rows = ev.compare(tests, reject_outliers=args.reject_outliers)
    if args.json:
        print(
            json.dumps(
                {
                    "problem": problem.describe(),
                    "params": vars(problem.params),
                    "episodes": args.episodes,
                    "seed": args.seed,
                    "rows": rows,
                }
            )
        )
    else:
        d = problem.describe()
        print(
            f"policy test: {d['problem']} ({d['view']}, {d['states']} states, "
            f"{d['actions']} actions), {args.episodes} episodes, seed {args.seed}"
        )
        print(ev.format_table(rows, problem.length_unit))
    return 0


def _planner_spec(args: argparse.Namespace, problem):
    """The planner baseline's settings if it was asked for (OR-Tools there, problem fits)."""
    if "planner" not in [n.strip() for n in (args.policies or DEFAULT_POLICIES).split(",")]:
        return None
    from gpp.baselines.planner import check_problem, parse_spec, require_ortools

    require_ortools()
    check_problem(problem)
    return parse_spec(args.planner)


def register(sub) -> None:
    p = sub.add_parser("problems", help="list problems, or one problem's parameters")
    p.add_argument("name", nargs="?")
    p.set_defaults(func=cmd_problems)

    p = sub.add_parser("policy-test", help="test baseline policies on seeded episodes")
    add_problem_args(p, DEFAULT_PROBLEM)
    p.add_argument(
        "--policies",
        default=None,
        help="comma-separated: greedy, optimal, planner (OR-Tools, optional extra), random "
        f"(default {DEFAULT_POLICIES}; optimal only where the problem defines it)",
    )
    p.add_argument(
        "--episodes", type=int, default=100, help="test episodes h (default %(default)s)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the episodes (default %(default)s)")
    p.add_argument(
        "--timeout",
        type=int,
        default=None,
        help="primitive steps per episode (default: the problem's t_max)",
    )
    p.add_argument(
        "--reject-outliers",
        action="store_true",
        help="also report means after 2-sigma outlier rejection",
    )
    p.add_argument("--json", action="store_true")
    p.add_argument(
        "--planner",
        default="",
        metavar="name=value,...",
        help="settings of the planner baseline: time (s per plan, default 1), episodes "
        "(first N test episodes, 0 = all), search (gls|tabu), solutions (stop a plan after "
        "N solutions, 0 = time only), replan (auto|always|never)",
    )
    p.set_defaults(func=cmd_policy_test)
