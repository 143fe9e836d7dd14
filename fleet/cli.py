"""``gpp up``: run a whole fleet (learner with embedded router + N actors) on this machine."""

from __future__ import annotations

import argparse
import sys

from gpp.params import ParamError


def _add_args(p: argparse.ArgumentParser) -> None:
    from gpp.cli_train import _add_train_args

    p.add_argument("--actors", type=int, default=2, help="actor processes (default 2)")
    p.add_argument("--run", default="fleet", help="run name (default fleet)")
    p.add_argument("--port", type=int, default=7447, help="router port on 127.0.0.1")
    p.add_argument("--checkpoint-dir", default=None, help="learner checkpoints (runs/<run>)")
    p.add_argument("--resume", action="store_true", help="learner resumes from its checkpoint")
    p.add_argument("--snapshot-every", type=int, default=None, help="updates between snapshots")
    p.add_argument("--snapshot-ms", type=float, default=None, help="ms between snapshots")
    p.add_argument("--summary", default=None, help="learner writes a JSON summary here")
    p.add_argument("--no-progress", action="store_true", help="no progress lines")
    p.add_argument("--stop-timeout", type=float, default=10.0, help="s before SIGKILL on stop")
    _add_train_args(p)


def _learning_argv(args: argparse.Namespace) -> list[str]:
    """The learning flags given to `gpp up`, as argv for `gpp learner`."""
    from gpp.cli_train import _config_fields

    out: list[str] = []
    if args.problem is not None:
        out.append(args.problem)
    out += list(args.overrides or [])
    if args.config:
        out += ["--config", args.config]
    for f in _config_fields():
        v = getattr(args, f"cfg_{f.name}")
        if v is not None:
            out += ["--" + f.name.rstrip("_").replace("_", "-"), str(v)]
    out += ["--test-episodes", str(args.test_episodes), "--test-seed", str(args.test_seed)]
    return out


def cmd_up(args: argparse.Namespace) -> int:
    from fleet.launcher import Child, Progress, supervise
    from fleet_wire.protocol import check_run
    from fleet_wire.signals import StopFlag
    from gpp.cli_train import _train_config

    stop = StopFlag()
    check_run(args.run)
    if not 0 <= args.actors <= 256:
        raise ParamError(f"parameter 'actors' = {args.actors} is out of range: must be in [0, 256]")
    if not 1 <= args.port <= 65535:
        raise ParamError(f"parameter 'port' = {args.port} is out of range: must be in [1, 65535]")
    _train_config(args)  # reject bad learning flags here, in one line, before any process
    endpoint = f"tcp/127.0.0.1:{args.port}"
    base = [sys.executable, "-m", "gpp.cli"]
    largv = [*base, "learner", "--run", args.run, "--listen", endpoint, "--quiet"]
    if args.checkpoint_dir:
        largv += ["--checkpoint-dir", args.checkpoint_dir]
    if args.resume:
        largv.append("--resume")
    if args.snapshot_every is not None:
        largv += ["--snapshot-every", str(args.snapshot_every)]
    if args.snapshot_ms is not None:
        largv += ["--snapshot-ms", str(args.snapshot_ms)]
    if args.summary:
        largv += ["--summary", args.summary]
    largv += _learning_argv(args)
    learner = Child("learner", largv)
    actors = [
        Child(
            f"actor {i}",
            [*base, "actor", "--run", args.run, "--id", str(i), "--connect", endpoint],
        )
        for i in range(args.actors)
    ]
    print(f"gpp up: run '{args.run}' with {args.actors} actors on {endpoint}", flush=True)
    progress = None if args.no_progress else Progress(args.run, endpoint)
    return supervise(learner, actors, progress, stop=stop, stop_timeout_s=args.stop_timeout)


def register(sub) -> None:
    p = sub.add_parser("up", help="run a learner and N actors on this machine, supervised")
    _add_args(p)
    p.set_defaults(func=cmd_up)
