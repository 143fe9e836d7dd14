"""Shared pieces of the fault tests (tests/test_faults_*.py): a standalone Zenoh router in
the test process, the learner's stats read from it, bounded waits, and the checks of
exactly-once delivery from the actors' and the learner's summaries.

Every process listens on 127.0.0.1 (or inside network namespaces the test creates), is
started by the test, and stopped by its pid (tests/procs.py).
"""

import json
import os
import signal
import time

import zenoh

from fleet_wire.protocol import Keys, WireError, decode_stats
from gpp.train import load_checkpoint

VRP22 = ["vrp", "m=2"]  # the small problem of tests/test_distributed_fleet.py


def router(port: int, host: str = "127.0.0.1") -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/{host}:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def until(cond, timeout: float, what: str, poll=None, log=lambda: ""):
    """``cond()`` once it is truthy, polling ``poll`` meanwhile; fails after ``timeout``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if poll is not None:
            poll()
        if (v := cond()) is not None and v is not False:
            return v
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}\n{log()[-3000:]}")


class LearnerStats:
    """The newest learner stats seen on a session (a router or a client of one); with
    ``role`` and ``ident``, another process's (``"actor", 0``)."""

    def __init__(self, session: zenoh.Session, run: str, role: str = "learner", ident: int = 0):
        self.run, self.role, self.ident = run, role, ident
        self.sub = None
        self.attach(session)
        self.last: dict = {}
        self.t_last = 0.0  # when the last message was read (monotonic)
        self.arrivals: list[float] = []  # when each was read

    def poll(self) -> dict:
        while (s := self.sub.try_recv()) is not None:
            try:
                self.last = decode_stats(s.payload.to_bytes()).values
                self.t_last = time.monotonic()
                self.arrivals.append(self.t_last)
            except WireError:
                pass
        return self.last

    def batches(self) -> int:
        return int(self.poll().get("batches", 0))

    def attach(self, session: zenoh.Session) -> None:
        """Read from ``session`` from now on (a router reopened by the test)."""
        self.close()
        self.sub = session.declare_subscriber(
            Keys(self.run).stats(self.role, self.ident), zenoh.handlers.FifoChannel(4096)
        )

    def close(self) -> None:
        if self.sub is not None:
            self.sub.undeclare()
            self.sub = None


def settle(stats: LearnerStats, timeout: float = 90.0, log=lambda: "") -> None:
    """Wait until the learner reports no gaps: holes that Zenoh left under backpressure
    are re-sent by the actors within seconds (actors.actor.REFILL_S), so an end taken
    before that would count what is merely late."""
    until(
        lambda: stats.poll().get("gaps", 1) == 0 and stats.poll().get("batches", 0) > 0,
        timeout,
        "the learner to report no gaps",
        log=log,
    )


def learner_args(run: str, tmp, *, connect=None, listen=None, extra=()) -> list[str]:
    zen = ["--connect", connect] if connect else ["--listen", listen]
    return [
        "learner",
        "--run",
        run,
        *zen,
        "--checkpoint-dir",
        str(tmp / "ck"),
        "--checkpoint-s",
        "1",
        "--stats-ms",
        "100",
        "--episodes",
        "100000000",
        "--batch",
        "64",
        "--quiet",
        *extra,
        *VRP22,
    ]


def actor_args(run: str, ident: int, endpoint: str, tmp, *extra: str) -> list[str]:
    return [
        "actor",
        "--run",
        run,
        "--id",
        str(ident),
        "--connect",
        endpoint,
        "--wait-s",
        "60",
        "--summary",
        str(tmp / f"actor{ident}.json"),
        *extra,
    ]


def checkpoint_batches(tmp) -> int | None:
    path = tmp / "ck" / "checkpoint.npz"
    try:
        return int(load_checkpoint(path).extra["service"]["batches"])
    except Exception:  # not there yet, or being replaced
        return None


def read_json(path) -> dict:
    return json.loads(path.read_text())


def exactly_once(learner: dict, actors: list[dict]) -> list[str]:
    """What breaks 'every batch an actor sent was applied exactly once, except what it
    counted as dropped on purpose' (empty: nothing). Per actor id: the learner's applied
    batches and transitions against the actor's sent ones, its gaps and its write-offs."""
    bad = []
    for a in actors:
        got = learner["actors"].get(str(a["actor"]))
        if got is None:
            bad.append(f"actor {a['actor']}: nothing applied")
            continue
        dropped = got.get("sender_dropped", 0)
        if got["batches"] + dropped != a["sent_batches"]:
            bad.append(
                f"actor {a['actor']}: applied {got['batches']} + dropped {dropped} != sent "
                f"{a['sent_batches']}"
            )
        if dropped > a["dropped_unacked"]:
            bad.append(f"actor {a['actor']}: learner wrote off {dropped} > {a['dropped_unacked']}")
        if dropped == 0 and got["transitions"] != a["sent_transitions"]:
            bad.append(
                f"actor {a['actor']}: applied {got['transitions']} transitions != sent "
                f"{a['sent_transitions']}"
            )
        if got["gaps"]:
            bad.append(f"actor {a['actor']}: {got['gaps']} gaps")
    return bad


def stop_fleet(procs, actors, learner) -> None:
    """SIGTERM the actors (each must exit 0), then the learner (which writes its summary)."""
    for a in actors:
        os.kill(a.pid, signal.SIGTERM)
    for a in actors:
        assert procs.wait(a, 30) == 0, procs.log(a.name)[-3000:]
    os.kill(learner.pid, signal.SIGTERM)
    assert procs.wait(learner, 30) == 0, procs.log(learner.name)[-3000:]
