"""Zenoh sessions from command-line flags (after zenoh-python's examples/common/common.py).

``add_zenoh_args`` gives a CLI --mode/--connect/--listen/--zenoh-config (the name --config
is taken by the TOML experiment file of the learning flags); ``zenoh_config`` builds the
``zenoh.Config`` from them; services receive a finished config and never invent one.
Multicast scouting is off unless --scout is given: a fleet uses explicit endpoints, and
tests must not discover each other's routers.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import zenoh
import zenoh.ext

from gpp.params import ParamError

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"


def add_zenoh_args(p: argparse.ArgumentParser, *, role: str) -> None:
    """Zenoh flags; ``role`` 'learner' defaults to an embedded router, others to a client."""
    g = p.add_argument_group("zenoh")
    if role == "learner":
        g.add_argument(
            "--listen",
            action="append",
            default=None,
            metavar="ENDPOINT",
            help=f"endpoint the embedded router listens on (default {DEFAULT_ENDPOINT})",
        )
    g.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="router to connect to"
        + (" (makes the learner a client)" if role == "learner" else f" ({DEFAULT_ENDPOINT})"),
    )
    g.add_argument(
        "--mode", choices=("router", "peer", "client"), default=None, help="zenoh session mode"
    )
    g.add_argument("--zenoh-config", default=None, help="zenoh json5 config file (flags win)")
    g.add_argument("--scout", action="store_true", help="enable multicast scouting")


def zenoh_config(args: argparse.Namespace, *, role: str) -> zenoh.Config:
    """The session config for ``role``: learner = router unless --connect, else client."""
    if args.zenoh_config:
        try:
            conf = zenoh.Config.from_file(args.zenoh_config)
        except Exception as exc:
            raise ParamError(f"zenoh config '{args.zenoh_config}' cannot be read: {exc}") from None
    else:
        conf = zenoh.Config()
    listen = getattr(args, "listen", None)
    connect = args.connect
    if role == "learner":
        mode = args.mode or ("client" if connect else "router")
        if mode != "client" and not listen and not args.zenoh_config:
            listen = [DEFAULT_ENDPOINT]
    else:
        mode = args.mode or "client"
        if not connect and not args.zenoh_config:
            connect = [DEFAULT_ENDPOINT]
    conf.insert_json5("mode", json.dumps(mode))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if not args.scout:
        conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def describe(args: argparse.Namespace) -> str:
    parts = []
    if getattr(args, "listen", None):
        parts.append("listen " + ",".join(args.listen))
    if args.connect:
        parts.append("connect " + ",".join(args.connect))
    return "; ".join(parts) or "default endpoints"


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return text.split(" at /")[0]  # drop the Rust source location


def open_session(
    conf: zenoh.Config, what: str, *, retry_s: float = 0.0, should_stop=None
) -> zenoh.Session:
    """Open a session, retrying for ``retry_s`` seconds, then raise ``SessionError`` (one
    line, for exit code 1).

    Retrying is the normal start-up race (an actor started with its learner, whose
    router is not listening yet), so it is quiet; one line says so once half of
    ``retry_s`` has passed without success."""
    t0 = time.monotonic()
    deadline = t0 + retry_s
    delay = 0.2
    noted = False
    while True:
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            msg = f"{what}: {_first_line(exc)}"
            now = time.monotonic()
            if now + delay > deadline or (should_stop and should_stop()):
                raise SessionError(msg) from None
            if not noted and now - t0 >= retry_s / 2:
                noted = True
                print(
                    f"gpp: {msg}; still retrying (for up to {retry_s:g} s)",
                    file=sys.stderr,
                    flush=True,
                )
            time.sleep(delay)
            delay = min(2 * delay, 2.0)


class SessionError(RuntimeError):
    """The session could not be opened (port taken, router unreachable)."""


def reliable_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """Reliable with blocking congestion control: the DROP default loses data under load."""
    return session.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )


DEFAULT_CACHE = 1024  # batches an actor's advanced publisher keeps for recovery and history
DEFAULT_HEARTBEAT_S = 0.5  # period of its miss-detection heartbeat


def advanced_publisher(
    session: zenoh.Session,
    key: str,
    *,
    cache: int = DEFAULT_CACHE,
    heartbeat_s: float = DEFAULT_HEARTBEAT_S,
) -> zenoh.ext.AdvancedPublisher:
    """``reliable_publisher`` plus Zenoh's advanced features: the last ``cache`` samples
    are kept for subscribers that join late or miss some (router restart, congestion),
    a heartbeat every ``heartbeat_s`` seconds lets them detect a lost last sample, and a
    liveliness token lets late subscribers find this publisher."""
    return zenoh.ext.declare_advanced_publisher(
        session,
        key,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
        cache=zenoh.ext.CacheConfig(max_samples=int(cache)),
        sample_miss_detection=zenoh.ext.MissDetectionConfig(heartbeat=float(heartbeat_s)),
        publisher_detection=True,
    )


def advanced_subscriber(session: zenoh.Session, key: str, handler) -> zenoh.ext.AdvancedSubscriber:
    """The subscriber side of ``advanced_publisher``: on declaration (and for every
    publisher that appears later) it fetches the publishers' cached history, it recovers
    samples it missed from their caches (gaps seen in sequence numbers or heartbeats), and
    it announces itself to publishers. The receiver still de-duplicates: history and
    recovery can deliver a sample it already has (for example one applied before a
    checkpoint it resumed from)."""
    return zenoh.ext.declare_advanced_subscriber(
        session,
        key,
        handler,
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
        recovery=zenoh.ext.RecoveryConfig(heartbeat=True),
        subscriber_detection=True,
    )


def source_label(source) -> str:
    """A short, stable name for a Zenoh entity (``EntityGlobalId``): 'zid/eid'."""
    return f"{source.zid}/{source.eid}"


def undeclare_all(owner: object, names: tuple[str, ...]) -> None:
    """Undeclare the Zenoh entities stored on ``owner`` under ``names`` in that order
    (missing ones and entities the closing session already dropped are skipped). Advanced
    entities and their miss listeners must be undeclared before the session closes, or the
    interpreter can hang at exit; list a miss listener before its subscriber."""
    for name in names:
        obj = getattr(owner, name, None)
        if obj is not None:
            try:
                obj.undeclare()
            except zenoh.ZError:
                pass


def undeclare_draining(owner: object, names: tuple[str, ...], drain: str) -> None:
    """``undeclare_all(owner, names)`` while another thread empties the channel of the
    subscriber ``owner.<drain>`` (its samples are dropped).

    Zenoh delivers into a full FIFO channel by blocking its receive thread, which holds
    the advanced subscriber's lock; undeclaring the subscriber or its miss listener waits
    for that lock. A receiver that has stopped reading (the learner at its episode
    budget, with actors still sending) would wait forever.
    """
    sub = getattr(owner, drain, None)
    if sub is None:
        undeclare_all(owner, names)
        return
    done = threading.Event()

    def empty() -> None:
        while not done.is_set():
            try:
                if sub.try_recv() is None:
                    done.wait(0.001)
            except zenoh.ZError:  # the channel closes with the subscriber
                return

    drainer = threading.Thread(target=empty, name=f"drain-{drain}", daemon=True)
    drainer.start()
    try:
        undeclare_all(owner, names)
    finally:
        done.set()
        drainer.join()
