"""``gpp actor``: one rollout actor process of a run."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gpp.params import ParamError

# Flags that are the actor's own business rather than the run's.
ACTOR_LOCAL = ("batch", "seed")


def _add_args(p: argparse.ArgumentParser) -> None:
    from actors import DEFAULT_MAX_INFLIGHT, DEFAULT_UNACKED_MB
    from fleet_wire.zsession import DEFAULT_CACHE, DEFAULT_HEARTBEAT_S, add_zenoh_args
    from gpp.config import add_train_args

    p.add_argument("--run", default="fleet", help="run name (default fleet)")
    p.add_argument("--id", type=int, required=True, help="actor id, unique in the run")
    p.add_argument("--sync", action="store_true", help="wait for each batch's snapshot")
    p.add_argument("--max-batches", type=int, default=None, help="stop after this many batches")
    p.add_argument("--wait-s", type=float, default=30.0, help="how long to wait for a learner")
    p.add_argument("--stats-ms", type=float, default=500.0, help="ms between stats messages")
    p.add_argument("--summary", default=None, help="write a JSON summary here at the end")
    p.add_argument(
        "--cache",
        type=int,
        default=DEFAULT_CACHE,
        metavar="N",
        help=f"batches kept for a learner that joins late or misses some (default {DEFAULT_CACHE})",
    )
    p.add_argument(
        "--heartbeat-s",
        type=float,
        default=DEFAULT_HEARTBEAT_S,
        help=f"miss-detection heartbeat period (default {DEFAULT_HEARTBEAT_S:g} s)",
    )
    p.add_argument(
        "--unacked-mb",
        type=float,
        default=DEFAULT_UNACKED_MB,
        metavar="MB",
        help="sent batches kept until a learner checkpoint holds them, re-sent to a learner "
        f"that restarts (default {DEFAULT_UNACKED_MB:g} MB; beyond it the oldest are dropped, "
        "counted)",
    )
    p.add_argument(
        "--max-inflight",
        type=int,
        default=DEFAULT_MAX_INFLIGHT,
        metavar="N",
        help="batches sent and not yet applied by the learner before this actor waits for "
        "its acks (still adopting snapshots) instead of blocking in a put on a full learner "
        f"(default {DEFAULT_MAX_INFLIGHT}; 0: no window)",
    )
    p.add_argument(
        "--spool",
        default=None,
        metavar="DIR",
        help="also keep those batches in DIR/actor<id>/ (bounded by --unacked-mb), so that "
        "this actor restarted with the same id re-sends what its killed predecessor held",
    )
    p.add_argument(
        "--spool-sync",
        action="store_true",
        help="fsync each spooled batch (and its folder) before sending it, so it survives a "
        "host crash too (1-5 ms more per batch here; docs/benchmarks/spool.md)",
    )
    p.add_argument(
        "--batch", dest="cfg_batch", default=None, help="concurrent episodes (default: the run's)"
    )
    p.add_argument(
        "--seed", dest="cfg_seed", default=None, help="random seed (default: the run's + id)"
    )
    add_zenoh_args(p, role="actor")
    add_train_args(p, local=ACTOR_LOCAL, follows="the learner's run config")


def config_checker(args: argparse.Namespace):
    """A check that the learning flags given to the actor agree with the learner's run."""
    from gpp.config import (
        DEFAULT_PROBLEM,
        check_problem,
        given_learning_flags,
        make_config,
        problem_args,
    )
    from gpp.params import parse_assignments

    given = {k: v for k, v in given_learning_flags(args).items() if k not in ACTOR_LOCAL}
    mine = make_config(given)
    problem, overrides = problem_args(args)
    overrides = parse_assignments(overrides)
    if problem is not None or overrides:  # bad values fail here, before the learner is asked
        check_problem(make_config({"problem": problem or DEFAULT_PROBLEM, "overrides": overrides}))

    def check(config) -> None:
        for name in given:
            if getattr(mine, name) != getattr(config, name):
                raise ParamError(
                    f"parameter '{name}' = {getattr(mine, name)!r} differs from the learner's "
                    f"{getattr(config, name)!r}"
                )
        if problem is not None and problem != config.problem:
            raise ParamError(
                f"parameter 'problem' = {problem!r} differs from the learner's {config.problem!r}"
            )
        for k, v in overrides.items():
            theirs = dict(config.overrides or {}).get(k)
            if theirs != v:
                raise ParamError(
                    f"problem parameter '{k}' = {v!r} differs from the learner's {theirs!r}"
                )

    return check


