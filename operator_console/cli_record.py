"""``gpp record``: log a live run to Rerun (an .rrd file and/or a viewer)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from gpp import runs
from gpp.params import ParamError, check_value


def _add_args(p: argparse.ArgumentParser) -> None:
    from fleet_wire.zsession import add_zenoh_args

    p.add_argument("--run", default=None, help="run name (default: runs/latest, else fleet)")
    p.add_argument(
        "--rrd", default=None, help="save the recording here (default runs/<run>/run.rrd)"
    )
    p.add_argument("--no-rrd", action="store_true", help="do not save a file (viewer only)")
    v = p.add_mutually_exclusive_group()
    v.add_argument("--spawn", action="store_true", help="also spawn a local Rerun viewer")
    v.add_argument("--serve-web", action="store_true", help="also serve the web viewer")
    v.add_argument(
        "--connect-viewer",
        default=None,
        metavar="URL",
        help="also stream to a running viewer, e.g. rerun+http://HOST:9876/proxy",
    )
    p.add_argument("--web-port", type=int, default=9090, help="web viewer port on 127.0.0.1")
    p.add_argument("--grpc-port", type=int, default=9876, help="viewer gRPC port on 127.0.0.1")
    p.add_argument(
        "--keep-going",
        action="store_true",
        help="keep recording after the learner has finished (until SIGTERM)",
    )
    p.add_argument(
        "--learner-gone-s",
        type=float,
        default=None,
        help="end this long after the learner left without its final stats reaching the "
        "recorder (default 30; a learner gpp up restarts is back sooner)",
    )
    p.add_argument(
        "--episode-offset",
        type=int,
        default=0,
        help="number the first episode seen this (gpp up --resume: the checkpoint's episodes)",
    )
    p.add_argument(
        "--max-mb",
        type=float,
        default=None,
        help="disk budget of the recording in MB (default 64): the first file keeps the "
        "run's start up to half of it, then rotating segments run.N.rrd of an eighth each, "
        "the four newest kept, each with the whole learning curve",
    )
    p.add_argument(
        "--keep-segments",
        type=int,
        default=None,
        help="rotated segments kept beside the first file (default 4); they share the "
        "budget's second half, so more of them are smaller",
    )
    p.add_argument("--quiet", action="store_true", help="no start/stop lines")
    add_zenoh_args(p, role="recorder")


def _port(name: str, value: int) -> None:
    if not 1 <= value <= 65535:
        raise ParamError(f"parameter '{name}' = {value} is out of range: must be in [1, 65535]")


def cmd_record(args: argparse.Namespace) -> int:
    from fleet_wire.protocol import check_run
    from fleet_wire.signals import StopFlag
    from fleet_wire.zsession import SessionError, zenoh_config
    from operator_console.recorder import (
        KEEP_SEGMENTS,
        LEARNER_GONE_S,
        MAX_MB,
        Recorder,
        Sink,
        web_url,
    )

    stop = StopFlag()
    runs.resolve_client(args)
    check_run(args.run)
    _port("web-port", args.web_port)
    _port("grpc-port", args.grpc_port)
    viewer = (
        "spawn"
        if args.spawn
        else "web"
        if args.serve_web
        else "connect"
        if args.connect_viewer
        else "none"
    )
    if viewer == "none" and args.no_rrd:
        raise ParamError("--no-rrd needs a viewer (--spawn, --serve-web or --connect-viewer)")
    # With no display a spawned viewer cannot show anything: the file is the default sink.
    if viewer == "spawn" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        print("gpp record: no display; saving the .rrd file only", flush=True)
        viewer = "none"
    rrd = None if args.no_rrd else Path(args.rrd or f"runs/{args.run}/run.rrd")
    sink = Sink(
        rrd=rrd,
        viewer=viewer,
        url=args.connect_viewer,
        web_port=args.web_port,
        grpc_port=args.grpc_port,
    )
    # The shared range check (gpp.params): one wording for every bad number, NaN included.
    check_value("episode-offset", args.episode_offset, {"lo": 0, "integer": True})
    max_mb = MAX_MB if args.max_mb is None else args.max_mb
    check_value("max-mb", max_mb, {"lo": 0, "lo_open": True, "hi": 1e7, "hi_open": True})
    keep = KEEP_SEGMENTS if args.keep_segments is None else args.keep_segments
    check_value("keep-segments", keep, {"lo": 1, "hi": 1000, "integer": True})
    gone = LEARNER_GONE_S if args.learner_gone_s is None else args.learner_gone_s
    check_value("learner-gone-s", gone, {"lo": 0, "lo_open": True, "hi": 1e6, "hi_open": True})
    rec = Recorder(
        args.run,
        zenoh_config(args, role="recorder"),
        sink,
        quiet=args.quiet,
        episode_offset=args.episode_offset,
        max_bytes=int(max_mb * 2**20),
        keep_segments=keep,
    )
    try:
        summary = rec.run(stop, exit_when_done=not args.keep_going, learner_gone_s=gone)
    except SessionError as exc:
        if stop:  # stopped before the fleet's router answered (a run shorter than start-up)
            return 0
        raise ParamError(str(exc)) from None
    if not args.quiet:
        # Rotated segments share one recording id: opened together they are the run.
        files = summary["segments"]
        where = [f"rerun {rrd}" if len(files) < 2 else f"rerun {rrd.parent}/*.rrd"] if rrd else []
        if viewer == "web":
            where.append(web_url(args.web_port, args.grpc_port))
        print(
            f"gpp record: {summary['episodes']:,} episodes, {summary['stats']:,} stats, "
            f"{summary['snapshots']:,} snapshots, {summary['dropped_batches']} batches dropped"
            + "".join(
                f", {n:,} {name} messages dropped (behind)"
                for name, n in summary["dropped"].items()
            )
            + (
                f", {summary['segments_removed']} old segments removed to keep the budget"
                if summary["segments_removed"]
                else ""
            )
            + f"; open with: {' or '.join(where)}",
            flush=True,
        )
    return 0


def register(sub) -> None:
    p = sub.add_parser("record", help="record a live run to Rerun (.rrd file or viewer)")
    _add_args(p)
    p.set_defaults(func=cmd_record)
