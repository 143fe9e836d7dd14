"""The ``gpp`` command line: one entry point, one subcommand per job.

Errors in what the user typed (an unknown problem, a parameter out of its Table 4.4
range, an inconsistent combination) are printed as one line naming the parameter and
what is allowed, with exit code 2 and no traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence

from gpp.params import ParamError, field_help, parse_assignments

# Subcommands living in other modules register themselves through these hooks so that
# the core CLI does not import transport or UI code it does not need.
EXTENSIONS: list[str] = [
    "gpp.cli_train",
    "gpp.cli_experiment",
    "actors.cli",
    "learner_service.cli",
    "fleet.cli",
    "operator_console.cli",
    "operator_console.cli_record",
    "operator_console.cli_run",
    "deploy.cli",
]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, as for parameter errors
        self.exit(2, f"gpp: error: {message}\n")


def add_problem_args(parser: argparse.ArgumentParser, default: str = "vrp") -> None:
    parser.add_argument(
        "problem", nargs="?", default=default, help="problem name (see `gpp problems`)"
    )
    parser.add_argument(
        "overrides",
        nargs="*",
        metavar="name=value",
        help="problem parameters, e.g. n=2 m=3 c=3 (see `gpp problems NAME`)",
    )


def make_problem(args: argparse.Namespace):
    from gpp.problems import make

    return make(args.problem, **parse_assignments(args.overrides))


def cmd_problems(args: argparse.Namespace) -> int:
    from gpp.problems import make, names, params_class

    if args.name is None:
        for name in names():
            p = make(name)
            d = p.describe()
            print(
                f"{name:6s} states={d['states']:<8} actions={d['actions']:<4} "
                f"{(params_class(name).__doc__ or '').strip().splitlines()[0]}"
            )
        return 0
    cls = params_class(args.name)
    print(f"{args.name}: {(cls.__doc__ or '').strip()}")
    for name, default, allowed, help_ in field_help(cls):
        print(f"  {name:15s} default {default!s:10s} {allowed:28s} {help_}")
    return 0


def cmd_policy_test(args: argparse.Namespace) -> int:
    from gpp import evaluation as ev

    problem = make_problem(args)
    planner = _planner_spec(args, problem)  # before any work: bad input is one line, exit 2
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
        print(ev.format_table(rows))
    return 0


def _planner_spec(args: argparse.Namespace, problem):
    """The planner baseline's settings if it was asked for (OR-Tools there, problem fits)."""
    if "planner" not in [n.strip() for n in args.policies.split(",")]:
        return None
    from gpp.baselines.planner import check_problem, parse_spec, require_ortools

    require_ortools()
    check_problem(problem)
    return parse_spec(args.planner)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="gpp", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("problems", help="list problems, or one problem's parameters")
    p.add_argument("name", nargs="?")
    p.set_defaults(func=cmd_problems)

    p = sub.add_parser("policy-test", help="test baseline policies on seeded episodes")
    add_problem_args(p)
    p.add_argument(
        "--policies",
        default="greedy,optimal",
        help="comma-separated: greedy, optimal, planner (OR-Tools, optional extra), random",
    )
    p.add_argument("--episodes", type=int, default=100, help="test episodes h")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timeout", type=int, default=None, help="primitive steps per episode")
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

    for module in EXTENSIONS:
        register = _load_register(module)
        if register is not None:
            register(sub)
    return parser


def _load_register(module: str) -> Callable | None:
    import importlib

    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and module.startswith(exc.name):
            return None  # that part of the system is not installed or not written yet
        raise
    return getattr(mod, "register", None)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ParamError as exc:
        print(f"gpp: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
