"""``gpp up``: run a whole fleet (learner with embedded router + N actors) on this machine."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gpp.params import ParamError


def _add_args(p: argparse.ArgumentParser) -> None:
    from gpp.config import add_test_args, add_train_args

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
    p.add_argument(
        "--viewer",
        choices=("none", "spawn", "web"),
        default="none",
        help="Rerun viewer besides the .rrd file: spawn a local one or serve the web viewer",
    )
    p.add_argument("--rrd", default=None, help="Rerun recording (default <checkpoint-dir>/run.rrd)")
    p.add_argument("--no-record", action="store_true", help="do not record to Rerun")
    p.add_argument("--web-port", type=int, default=9090, help="web viewer port (--viewer web)")
    p.add_argument("--grpc-port", type=int, default=9876, help="viewer gRPC port on 127.0.0.1")
    p.add_argument(
        "--insecure",
        action="store_true",
        help="no credentials and no access control (anyone who reaches the port can "
        "control the run; by default each run gets fresh passwords and a least-privilege ACL)",
    )
    add_train_args(p)
    add_test_args(p)


def _learning_argv(args: argparse.Namespace) -> list[str]:
    """The learning flags given to `gpp up`, as argv for `gpp learner`."""
    from gpp.config import learning_argv

    out = learning_argv(args)
    out += ["--test-episodes", str(args.test_episodes), "--test-seed", str(args.test_seed)]
    return out


def cmd_up(args: argparse.Namespace) -> int:
    from fleet.launcher import Child, Progress, supervise
    from fleet_wire.protocol import check_run
    from fleet_wire.signals import StopFlag
    from gpp.config import check_problem, train_config

    stop = StopFlag()
    check_run(args.run)
    if not 1 <= args.actors <= 256:  # with 0 nothing learns (and it used to overwrite the run)
        raise ParamError(f"parameter 'actors' = {args.actors} is out of range: must be in [1, 256]")
    if not 1 <= args.port <= 65535:
        raise ParamError(f"parameter 'port' = {args.port} is out of range: must be in [1, 65535]")
    # Reject bad learning flags and problem parameters here, in one line, before any process.
    check_problem(train_config(args))
    endpoint = f"tcp/127.0.0.1:{args.port}"
    base = [sys.executable, "-m", "cli"]
    folder = Path(args.checkpoint_dir or f"runs/{args.run}")
    cred = {}  # role -> ["--credentials", path]; paths only, never a password in argv
    from fleet_wire.access import ROLES, generate, remove

    # Passwords live as long as the run: a file left behind would only lock tools out of
    # the next --insecure fleet (they pick the run's file up by themselves).
    remove(folder)
    if not args.insecure:
        access = generate(folder, args.run)
        cred = {r: ["--credentials", str(access / f"{r}.json")] for r in ROLES}
    largv = [*base, "learner", "--run", args.run, "--listen", endpoint, "--quiet"]
    largv += cred.get("learner", [])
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
            [*base, "actor", "--run", args.run, "--id", str(i), "--connect", endpoint]
            + cred.get("actor", []),
        )
        for i in range(args.actors)
    ]
    recorder, rrd = None, None
    if not args.no_record:
        rrd = args.rrd or str(Path(args.checkpoint_dir or f"runs/{args.run}") / "run.rrd")
        rargv = [*base, "record", "--run", args.run, "--connect", endpoint, "--rrd", rrd]
        rargv += cred.get("observer", ["--credentials", "none"])
        rargv += ["--quiet", "--web-port", str(args.web_port), "--grpc-port", str(args.grpc_port)]
        rargv += {"spawn": ["--spawn"], "web": ["--serve-web"]}.get(args.viewer, [])
        recorder = Child("recorder", rargv)
    print(f"gpp up: run '{args.run}' with {args.actors} actors on {endpoint}", flush=True)
    observer = None
    if cred:
        from fleet_wire.access import load

        observer = load(cred["observer"][1])
        console = ["gpp", "console", "[ACTION]", "--run", args.run, "--connect", endpoint]
        if folder != Path("runs") / args.run:  # elsewhere the console finds it by itself
            console += cred["console"]
        print(
            f"gpp up: access control on; credentials in {folder / 'access'} (0600); "
            f"operator console: {' '.join(console)}",
            flush=True,
        )
    else:
        print("gpp up: --insecure: no authentication, anyone on this host can control the run")
    progress = None
    if not args.no_progress:
        progress = Progress(args.run, endpoint, credentials=observer)
    try:
        code = supervise(
            learner,
            actors,
            progress,
            stop=stop,
            stop_timeout_s=args.stop_timeout,
            recorder=recorder,
        )
    finally:
        remove(folder)
    if rrd is not None:
        how = f"rerun {rrd}"
        if args.viewer == "web":
            from operator_console import web_url

            how += f"  (live: {web_url(args.web_port, args.grpc_port)})"
        print(f"gpp up: Rerun recording saved; open it with: {how}", flush=True)
    return code


def register(sub) -> None:
    p = sub.add_parser("up", help="run a learner and N actors on this machine, supervised")
    _add_args(p)
    p.set_defaults(func=cmd_up)
