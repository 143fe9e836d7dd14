"""``gpp learner``: the central learner service of one run."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

from gpp import runs
from gpp.params import ParamError, check_value


def learner_zenoh_config(args: argparse.Namespace):
    """The learner's session config, with Zenoh's shared-memory transport off unless an
    explicit --zenoh-config says otherwise.

    Zenoh 1.10 enables it by default: every session that sends a message over 3 KB makes
    a 16 MiB pool, and the learner (the fleet's router) maps each peer's pool and kept the
    pools of SIGKILLed actors mapped: 3 minutes into a soak (bench/soak.py) its RSS held
    six 16 MiB pools (106 MB of 285 MB; live pools: its own and two actors'), one more per
    actor restart, while its Python heap stayed at 17 MB. Clients connect to the learner
    only, so without shared memory here no link of the fleet uses it."""
    from fleet_wire.zsession import zenoh_config

    conf = zenoh_config(args, role="learner")
    if not args.zenoh_config:
        conf.insert_json5("transport/shared_memory/enabled", "false")
    return conf


def _add_args(p: argparse.ArgumentParser) -> None:
    from fleet_wire.zsession import add_zenoh_args
    from gpp.config import add_test_args, add_train_args
    from gpp.evaluation import STOP_TEST_S
    from learner_service.checkpoints import SLOW_S, STOP_S

    p.add_argument(
        "--run",
        default=None,
        help="run name and folder runs/<run> (default: a new id, <date>-<time>-<4 hex>; "
        "with --resume, the latest run)",
    )
    p.add_argument("--checkpoint-dir", default=None, help="checkpoint directory (runs/<run>)")
    p.add_argument("--no-checkpoint", action="store_true", help="write no checkpoints")
    p.add_argument("--checkpoint-s", type=float, default=30.0, help="seconds between checkpoints")
    p.add_argument(
        "--checkpoint-slow-s",
        type=float,
        default=SLOW_S,
        help="a checkpoint write running longer than this is reported and counted (slow); "
        "learning goes on meanwhile",
    )
    p.add_argument(
        "--checkpoint-stop-s",
        type=float,
        default=STOP_S,
        help="at the end, wait at most this long for the final checkpoint (a periodic "
        "write under way included); a write still running then is abandoned and the "
        "previous checkpoint stays intact",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue from the run's checkpoint (--run, or the latest run)",
    )
    p.add_argument("--snapshot-every", type=int, default=4, help="updates between snapshots")
    p.add_argument("--snapshot-ms", type=float, default=50.0, help="ms between snapshots")
    p.add_argument("--stats-ms", type=float, default=500.0, help="ms between stats messages")
    p.add_argument(
        "--test-every-s",
        type=float,
        default=5.0,
        help="seconds between the periodic policy tests (at least 9 times the last test's "
        "own time, so that tests take at most a tenth of the loop)",
    )
    p.add_argument(
        "--snapshot-budget-mib",
        type=float,
        default=64.0,
        help="report snapshot messages larger than this (MiB; 0: never)",
    )
    p.add_argument("--summary", default=None, help="write a JSON summary here at the end")
    p.add_argument("--bind-retry-s", type=float, default=0.0, help="retry opening this long")
    p.add_argument(
        "--human-bound",
        type=float,
        default=10.0,
        help="largest |value| of operator feedback the learner accepts",
    )
    p.add_argument(
        "--alpha-h",
        type=float,
        default=1.0,
        help="step size of operator feedback: Q += alpha_h * w * value * decay^i",
    )
    p.add_argument(
        "--operator-rate",
        type=float,
        default=10.0,
        help="operator messages per second each console may send (0: no limit); more "
        "are refused as rate_limited",
    )
    p.add_argument("--operator-burst", type=float, default=20.0, help="... in bursts of this many")
    p.add_argument(
        "--autonomy",
        type=float,
        default=None,
        help="initial autonomy weight w in [0, 1] (default: the run config's w; with "
        "--resume, the w in effect when the checkpoint was written)",
    )
    p.add_argument(
        "--stop-test-s",
        type=float,
        default=STOP_TEST_S,
        help="after a stop request (SIGTERM, control/stop), the final policy test ends at "
        "most this many seconds after the learner saw it (after the final checkpoint), "
        "reported cut short if unfinished; a normal end runs it in full",
    )
    p.add_argument("--out", default=None, help="same as --checkpoint-dir")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_zenoh_args(p, role="learner")
    add_train_args(p)
    add_test_args(p)


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise ParamError(f"parameter '{name}' = {value} is out of range: must be > 0")


def _resume_config(args, config, saved):
    """The checkpoint's config, with --episodes as the only flag allowed to change it."""
    from gpp.config import given_learning_flags

    given = set(given_learning_flags(args))
    for name in sorted(given - {"episodes"}):
        if getattr(config, name) != getattr(saved, name):
            raise ParamError(
                f"parameter '{name}' = {getattr(config, name)!r} differs from the checkpoint's "
                f"{getattr(saved, name)!r}; only --episodes may change on --resume"
            )
    if "episodes" in given:
        return dataclasses.replace(saved, episodes=config.episodes)
    return saved


def _name_run(args: argparse.Namespace) -> None:
    """A new unique run id unless --run (or --resume: the latest run) says which; a fixed
    default would let two learners share one folder and overwrite each other's checkpoint."""
    if args.run is not None:
        return
    if args.resume and not (args.checkpoint_dir or args.out):
        args.run = runs.latest()
        if args.run is None:
            raise ParamError(
                "--resume has no run to continue: there is no runs/latest; name one with "
                "--run NAME (see gpp runs)"
            )
    else:
        args.run = runs.new_run_id()


def _launched_into(folder: Path) -> bool:
    """True when `gpp up` started this learner: it holds the folder itself (its pid is in
    the lock file), which is this run, not a collision."""
    return runs.RunLock(folder).holder() == os.getppid()


def _check_folder(folder: Path | None) -> None:
    """Refuse, before reading or writing anything, a folder another run holds."""
    if folder is None or _launched_into(folder):
        return
    holder = runs.RunLock(folder).holder()
    if holder is not None:
        raise ParamError(
            f"run folder '{folder}' is in use by another run (pid {holder}); choose another "
            "--run, or stop that one first"
        )


def _lock_folder(args: argparse.Namespace, folder: Path | None, problem: str):
    """Hold the run folder for the learner's lifetime, as `gpp up` does (the kernel drops
    the lock if the process dies), describe it in run.json and point runs/latest at it."""
    if folder is None or _launched_into(folder):
        return None
    try:
        lock = runs.RunLock(folder).acquire("run folder")
    except OSError as exc:  # read-only: learning goes on, checkpoints report each failure
        print(
            f"learner: run folder '{folder}' cannot hold its lock ({exc.strerror}); "
            "running without it",
            file=sys.stderr,
            flush=True,
        )
        return None
    from fleet_wire.zsession import DEFAULT_ENDPOINT

    port = None
    listen = args.listen or ([] if args.connect else [DEFAULT_ENDPOINT])
    if len(listen) == 1 and listen[0].startswith("tcp/127.0.0.1:"):
        port = int(listen[0].rsplit(":", 1)[1])  # lets `gpp console` find the run
    try:
        runs.write_run_json(
            folder,
            kind="learner",
            run=args.run,
            problem=problem,
            **({"port": port} if port else {}),
            **({"resumed": time.time()} if args.resume else {"started": time.time()}),
        )
        runs.set_latest(folder)  # a no-op for a folder outside runs/
    except OSError as exc:  # a full disk: the checkpoint writer reports it too
        print(f"learner: run.json not written ({exc.strerror})", file=sys.stderr, flush=True)
    return lock


def _final_test(stop, args, problem, learner, ckdir: Path | None, stopped_at: float | None):
    """The end's policy test, bounded after a stop (``gpp.evaluation.final_report``): it
    gets what is left of ``--stop-test-s`` once the final checkpoint is written, so that a
    slow checkpoint on a loaded machine does not push the exit past the launcher's 10 s."""
    from gpp.evaluation import final_report
    from learner_service.checkpoints import checkpoint_path

    rows, cut = final_report(
        problem,
        learner.table.view(),
        args.test_episodes,
        args.test_seed,
        lambda: bool(stop),
        args.stop_test_s - (0.0 if stopped_at is None else time.monotonic() - stopped_at),
        counts=getattr(learner, "counts", None),
    )
    if rows is None:
        again = f"; gpp test {checkpoint_path(ckdir)} runs it" if ckdir else ""
        print(f"learner: {cut} ({stop.reason or 'stopped'}){again}", flush=True)
    return rows


def cmd_learner(args: argparse.Namespace) -> int:
    from fleet_wire.protocol import check_run
    from fleet_wire.signals import StopFlag
    from fleet_wire.zsession import SessionError, describe, open_session
    from gpp.config import train_config
    from gpp.evaluation import format_table
    from gpp.train import build_learner, make_problem
    from learner_service import checkpoints
    from learner_service.service import LearnerService, LearnerSettings

    stop = StopFlag()
    _name_run(args)
    check_run(args.run)
    for name in ("snapshot_every", "snapshot_ms", "stats_ms", "checkpoint_s", "test_every_s"):
        _positive(name, getattr(args, name))
    for name in ("checkpoint_slow_s", "checkpoint_stop_s"):
        _positive(name, getattr(args, name))
    config = train_config(args)
    if config.sweeping:
        raise ParamError(
            "parameter 'sweeping' = True is not available in the distributed learner: "
            "prioritized sweeping needs the learner's table inside the actor (use gpp train)"
        )
    ckdir = None
    if not args.no_checkpoint:
        ckdir = Path(args.checkpoint_dir or args.out or runs.ROOT / args.run)
    _check_folder(ckdir)  # before anything is read there
    problem = make_problem(config.problem, config.overrides)
    state, lengths, returns = None, None, None
    learner = None
    if args.resume and ckdir is not None and checkpoints.checkpoint_path(ckdir).is_file():
        path = checkpoints.checkpoint_path(ckdir)
        result, state = checkpoints.load(path, problem)  # CheckpointError: one line
        config = _resume_config(args, config, result.config)
        problem = make_problem(config.problem, config.overrides)
        learner, lengths, returns = result.learner, result.lengths, result.returns
        done = (state or {}).get("history", {}).get("episodes", len(lengths))  # ring: recent
        print(
            f"learner: resuming {path} at version {learner.version:,}, {done:,} episodes done",
            flush=True,
        )
    elif args.resume:
        print(f"learner: no checkpoint in {ckdir}; starting fresh", flush=True)
    if learner is None:
        learner = build_learner(config, problem, problem.n_states, problem.n_actions)
    # The operator bounds are range-checked like every other parameter (gpp.params).
    for name, value, meta in (
        ("human_bound", args.human_bound, {"lo": 0.0, "hi": 1e6, "lo_open": True}),
        ("alpha_h", args.alpha_h, {"lo": 0.0, "hi": 1e3, "lo_open": True}),
        ("autonomy", args.autonomy, {"lo": 0.0, "hi": 1.0}),
        ("operator_rate", args.operator_rate, {"lo": 0.0, "hi": 1e6}),
        ("operator_burst", args.operator_burst, {"lo": 1.0, "hi": 1e6}),
    ):
        if value is not None:
            check_value(name, value, meta)
    settings = LearnerSettings(
        run=args.run,
        human_bound=args.human_bound,
        alpha_h=args.alpha_h,
        operator_rate=args.operator_rate,
        operator_burst=args.operator_burst,
        autonomy=args.autonomy,
        snapshot_every=args.snapshot_every,
        snapshot_ms=args.snapshot_ms,
        snapshot_budget_mib=args.snapshot_budget_mib,
        stats_ms=args.stats_ms,
        checkpoint_dir=ckdir,
        checkpoint_s=args.checkpoint_s,
        checkpoint_slow_s=args.checkpoint_slow_s,
        checkpoint_stop_s=args.checkpoint_stop_s,
        test_episodes=args.test_episodes,
        test_seed=args.test_seed,
        test_every_s=args.test_every_s,
        quiet=args.quiet,
    )
    lock = _lock_folder(args, ckdir, config.problem)
    try:
        session = open_session(
            learner_zenoh_config(args),
            f"learner cannot open its Zenoh session ({describe(args)})",
            retry_s=args.bind_retry_s,
            should_stop=lambda: bool(stop),
        )
    except SessionError as exc:
        print(f"gpp: error: {exc}", file=sys.stderr)
        if lock is not None:
            runs.write_run_json(ckdir, ended=time.time())
        return 1
    d = problem.describe()
    print(
        f"learner: run '{args.run}', {config.learner} on {d['problem']} ({d['view']}, "
        f"{d['states']:,} states, {d['actions']} actions), {config.episodes:,} episodes; "
        f"zenoh {describe(args)}" + (f"; folder {ckdir}" if ckdir is not None else ""),
        flush=True,
    )
    summary, service = None, None
    try:
        service = LearnerService(
            config,
            problem,
            learner,
            settings,
            session,
            service_state=state,
            lengths=lengths,
            returns=returns,
            stop=stop,
        )
        summary = service.run()
    finally:
        session.close()
        ck = None if service is None else service.checkpoints
        if ck is not None:
            ck.close()
        if ck is not None and ck.stuck:
            # Its disk did not finish a write in the bound: even a rename there can hang.
            print(f"learner: {ckdir}/run.json not updated (the disk is stuck)", flush=True)
        elif lock is not None:
            done = {"episodes": summary["episodes"]} if summary else {}
            runs.write_run_json(ckdir, ended=time.time(), **done)
        if lock is not None:
            lock.release()
    print(
        f"learner: {summary['reason']}: version {summary['version']:,}, "
        f"{summary['episodes']:,} episodes, {summary['transitions']:,} transitions "
        f"({summary['transitions_per_s']:,.0f}/s), rejected {sum(summary['rejected'].values())}, "
        f"duplicates {summary['duplicates']}, gaps {summary['gaps']}",
        flush=True,
    )
    if ckdir is not None:
        last = summary.get("last_checkpoint")
        print(
            f"learner: checkpoint {last}"
            if last
            else f"learner: the last checkpoint to {ckdir} was not written (see above)",
            flush=True,
        )
    rows = _final_test(stop, args, problem, learner, ckdir, service.stopped_at)
    summary["policy_test"] = rows
    if rows is not None:
        print(f"policy test, {args.test_episodes} episodes, seed {args.test_seed}:")
        print(format_table(rows, problem.length_unit), flush=True)
    if args.summary:
        Path(args.summary).parent.mkdir(parents=True, exist_ok=True)
        Path(args.summary).write_text(json.dumps(summary, default=float))
    return 0


def register(sub) -> None:
    p = sub.add_parser("learner", help="run the central learner service (Zenoh)")
    _add_args(p)
    p.set_defaults(func=cmd_learner)
