"""``gpp up``: run a whole fleet (learner with embedded router + N actors) on this machine."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from gpp import runs
from gpp.params import ParamError


def _add_args(p: argparse.ArgumentParser) -> None:
    from gpp.config import UP_DEFAULT_PROBLEM, add_test_args, add_train_args

    p.add_argument("--actors", type=int, default=2, help="actor processes (default 2)")
    p.add_argument(
        "--remote-actors",
        type=int,
        default=0,
        metavar="N",
        help="credentials for N more actor ids, started elsewhere (ids --actors .. "
        "--actors+N-1; runs/<run>/access/actor<id>.json): the router's ACL is fixed at its "
        "start, so an actor id it does not know then cannot publish",
    )
    p.add_argument(
        "--run",
        default=None,
        help="run name and folder runs/<run> (default: a new id, <date>-<time>-<4 hex>; "
        "with --resume, the latest run)",
    )
    p.add_argument("--port", type=int, default=7447, help="router port on 127.0.0.1")
    p.add_argument("--checkpoint-dir", default=None, help="learner checkpoints (runs/<run>)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run (--run, or the latest): learner from its checkpoint, "
        "recording in a new segment run.N.rrd beside run.rrd",
    )
    p.add_argument(
        "--checkpoint-s",
        type=float,
        default=10.0,
        help="seconds between learner checkpoints (default 10: what a learner crash can "
        "lose, and what the actors keep to re-send, is at most this much)",
    )
    p.add_argument(
        "--unacked-mb",
        type=float,
        default=None,
        help="per actor: sent batches kept until a checkpoint holds them (gpp actor's "
        "default 128 MB; the learner checkpoints early when one is half full)",
    )
    p.add_argument(
        "--max-inflight",
        type=int,
        default=None,
        metavar="N",
        help="per actor: batches sent and not yet applied before it waits for the learner "
        "(gpp actor's default 64; 0: no window, the puts block instead)",
    )
    p.add_argument(
        "--spool",
        action="store_true",
        help="actors also keep their unacknowledged batches on disk (<run folder>/spool, "
        "bounded by --unacked-mb), so an actor the launcher restarts re-sends what the "
        "killed one held (off by default: every batch is written once more)",
    )
    p.add_argument(
        "--spool-sync",
        action="store_true",
        help="with --spool: fsync each spooled batch before it is sent, so it survives a "
        "host crash too (gpp actor --spool-sync)",
    )
    p.add_argument(
        "--learner-restarts",
        type=int,
        default=5,
        help="restarts (with --resume) of a learner that keeps dying before the run fails "
        "(default 5; 0: a learner failure ends the run)",
    )
    p.add_argument(
        "--stall-s",
        type=float,
        default=5.0,
        help="an actor process that has not reported for this long is shown as stalled",
    )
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
    p.add_argument(
        "--record-mb",
        type=float,
        default=None,
        help="disk budget of the recording in MB, kept by rotation (gpp record --max-mb; "
        "default 64)",
    )
    p.add_argument("--web-port", type=int, default=9090, help="web viewer port (--viewer web)")
    p.add_argument("--grpc-port", type=int, default=9876, help="viewer gRPC port on 127.0.0.1")
    p.add_argument(
        "--insecure",
        action="store_true",
        help="no credentials and no access control (anyone who reaches the port can "
        "control the run; by default each run gets fresh passwords and a least-privilege ACL)",
    )
    from gpp.estimate import add_estimate_args

    add_estimate_args(p)
    add_train_args(p, default_problem=UP_DEFAULT_PROBLEM)
    add_test_args(p)


def _estimate(args: argparse.Namespace, config):
    """The run's up-front estimate (None: not estimated); refuses one over --max-hours in
    one line, with what dominates it and what to run instead."""
    from gpp.estimate import check_budget, check_hours

    if args.no_estimate or args.resume:  # a resumed run's problem is its checkpoint's
        check_hours(args.max_hours)
        return None
    return check_budget(
        config, actors=args.actors, test_episodes=args.test_episodes, max_hours=args.max_hours
    )


def _learning_argv(args: argparse.Namespace) -> list[str]:
    """The learning flags given to `gpp up`, as argv for `gpp learner`."""
    from gpp.config import learning_argv

    out = learning_argv(args)
    out += ["--test-episodes", str(args.test_episodes), "--test-seed", str(args.test_seed)]
    return out


def _run_folder(args: argparse.Namespace) -> tuple[Path, str | None]:
    """Name the run (a new unique id unless --run or --resume says which) and return its
    folder and recording path (None with --no-record)."""
    if args.run is None:
        if args.resume:
            args.run = runs.latest()
            if args.run is None:
                raise ParamError(
                    "--resume has no run to continue: there is no runs/latest; name one "
                    "with --run NAME (see gpp runs)"
                )
        else:
            args.run = runs.new_run_id()
    folder = Path(args.checkpoint_dir or runs.ROOT / args.run)
    if args.no_record:
        return folder, None
    rrd = Path(args.rrd) if args.rrd else folder / "run.rrd"
    return folder, str(runs.next_segment(rrd) if args.resume else rrd)


def _has_run(folder: Path) -> bool:
    return any((folder / m).exists() for m in ("checkpoint.npz", "run.rrd", "run.json"))


def cmd_up(args: argparse.Namespace) -> int:
    from fleet.launcher import Child, Progress, check_port_free, supervise
    from fleet_wire.protocol import check_run
    from fleet_wire.signals import StopFlag
    from gpp.config import check_problem, train_config
    from gpp.train import checkpoint_episodes

    stop = StopFlag()
    if args.resume:
        # A resumed run is the checkpoint's problem (the learner reads it from there).
        from gpp.config import DEFAULT_PROBLEM

        args._problem_default = DEFAULT_PROBLEM
    if not 1 <= args.actors <= 256:  # with 0 nothing learns (and it used to overwrite the run)
        raise ParamError(f"parameter 'actors' = {args.actors} is out of range: must be in [1, 256]")
    if not 0 <= args.remote_actors <= 256 - args.actors:  # the learner tracks 256 ids
        raise ParamError(
            f"parameter 'remote-actors' = {args.remote_actors} is out of range: must be in "
            f"[0, {256 - args.actors}] (at most 256 actors in all)"
        )
    if not args.checkpoint_s > 0 or not args.stall_s > 0:
        raise ParamError("parameters 'checkpoint-s' and 'stall-s' must be > 0")
    if args.spool_sync and not args.spool:
        raise ParamError("--spool-sync needs --spool (there is nothing to fsync without it)")
    if args.learner_restarts < 0:
        raise ParamError(
            f"parameter 'learner-restarts' = {args.learner_restarts} is out of range: must be >= 0"
        )
    if args.record_mb is not None and not 0 < args.record_mb < 1e7:  # NaN fails too
        raise ParamError(
            f"parameter 'record-mb' = {args.record_mb} is out of range: must be in (0, 1e7) MB"
        )
    for flag in ("port", "web_port", "grpc_port"):
        value = getattr(args, flag)
        if not 1 <= value <= 65535:
            name = flag.replace("_", "-")
            raise ParamError(f"parameter '{name}' = {value} is out of range: must be in [1, 65535]")
    # Reject bad learning flags and problem parameters here, in one line, before any process.
    config = train_config(args)
    check_problem(config)
    folder, rrd = _run_folder(args)
    check_run(args.run)
    # Everything that could collide with another fleet is checked before anything starts.
    lock = runs.RunLock(folder)
    holder = lock.holder()
    if holder is not None:
        port = runs.run_port(folder)
        where = f" --connect tcp/127.0.0.1:{port}" if port else ""
        raise ParamError(
            f"run '{args.run}' is running (pid {holder}, folder {folder}); choose another "
            f"--run, or stop it first (gpp console --run {args.run}{where} stop)"
        )
    if not args.resume and _has_run(folder):
        raise ParamError(
            f"run '{args.run}' already exists in {folder}; choose another --run, or add "
            "--resume to continue it"
        )
    if rrd is not None and not args.resume and Path(rrd).exists():
        raise ParamError(f"recording '{rrd}' already exists; choose another --rrd or remove it")
    check_port_free(args.port)
    if rrd is not None and args.viewer == "web":
        check_port_free(args.web_port, "web viewer port", "--web-port")
    if rrd is not None and args.viewer in ("web", "spawn"):
        check_port_free(args.grpc_port, "viewer gRPC port", "--grpc-port")
    # Last of the checks (it is the slowest, about a second at most): a run that cannot
    # finish is refused here, not found out after an hour of "ETA -".
    est = _estimate(args, config)
    lock.acquire("run folder")
    runs.write_run_json(
        folder,
        kind="up",
        run=args.run,
        problem=args.problem,
        port=args.port,
        actors=args.actors,
        **({"resumed": time.time()} if args.resume else {"started": time.time()}),
    )
    if args.checkpoint_dir is None:
        runs.set_latest(folder)
    endpoint = f"tcp/127.0.0.1:{args.port}"
    base = [sys.executable, "-m", "cli"]
    cred = {}  # user -> ["--credentials", path]; paths only, never a password in argv
    from fleet_wire.access import actor_user, generate, remove

    # Passwords live as long as the run: a file left behind would only lock tools out of
    # the next --insecure fleet (they pick the run's file up by themselves).
    remove(folder)
    if not args.insecure:
        # One identity per actor id: the ACL lets actor i publish on its own keys only.
        access = generate(folder, args.run, range(args.actors + args.remote_actors))
        cred = {p.stem: ["--credentials", str(p)] for p in access.glob("*.json")}
    largv = [*base, "learner", "--run", args.run, "--listen", endpoint, "--quiet"]
    largv += cred.get("learner", [])
    largv += ["--checkpoint-dir", str(folder), "--checkpoint-s", str(args.checkpoint_s)]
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
            + cred.get(actor_user(i), [])
            + ([] if args.unacked_mb is None else ["--unacked-mb", str(args.unacked_mb)])
            + ([] if args.max_inflight is None else ["--max-inflight", str(args.max_inflight)])
            + (["--spool", str(Path(folder) / "spool")] if args.spool else [])
            + (["--spool-sync"] if args.spool and args.spool_sync else []),
            ident=i,
        )
        for i in range(args.actors)
    ]
    recorder = None
    if rrd is not None:
        rargv = [*base, "record", "--run", args.run, "--connect", endpoint, "--rrd", rrd]
        rargv += cred.get("observer", ["--credentials", "none"])
        rargv += ["--quiet", "--web-port", str(args.web_port), "--grpc-port", str(args.grpc_port)]
        rargv += {"spawn": ["--spawn"], "web": ["--serve-web"]}.get(args.viewer, [])
        if args.record_mb is not None:
            rargv += ["--max-mb", str(args.record_mb)]
        done = checkpoint_episodes(Path(folder) / "checkpoint.npz") if args.resume else None
        if done:  # the new segment's episode timeline continues the earlier ones
            rargv += ["--episode-offset", str(done)]
        recorder = Child("recorder", rargv)
    guess = "" if est is None else f"; estimated {est.describe()}, probe {est.probe_s:.2f} s"
    print(
        f"gpp up: run '{args.run}' ({folder}) with {args.actors} actors on {endpoint}{guess}",
        flush=True,
    )
    observer = None
    if cred:
        from fleet_wire.access import load

        observer = load(cred["observer"][1])
        console = ["gpp", "console", "[ACTION]", "--run", args.run, "--connect", endpoint]
        if folder != runs.ROOT / args.run:  # elsewhere the console finds it by itself
            console += cred["console"]
        print(
            f"gpp up: access control on; credentials in {folder / 'access'} (0600); "
            f"operator console: {' '.join(console)}",
            flush=True,
        )
        if args.remote_actors:
            lo, hi = args.actors, args.actors + args.remote_actors - 1
            print(
                f"gpp up: remote actors: ids {lo}..{hi}, each with its own "
                f"{folder / 'access'}/actor<id>.json (gpp actor --id <id> --connect "
                "<this host> --credentials actor<id>.json)",
                flush=True,
            )
    else:
        print("gpp up: --insecure: no authentication, anyone on this host can control the run")
    viewer_note = None
    if rrd is not None and args.viewer == "web":
        from operator_console import web_url

        viewer_note = web_url(args.web_port, args.grpc_port)
    progress = None
    if not args.no_progress:
        progress = Progress(
            args.run, endpoint, credentials=observer, stall_s=args.stall_s,
            estimate=est and (est, config.episodes),
        )  # fmt: skip
    try:
        code = supervise(
            learner, actors, progress, stop=stop, stop_timeout_s=args.stop_timeout,
            recorder=recorder, learner_restarts=args.learner_restarts, viewer_note=viewer_note,
        )  # fmt: skip
    finally:
        remove(folder)
        ck = Path(folder) / "checkpoint.npz"
        runs.write_run_json(folder, ended=time.time(), episodes=checkpoint_episodes(ck))
        lock.release()
    if rrd is not None and not Path(rrd).exists():
        print("gpp up: no Rerun recording: the run ended before the recorder connected")
    elif rrd is not None:
        segments = sorted(Path(rrd).parent.glob("run*.rrd"))
        # A resumed run's segments share one recording id: opened together they are one run.
        how = f"rerun {rrd}" if len(segments) < 2 else f"rerun {Path(rrd).parent}/run*.rrd"
        print(f"gpp up: Rerun recording saved; open it with: {how}", flush=True)
    return code


def register(sub) -> None:
    p = sub.add_parser("up", help="run a learner and N actors on this machine, supervised")
    _add_args(p)
    p.set_defaults(func=cmd_up)
