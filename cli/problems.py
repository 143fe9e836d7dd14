"""``gpp problems`` and ``gpp policy-test``: the registered problems, their parameters, and
baseline policies (greedy, exact optimum, random) on seeded episodes."""

from __future__ import annotations

import argparse
import json

from gpp.config import DEFAULT_PROBLEM, PRESETS, add_problem_args, make_problem_from_args
from gpp.params import ParamError, field_help

# The commands a problem preset of gpp.config applies to.
PRESET_USERS = "train, learner, up"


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
    if args.episodes < 1:
        raise ParamError(f"parameter 'episodes' = {args.episodes} is out of range: must be >= 1")
    if args.timeout is not None and args.timeout < 1:
        raise ParamError(f"parameter 'timeout' = {args.timeout} is out of range: must be >= 1")
    start = ev.start_states(problem, args.episodes, args.seed)
    tests = []
    for name in args.policies.split(","):
        name = name.strip()
        if name == "optimal":
            tests.append(ev.optimal_test(problem, start, args.timeout))
        elif name == "greedy":
            tests.append(
                ev.run_policy(
                    problem,
                    ev.greedy_policy,
                    start,
                    name="greedy",
                    seed=args.seed,
                    timeout=args.timeout,
                )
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
                f"parameter 'policies' has unknown policy '{name}': must be greedy, optimal "
                "or random"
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
        print(ev.format_table(rows))
    return 0


def register(sub) -> None:
    p = sub.add_parser("problems", help="list problems, or one problem's parameters")
    p.add_argument("name", nargs="?")
    p.set_defaults(func=cmd_problems)

    p = sub.add_parser("policy-test", help="test baseline policies on seeded episodes")
    add_problem_args(p, DEFAULT_PROBLEM)
    p.add_argument(
        "--policies",
        default="greedy,optimal",
        help="comma-separated: greedy, optimal, random (default %(default)s)",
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
    p.set_defaults(func=cmd_policy_test)
