"""Registers ``gpp run``: execute a checkpoint's policy live with adjustable autonomy."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    from fleet_wire.zsession import add_zenoh_args

    p = sub.add_parser(
        "run",
        help="execute a learned policy live; operator commands blended by autonomy w",
        description=(
            "Run a checkpoint's policy one decision at a time, paced in wall-clock time. "
            "Operator commands (agent i -> task j) come from --commands or Zenoh "
            "(gpp/<run>/control/command); w (--w, or gpp/<run>/control/autonomy) blends "
            "them with the learned values: 0 ignores them, 1 obeys them "
            "(docs/autonomy.md)."
        ),
    )
    p.add_argument("--checkpoint", required=True, metavar="PATH", help="a gpp train checkpoint")
    p.add_argument("--run", default="fleet", help="run name (one key chunk; default fleet)")
    p.add_argument(
        "--w",
        type=float,
        default=None,
        help="autonomy weight in [0, 1]; default: the run's learner's w, or 0.5 without one "
        "(given while a learner runs, it sets the learner's w)",
    )
    p.add_argument("--episodes", type=int, default=1, help="episodes to run (1)")
    p.add_argument("--seed", type=int, default=0, help="start states' seed (0)")
    p.add_argument(
        "--pace",
        type=float,
        default=0.02,
        metavar="SECONDS",
        help="wall seconds per primitive step (0.02; 0 runs flat out)",
    )
    p.add_argument("--timeout", type=int, default=None, help="primitive steps per episode")
    p.add_argument(
        "--commands",
        metavar="FILE",
        default=None,
        help="scripted commands, lines 'AT AGENT TASK|none [DECISIONS]' (AT: decision index)",
    )
    p.add_argument(
        "--feedback",
        type=float,
        default=1.0,
        metavar="VALUE",
        help="human reward sent per command for its (s, o) when a learner is up (0: none)",
    )
    p.add_argument("--json-log", metavar="PATH", default=None, help="write decisions as JSON")
    sink = p.add_mutually_exclusive_group()
    sink.add_argument("--rrd", metavar="PATH", default=None, help="save a Rerun recording")
    sink.add_argument("--spawn", action="store_true", help="spawn a local Rerun viewer")
    sink.add_argument("--serve-web", action="store_true", help="serve the Rerun web viewer")
    p.add_argument(
        "--offline", action="store_true", help="no Zenoh session: scripted commands only"
    )
    add_zenoh_args(p, role="run")
    p.set_defaults(func=_cmd_run)


def _cmd_run(args: argparse.Namespace) -> int:
    from fleet_wire.zsession import SessionError
    from operator_console.run_live import main

    try:
        return main(args)
    except SessionError as exc:
        import sys

        print(f"gpp: error: {exc}", file=sys.stderr)
        return 1
