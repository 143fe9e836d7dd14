"""Zenoh sessions from command-line flags (after zenoh-python's examples/common/common.py).

``add_zenoh_args`` gives a CLI --mode/--connect/--listen/--zenoh-config (the name --config
is taken by the TOML experiment file of the learning flags); ``zenoh_config`` builds the
``zenoh.Config`` from them; services receive a finished config and never invent one.
Multicast scouting is off unless --scout is given: a fleet uses explicit endpoints, and
tests must not discover each other's routers. --credentials FILE logs the session in as a
fleet identity (fleet_wire/access.py); on a router (the learner) it also turns on the
login check and the fleet's ACL. A router that would listen beyond loopback with no login
check is refused unless --insecure.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import socket
import sys
import threading
import time
from pathlib import Path

import zenoh
import zenoh.ext

from gpp.params import ParamError

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"

# The fleet identity (fleet_wire.access.ROLES) each command's session uses.
IDENTITY = {
    "learner": "learner",
    "actor": "actor",
    "console": "console",
    "run": "console",
    "recorder": "observer",
}
# Operator tools find the credentials `gpp up` wrote for the run by themselves, so that
# `gpp console pause` next to a `gpp up` needs no extra flag. Services never guess: a
# learner that picked up a stale file would lock out actors started without one.
AUTO_CREDENTIALS = ("console", "run", "recorder")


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
    ident = "actor<id>" if role == "actor" else IDENTITY[role]  # one identity per actor id
    g.add_argument(
        "--credentials",
        default=None,
        metavar="FILE",
        help=f"this process's Zenoh user/password file ({ident}.json from `gpp up`, in "
        f"<run folder>/access/)"
        + (
            "; makes the embedded router require authentication and apply the fleet ACL"
            if role == "learner"
            else ""
        )
        + (
            f"; default runs/<run>/access/{ident}.json if it exists, 'none' for no credentials"
            if role in AUTO_CREDENTIALS
            else ""
        ),
    )
    g.add_argument(
        "--tls-ca",
        default=None,
        metavar="PEM",
        help="CA certificate that signed the router's TLS certificate (tls/ endpoints)",
    )
    if role == "learner":
        g.add_argument(
            "--tls-cert", default=None, metavar="PEM", help="TLS certificate to listen with"
        )
        g.add_argument("--tls-key", default=None, metavar="PEM", help="its private key")
        g.add_argument(
            "--insecure",
            action="store_true",
            help="allow listening on a non-loopback address without authentication",
        )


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
    for flag, path in (
        ("tls_ca", "root_ca_certificate"),
        ("tls_cert", "listen_certificate"),
        ("tls_key", "listen_private_key"),
    ):
        value = getattr(args, flag, None)
        if value:
            conf.insert_json5(f"transport/link/tls/{path}", json.dumps(str(value)))
    creds = credentials_of(args, role=role)
    if creds is not None:
        from fleet_wire.access import apply
        from fleet_wire.keys import ROOT, check_run

        run = check_run(getattr(args, "run", "fleet"))
        apply(conf, creds, router=mode != "client", prefix=f"{ROOT}/{run}")
    if mode != "client":
        check_listen_secure(conf, insecure=getattr(args, "insecure", False))
    return conf


def credentials_of(args: argparse.Namespace, *, role: str):
    """The credentials a command's session uses: --credentials FILE, else (operator tools
    only) the run's file from `gpp up` if there is one; None for an anonymous session."""
    from fleet_wire.access import credentials_path, load

    given = getattr(args, "credentials", None)
    if given == "none":
        return None
    if given:
        return load(given)
    if role in AUTO_CREDENTIALS:
        path = credentials_path(Path("runs") / getattr(args, "run", "fleet"), IDENTITY[role])
        if path.is_file():
            return load(path)
    return None


def _host(endpoint: str) -> str:
    """The host of 'proto/host:port[#params]' ('[::]' -> '::')."""
    addr = endpoint.split("#", 1)[0].split("/", 1)[-1]
    host = addr.rsplit(":", 1)[0] if ":" in addr else addr
    return host.strip("[]")


def is_loopback(endpoint: str) -> bool:
    host = _host(endpoint)
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to anything


def _get(conf: zenoh.Config, path: str):
    try:
        return json.loads(conf.get_json(path))
    except Exception:
        return None


def check_listen_secure(conf: zenoh.Config, *, insecure: bool) -> None:
    """Refuse (one line, exit 2) a router that listens beyond loopback with no way to tell
    who connects: anyone who can reach the port could pause, stop or poison the run."""
    listen = _get(conf, "listen/endpoints") or []
    if isinstance(listen, dict):  # per-mode form {"router": [...], ...}
        listen = [e for v in listen.values() for e in (v or [])]
    exposed = [e for e in listen if isinstance(e, str) and not is_loopback(e)]
    if not exposed or insecure:
        return
    usrpwd = _get(conf, "transport/auth/usrpwd/dictionary_file")
    mtls = _get(conf, "transport/link/tls/enable_mtls") is True
    if usrpwd or mtls:
        return
    raise ParamError(
        f"refusing to listen on {', '.join(exposed)} without authentication: give "
        "--credentials FILE (the learner.json that `gpp up` or deploy/ makes) or --insecure"
    )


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