def cmd_actor(args: argparse.Namespace) -> int:
    from actors.actor import Actor, ActorError, ActorSettings
    from fleet_wire.access import check_actor
    from fleet_wire.protocol import check_actor_id, check_run
    from fleet_wire.signals import StopFlag
    from fleet_wire.zsession import (
        SessionError,
        credentials_of,
        describe,
        open_session,
        zenoh_config,
    )

    stop = StopFlag()
    check_run(args.run)
    check_actor_id(args.id)
    if (creds := credentials_of(args, role="actor")) is not None:
        check_actor(creds, args.id)
    batch = None if args.cfg_batch is None else int(args.cfg_batch)
    seed = None if args.cfg_seed is None else int(args.cfg_seed)
    if batch is not None and batch < 1:
        raise ParamError(f"parameter 'batch' = {batch} is out of range: must be >= 1")
    if args.max_batches is not None and args.max_batches < 0:
        raise ParamError("parameter 'max_batches' must be >= 0")
    if args.cache < 1:
        raise ParamError(f"parameter 'cache' = {args.cache} is out of range: must be >= 1")
    if not args.heartbeat_s > 0:
        raise ParamError(
            f"parameter 'heartbeat_s' = {args.heartbeat_s} is out of range: must be > 0"
        )
    if not args.unacked_mb >= 0:
        raise ParamError(
            f"parameter 'unacked_mb' = {args.unacked_mb} is out of range: must be >= 0"
        )
    if args.max_inflight < 0:
        raise ParamError(
            f"parameter 'max_inflight' = {args.max_inflight} is out of range: must be >= 0"
        )
    if args.spool_sync and args.spool is None:
        raise ParamError("--spool-sync needs --spool DIR (there is nothing to fsync without it)")
    settings = ActorSettings(
        run=args.run,
        actor_id=args.id,
        batch=batch,
        seed=seed,
        sync=args.sync,
        max_batches=args.max_batches,
        wait_s=args.wait_s,
        stats_ms=args.stats_ms,
        cache=args.cache,
        heartbeat_s=args.heartbeat_s,
        unacked_mb=args.unacked_mb,
        max_inflight=args.max_inflight,
        spool=args.spool,
        spool_sync=args.spool_sync,
    )
    check = config_checker(args)
    # Load every compiled kernel before the learner can count this actor: loaded lazily,
    # they stalled its first step (0.87 s for taxi at B = 1,024, against 5 ms for the
    # next) while the learner's first snapshots waited, and those waits were the fleet's
    # slowest adoptions (docs/benchmarks/distributed.md). Only from the cache: compiling
    # every kernel (26 s) where the run needs a few (vrp: 6 s) would slow a fresh
    # machine's first start instead. Before the session opens: nothing on the network
    # waits for it.
    from gpp import kernels

    if kernels.cached():
        kernels.warm()
    try:
        session = open_session(
            zenoh_config(args, role="actor"),
            f"actor {args.id} cannot reach its router ({describe(args)})",
            retry_s=args.wait_s,
            should_stop=lambda: bool(stop),
        )
    except SessionError as exc:
        print(f"gpp: error: {exc}", file=sys.stderr)
        return 1
    actor = Actor(settings, session, stop=stop, check_config=check)
    try:
        summary = actor.run()
    except ActorError as exc:
        print(f"gpp: error: actor {args.id}: {exc}", file=sys.stderr)
        return 1
    finally:
        session.close()
    if summary["all_acked"]:
        acks = "all acknowledged"
    elif summary["learner_finished"]:  # batches past its budget are not applied: expected
        late = summary["sent_batches"] - 1 - summary["acked"]
        acks = f"{late:,} not needed (the learner had finished)"
    else:
        acks = "last batches unacknowledged"
    print(
        f"actor {args.id}: {summary['reason']}: sent {summary['sent_batches']:,} batches, "
        f"{summary['sent_transitions']:,} transitions, {summary['episodes']:,} episodes; "
        f"acted on version {summary['version']:,} (newest {summary['newest']:,}); {acks}",
        flush=True,
    )
    if args.summary:
        Path(args.summary).parent.mkdir(parents=True, exist_ok=True)
        Path(args.summary).write_text(json.dumps(summary))
    return 0


def register(sub) -> None:
    p = sub.add_parser("actor", help="run one rollout actor (Zenoh client of the learner)")
    _add_args(p)
    p.set_defaults(func=cmd_actor)
