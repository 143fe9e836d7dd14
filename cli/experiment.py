"""``gpp experiment``: run a bundled or user experiment file and write its results.

gpp experiment --list
gpp experiment line_search_lambda                    # -> runs/<id>/line_search_lambda/
gpp experiment line_search_lambda --out docs/results # regenerate the committed results
gpp experiment my.toml --scale 0.1 --out /tmp/results
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from gpp.params import ParamError


def _have_matplotlib() -> bool:
    try:  # imported, not just found: a broken install fails here too, not after training
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def cmd_experiment(args: argparse.Namespace) -> int:
    from gpp import experiments, runs

    if args.list:
        for name in experiments.names():
            exp = experiments.load(name)
            print(f"{name:24s} {len(exp.runs):2d} runs  {exp.title}")
        return 0
    if args.name is None:
        raise ParamError("parameter 'NAME' is missing: give an experiment name or path (--list)")
    experiments.load(args.name)  # an unknown name or a bad file: one line, before anything
    # Said before minutes of training, not after them (the figures come last).
    if not args.no_plots and not _have_matplotlib():
        raise ParamError(
            "gpp experiment draws its figures with matplotlib, which is not installed: "
            "pip install 'gpp-fleet[plots]', or add --no-plots for the tables only"
        )
    lock = None
    if args.out is None:  # a run folder of its own: committed results are never overwritten
        out = runs.ROOT / runs.new_run_id()
        lock = runs.RunLock(out).acquire("run folder")
        runs.write_run_json(out, kind="experiment", experiment=args.name, started=time.time())
        runs.set_latest(out)
    else:
        out = Path(args.out)
    try:
        plots = not args.no_plots
        experiments.run_experiment(args.name, out_dir=out, scale=args.scale, plots=plots)
        if lock is not None:
            runs.write_run_json(out, ended=time.time())
    finally:
        if lock is not None:
            lock.release()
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
    p.add_argument(
        "--out",
        default=None,
        help="results directory (default a new run folder runs/<id>; docs/results "
        "regenerates the committed results)",
    )
    p.add_argument("--no-plots", action="store_true", help="tables only (no matplotlib needed)")
    p.add_argument("--list", action="store_true", help="list the bundled experiments")
    p.set_defaults(func=cmd_experiment)