REFUSAL_PERSIST_S = 3.0  # seconds a reachable router must keep refusing us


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
    refused_since: float | None = None
    while True:
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            msg = f"{what}: {_first_line(exc)}"
            refused = refusal(conf)
            now = time.monotonic()
            # A router that is still starting (or starved of CPU) accepts TCP but fails
            # the handshake like a refused login; only a refusal that persists is one.
            if not refused:
                refused_since = None
            elif refused_since is None:
                refused_since = now
            out_of_time = now + delay > deadline
            if refused and (out_of_time or now - refused_since >= REFUSAL_PERSIST_S):
                # retrying cannot help: the same credentials fail the same way
                raise ParamError(f"{what}: {refused}") from None
            if out_of_time or (should_stop and should_stop()):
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


def _reachable(endpoint: str, timeout: float = 0.5) -> bool:
    if endpoint.split("/", 1)[0] not in ("tcp", "tls", "quic"):
        return False
    addr = endpoint.split("#", 1)[0].split("/", 1)[-1]
    host, _, port = addr.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            return True
    except (OSError, ValueError):
        return False


def refusal(conf: zenoh.Config) -> str | None:
    """Why a client session failed, when the router is there but would not take us.

    Zenoh reports a rejected login exactly like an unreachable router ("Unable to
    connect"); a router port that accepts TCP but not our session means the credentials
    (or their absence) were refused, which no retry will fix."""
    if _get(conf, "mode") != "client":
        return None
    endpoints = _get(conf, "connect/endpoints") or []
    if isinstance(endpoints, dict):
        endpoints = [e for v in endpoints.values() for e in (v or [])]
    up = [e for e in endpoints if isinstance(e, str) and _reachable(e)]
    if not up:
        return None
    user = _get(conf, "transport/auth/usrpwd/user")
    tls = (
        ", or a TLS certificate that root_ca_certificate does not trust"
        if up[0].startswith("tls/")
        else ""
    )
    if user:
        return (
            f"the router at {up[0]} refused user '{user}' (wrong password, credentials "
            f"of another run, or a router without authentication{tls})"
        )
    return (
        f"the router at {up[0]} refused an anonymous session: it requires credentials "
        "(--credentials FILE, e.g. <run folder>/access/<role>.json from `gpp up`)"
    )


class SessionError(RuntimeError):
    """The session could not be opened (port taken, router unreachable)."""


def reliable_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """Reliable with blocking congestion control: the DROP default loses data under load."""
    return session.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )


# The priority of every latest-wins message (snapshots, stats, query replies). Zenoh keeps
# one queue per priority on each link, and a message sent with BLOCK holds its queue while
# it waits for room (up to wait_before_close, 5 s): a put with DROP on the same queue then
# waits for that queue, not for room. So a console's BLOCK messages to a stopped actor, or
# anyone's to a client that stopped reading, held the learner's DROP snapshot put to that
# link for 5 s (tests/test_loop_turns.py). Nothing sends with BLOCK on this priority.
LATEST_PRIORITY = zenoh.Priority.DATA_HIGH


def latest_wins_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """For messages each of which supersedes the last (snapshots, stats): congestion control
    DROP, so a subscriber that reads slowly or not at all (a stopped actor, a stuck viewer)
    loses messages it would have skipped anyway instead of blocking the publisher. With
    BLOCK a SIGSTOPped actor stalled the learner's put, and with it all learning, for
    seconds (issue 10). On ``LATEST_PRIORITY``, apart from every BLOCK sender."""
    return session.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.DROP,
        reliability=zenoh.Reliability.RELIABLE,
        priority=LATEST_PRIORITY,
    )


# Batches an actor's advanced publisher keeps as history for a (re)joining learner. Small:
# the actor re-sends every batch above the learner's ack from its own buffer anyway, so a
# large cache only delivers the same batches twice. With 1,024 a resumed learner (vrp m=2,
# 2 actors) peaked at 343 MB against 220 MB with 16, and refused 2,027 repeats against 30
# (bench/learner_restart_memory.py, docs/benchmarks/learner_restart_memory.md).
DEFAULT_CACHE = 16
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
    publisher that appears later) it fetches the publishers' cached history, and it
    announces itself to publishers.

    No Zenoh recovery (``RecoveryConfig(heartbeat=True)``): under backpressure (a learner
    behind by thousands of batches, load 20 on 2 cores) it reported batches still queued
    behind a heartbeat as missed (``zenoh_missed`` 1,709 in one run) and they never
    arrived; without it, 0 in the same test (tests/test_faults_learner.py). Lost batches
    are the actors' business: they keep what no checkpoint holds and re-send it
    (actors/actor.py). The receiver de-duplicates: history and re-sends deliver samples
    it may already have (for example ones applied before the checkpoint it resumed from)."""
    return zenoh.ext.declare_advanced_subscriber(
        session,
        key,
        handler,
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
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
            except RuntimeError:  # "already mutably borrowed": undeclaring ``sub`` itself
                done.wait(0.001)

    drainer = threading.Thread(target=empty, name=f"drain-{drain}", daemon=True)
    drainer.start()
    try:
        undeclare_all(owner, names)
    finally:
        done.set()
        drainer.join()
