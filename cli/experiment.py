"""``gpp experiment``: run a bundled or user experiment file and write its results.

gpp experiment --list
gpp experiment line_search_lambda            # -> docs/results/line_search_lambda/
gpp experiment my.toml --scale 0.1 --out /tmp/results
"""

from __future__ import annotations

import argparse

from gpp.params import ParamError


def cmd_experiment(args: argparse.Namespace) -> int:
    from gpp import experiments

    if args.list:
        for name in experiments.names():
            exp = experiments.load(name)
            print(f"{name:24s} {len(exp.runs):2d} runs  {exp.title}")
        return 0
    if args.name is None:
        raise ParamError("parameter 'NAME' is missing: give an experiment name or path (--list)")
    experiments.run_experiment(args.name, out_dir=args.out, scale=args.scale)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``experiment`` subcommand to the ``gpp`` parser."""
    p = subparsers.add_parser(
        "experiment",
        help="run an experiment (line searches of Section 4.9, taxi sweep of 5.7)",
        description=__doc__.splitlines()[0],
    )
    p.add_argument("name", nargs="?", metavar="NAME|PATH", help="bundled name or TOML file")
    p.add_argument(
        "--scale",
        type=float,
        default=1.0,
        help="multiply every run's learning episodes (at least 1 each); default 1",
    )
    p.add_argument("--out", default="docs/results", help="results directory (default %(default)s)")
    p.add_argument("--list", action="store_true", help="list the bundled experiments")
    p.set_defaults(func=cmd_experiment)
