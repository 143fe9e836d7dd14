"""The fuzzer against a live fleet: `gpp up` (learner, 2 actors, the launcher's progress
line) and `gpp record`, real processes over real Zenoh on 127.0.0.1.

A plain Zenoh client (``--insecure``: with access control on it could not reach these
keys, tests/test_access_control.py) publishes what the pure fuzzer of
test_fuzz_decoders.py generates, on every key the fleet listens to: mutated batches on
transition keys (real and forged ids), mutated control and human messages, mutated and
forged snapshots (version 2**62 and ``final`` with the learner's own id, a foreign id),
mutated and forged stats on the learner's and the actors' stats keys, random bytes, and
a flood of 300 rewards from one console id. Then, with the fleet paused, a second round of
only rejected input.

What must hold: no process crashes or restarts; the learner's loop never stops for more
than a second (its stats keep arriving, the real actors' batches keep being applied);
every message the learner rejects is counted under the reason its decoder gives (predicted
here by calling the same decoder); the flood is cut to the rate limit (accepted plus
rate_limited = 300); Q, read from the learner before and after the paused round, is bit
for bit the same and finite; every batch the real actors sent is applied exactly once.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import msgpack
import numpy as np
import zenoh
from hypothesis import given
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parent))
from procs import free_port  # noqa: E402
from test_distributed_fleet import VRP22, client  # noqa: E402
from test_fuzz_decoders import fuzz, mutated  # noqa: E402

from fleet_wire import codec  # noqa: E402
from fleet_wire import messages as m  # noqa: E402
from fleet_wire.adapters import fetch_latest  # noqa: E402
from fleet_wire.keys import Keys  # noqa: E402
from fleet_wire.snapshots import SnapshotAssembler  # noqa: E402
from gpp.transitions import SCHEMA, Transitions  # noqa: E402
from learner_service.rate_limit import BURST, RATE  # noqa: E402

BLOCK = zenoh.CongestionControl.BLOCK
RUN = "fuzzlive"
KEYS = Keys(RUN)
HUMAN_BOUND, POTENTIAL_BOUND = 10.0, 1e6  # the learner's defaults
FLOOD_OUTCOMES = ("rate_limited", "no_history")


def learner_verdict(kind: str, key: str, payload: bytes, shape) -> str | None:
    """The reason the learner's decoder gives for ``payload`` on ``key`` (None: accepted)."""
    S, A = shape  # noqa: N806
    try:
        if kind == "transitions":
            msg = codec.decode_transitions(payload, S, A)
            if KEYS.actor_of(key) != msg.actor:
                return "key_mismatch"
        elif kind == "control":
            codec.decode_control(payload, key)
        else:
            codec.decode_human(
                key.rsplit("/", 1)[-1], payload, n_states=S, n_actions=A,
                value_bound=HUMAN_BOUND, potential_bound=POTENTIAL_BOUND,
            )  # fmt: skip
    except codec.WireError as exc:
        return exc.reason
    return None


def command_of(payload: bytes) -> str:
    try:
        c = msgpack.unpackb(payload, raw=False).get("command")
    except Exception:
        return "pause"
    return c if isinstance(c, str) and c in m.CONTROL_TYPES else "pause"


class Thrower:
    """Publishes hostile messages and predicts what the learner will count."""

    def __init__(self, session: zenoh.Session, forger: zenoh.Session, shape):
        # Transitions go out on a session of their own, as a forging actor's would: a
        # learner that is behind holds every batch on the link it came by (backpressure),
        # and operator messages behind them on the same link waited too (a flood whose
        # messages never arrived within 60 s, 1 run in 10 at load 7-9). A console's link
        # carries no transitions.
        self.session, self.forger, self.shape = session, forger, shape
        self.pubs: dict[str, zenoh.Publisher] = {}
        self.rejected: Counter[str] = Counter()  # transitions, by reason
        self.op_rejected: Counter[str] = Counter()  # operator messages, by reason
        self.sent: Counter[str] = Counter()  # by kind

    def put(self, key: str, payload: bytes) -> None:
        if key not in self.pubs:
            on = self.forger if KEYS.actor_of(key) is not None else self.session
            self.pubs[key] = on.declare_publisher(key, congestion_control=BLOCK)
        self.pubs[key].put(payload)

    def throw(self, kind: str, payload: bytes, key: str) -> None:
        """Send it, unless the learner would apply it; count what the learner will."""
        if kind in ("transitions", "control", "feedback", "pair_feedback", "potential"):
            what = "transitions" if kind == "transitions" else (
                "control" if kind == "control" else "human")  # fmt: skip
            why = learner_verdict(what, key, payload, self.shape)
            if why is None:
                return  # would be applied: what a forger without access control may do
            if what == "transitions":
                self.rejected[why] += 1
            else:
                self.op_rejected[why] += 1
        self.sent[kind] += 1
        self.put(key, payload)


KINDS = ["transitions", "control", "feedback", "pair_feedback", "potential", "snapshot", "stats"]


def key_for(kind: str, payload: bytes, pick: int) -> str:
    if kind == "transitions":
        return KEYS.transitions([0, 1, 7, 4096][pick % 4])
    if kind == "control":
        return KEYS.control(command_of(payload))
    if kind == "snapshot":
        return KEYS.policy
    if kind == "stats":
        return [KEYS.stats("learner", 0), KEYS.stats("actor", 77)][pick % 2]
    return KEYS.human(kind)


def hostile(shape):
    mutated_any = st.sampled_from(KINDS).flatmap(
        lambda k: st.tuples(st.just(k), mutated(k, shape).map(lambda c: c[0]), st.integers(0, 3))
    )
    raw = st.tuples(st.sampled_from(KINDS), st.binary(max_size=64), st.integers(0, 3))
    return st.lists(st.one_of(mutated_any, mutated_any, raw), min_size=1, max_size=6)


def rows(n: int) -> Transitions:
    return Transitions(**{k: np.zeros(n, dt) for k, dt in SCHEMA.items()})


def batch(actor: int, epoch: int, seq: int, b: Transitions) -> bytes:
    none = np.zeros(0)
    return codec.encode_transitions(m.TransitionBatch(actor, epoch, seq, b, 0, 0, none, none))


class Stats:
    """Every stats message of the run, with the learner's arrival times."""

    def __init__(self, session: zenoh.Session):
        self.lock = threading.Lock()
        self.learner: dict = {}
        self.arrivals: list[float] = []
        self.loop_gaps: list[tuple[float, float]] = []  # (arrival, the loop's longest turn)
        self.actors: dict[int, dict] = {}
        self.sub = session.declare_subscriber(KEYS.stats_all, self._on)

    def _on(self, sample) -> None:
        try:
            st_ = codec.decode_stats(sample.payload.to_bytes())
        except codec.WireError:
            return
        key = str(sample.key_expr)
        with self.lock:
            # Forged stats that decode carry another run name, or another actor's key.
            if key == KEYS.stats("learner", 0) and st_.get("run") == RUN:
                self.learner = st_.values
                self.arrivals.append(time.monotonic())
                self.loop_gaps.append((time.monotonic(), float(st_.get("loop_gap_s", 0.0))))
            elif key in (KEYS.stats("actor", 0), KEYS.stats("actor", 1)) and st_.role == "actor":
                self.actors[int(key.rsplit("/", 1)[-1])] = st_.values

    def wait(self, what, timeout: float, why, procs) -> None:
        deadline = time.monotonic() + timeout
        t0 = time.monotonic()
        while not what():
            if time.monotonic() > deadline:
                why = why() if callable(why) else why
                with self.lock:
                    seen = len(self.arrivals), time.monotonic() - max(self.arrivals, default=0)
                raise AssertionError(
                    f"timed out waiting for {why} ({seen[0]} learner stats seen, the last "
                    f"{seen[1]:.1f} s ago)\n" + procs.log("up")[-3000:]
                )
            time.sleep(0.1)
        print(f"fuzz: {time.monotonic() - t0:5.1f} s waiting for {str(why)[:30]}", flush=True)

    def max_gap(self, since: float) -> float:
        with self.lock:
            t = [x for x in self.arrivals if x >= since]
        return max(np.diff(t), default=float("inf")) if len(t) > 1 else float("inf")

    def max_loop_gap(self, since: float, until: float) -> float:
        """The learner's longest loop turn it reported in stats that arrived in between."""
        with self.lock:
            return max((g for t, g in self.loop_gaps if since <= t <= until), default=0.0)


def applied(stats: Stats, actor: int) -> int:
    return int((stats.learner.get("actors") or {}).get(str(actor), {}).get("batches", 0))


def test_a_live_fleet_survives_the_fuzzer_and_counts_every_reject(procs, tmp_path):
    port = free_port()
    up = procs.start(
        "up",
        *["up", "--port", str(port), "--run", RUN, "--episodes", "100000000", "--insecure"],
        *["--checkpoint-dir", str(tmp_path / "ck"), "--summary", str(tmp_path / "learner.json")],
        *["--no-record", *VRP22],
    )
    # The hostile input goes out on two sessions (forger: actor keys), the operator's
    # own input, reads and the test's view of the stats on a third, as a console is
    # another client than an attacker. When the operator's flood shared the attacker's
    # session, it never reached the learner in 2 of about 10 runs under load (in one,
    # stats stopped reaching that session too), while the fleet itself ran on. The cause
    # found later: the recorder's FIFO handlers, full while its loop was busy, blocked
    # its link, and the router held every BLOCK message meant for it, the learner's copy
    # included (tests/test_recorder_inbox.py; the recorder reads through
    # operator_console/inbox.py since).
    session, forger, console = client(port), client(port), client(port)
    try:
        check_fleet(procs, tmp_path, up, port, session, forger, console)
    finally:
        for s_ in (session, forger, console):
            s_.close()  # an open session keeps the interpreter from exiting


def check_fleet(procs, tmp_path, up, port, session, forger, console) -> None:
    stats = Stats(console)
    says: dict[str, zenoh.Publisher] = {}

    def say(key: str, payload: bytes) -> None:
        """The operator's own input, from the console's session."""
        if key not in says:
            says[key] = console.declare_publisher(key, congestion_control=BLOCK)
        says[key].put(payload)

    stats.wait(lambda: applied(stats, 0) >= 5 and applied(stats, 1) >= 5, 120, "the fleet", procs)
    rec = procs.start(
        "record",
        *["record", "--run", RUN, "--connect", f"tcp/127.0.0.1:{port}"],
        *["--rrd", str(tmp_path / "fuzz.rrd"), "--credentials", "none"],
    )
    reply = fetch_latest(console, KEYS, timeout=5.0)
    shape = reply.shape
    thrower = Thrower(session, forger, shape)
    # The baseline of stats gaps under this machine's load, without the fuzzer: 10 s, so
    # that it includes the learner's periodic policy tests (every 5 s, on its loop).
    time.sleep(10.0)
    baseline = stats.max_gap(time.monotonic() - 10.0)

    # -- round 1: the fleet running ---------------------------------------------------------
    lid = reply.learner_id
    forged_q = np.full(shape, 1e6)
    for snap in (
        m.SnapshotMessage(2**62, 2**62, shape, forged_q, learner_id=lid),
        m.SnapshotMessage(2**62, 2**62, shape, forged_q, final=True, learner_id=lid),
        m.SnapshotMessage(reply.version + 1, reply.version + 1, shape, forged_q, final=True,
                          learner_id=lid + 1),
    ):  # fmt: skip
        thrower.throw("snapshot", codec.encode_snapshot(snap), KEYS.policy)
    for values in ({"version": 3}, {**stats.learner, "episodes": "many"}, {"run": RUN}):
        payload = codec.encode_stats(m.Stats("learner", 0, 0, values))
        thrower.throw("stats", payload, KEYS.stats("learner", 0))
    t0, before = time.monotonic(), (applied(stats, 0), applied(stats, 1))

    @fuzz(150)
    @given(hostile(shape))
    def round1(cases):
        for kind, payload, pick in cases:
            key = key_for(kind, payload, pick)
            thrower.throw(kind, payload, key)

    round1()
    # Round 1's random sender ids fill the learner's tracked senders (rate_limit.py,
    # MAX_SENDERS); a new id gets a slot only once the oldest one's bucket has refilled,
    # else all of its messages are refused untracked, with no ack: after this pause every
    # bucket is full again.
    time.sleep(BURST / RATE + 0.5)
    flood = 300
    for seq in range(flood):
        fb = m.Feedback(0, 1.0, 1, None, 1.0, seq, "fuzz-flood")
        say(KEYS.human("feedback"), codec.encode_feedback(fb))
    op = lambda: stats.learner.get("operator") or {}  # noqa: E731
    flooded = lambda: op().get("acks", {}).get("fuzz-flood", -1) == flood - 1  # noqa: E731
    stats.wait(flooded, 60, lambda: f"the flood's last ack (operator {op()})", procs)
    during = stats.max_gap(t0)
    loop_during = stats.max_loop_gap(t0, time.monotonic())
    # The real actors were applied while the fuzzer ran.
    stats.wait(
        lambda: applied(stats, 0) > before[0] + 5 and applied(stats, 1) > before[1] + 5,
        30, "the real actors' batches", procs,
    )  # fmt: skip

    # -- round 2: paused, only rejected input; Q must not move -----------------------------
    say(KEYS.control("pause"), codec.encode_control(m.Pause(0, "fuzz-console")))

    def settled() -> bool:
        with stats.lock:
            actors = [stats.actors.get(i, {}) for i in (0, 1)]
            sent = sum(a.get("sent_transitions", -1) for a in actors)
            return all(a.get("paused") for a in actors) and stats.learner["transitions"] == sent

    stats.wait(settled, 60, "a paused, drained fleet", procs)
    q0 = SnapshotAssembler().apply(fetch_latest(console, KEYS, timeout=5.0), trusted=True)
    v0 = stats.learner["version"]
    e0 = int(stats.learner["actors"]["0"]["epoch"])
    # Well-formed batches the learner's state refuses (not its decoder): sent as they are.
    huge = rows(4)
    huge.r[:] = 1.7e308
    for key, payload, reason in (
        (KEYS.transitions(0), batch(0, e0, 2**62, rows(4)), "seq_window"),
        (KEYS.transitions(9), batch(9, 0, 0, huge), "reward_bound"),
        (KEYS.transitions(1), batch(1, 2**62, 0, rows(2)), "epoch_window"),
    ):
        thrower.put(key, payload)
        thrower.rejected[reason] += 1
        thrower.sent["transitions"] += 1
    t1 = time.monotonic()

    @fuzz(100)
    @given(hostile(shape))
    def round2(cases):
        for kind, payload, pick in cases:
            if kind in ("transitions", "control", "feedback", "pair_feedback", "potential"):
                thrower.throw(kind, payload, key_for(kind, payload, pick))

    round2()

    diff: list = []

    def counted() -> bool:
        rej = Counter(stats.learner.get("rejected") or {})
        orej = Counter(op().get("rejected") or {})
        for reason in FLOOD_OUTCOMES:  # the flood's, counted below
            orej.pop(reason, None)
        diff[:] = [rej, thrower.rejected, orej, thrower.op_rejected]
        return rej == thrower.rejected and orej == thrower.op_rejected

    stats.wait(counted, 60, lambda: f"every reject counted (got, expected) {diff}", procs)
    q1 = SnapshotAssembler().apply(fetch_latest(console, KEYS, timeout=5.0), trusted=True)
    assert np.isfinite(q0).all() and np.array_equal(q0, q1), "rejected input changed Q"
    assert stats.learner["version"] == v0
    paused_gap = stats.max_gap(t1)
    loop_paused = stats.max_loop_gap(t1, time.monotonic())

    say(KEYS.control("resume"), codec.encode_control(m.Resume(1, "fuzz-console")))
    moved = (applied(stats, 0), applied(stats, 1))
    stats.wait(lambda: applied(stats, 0) > moved[0] and applied(stats, 1) > moved[1], 30,
               "the actors after resume", procs)  # fmt: skip
    opstats = op()
    accepted = int(opstats.get("accepted", {}).get("feedback", 0))
    limited = int(opstats.get("rejected", {}).get("rate_limited", 0))
    # Feedback within the rate is credited, or refused when the actor's recent decisions
    # were all credited already (no_history): either way, decided by the learner's state.
    unhistoried = int(opstats.get("rejected", {}).get("no_history", 0))
    assert accepted + unhistoried + limited == flood and 0 < limited < flood, opstats
    total = sum(thrower.sent.values()) + flood
    print(
        f"fuzz: {total:,} hostile messages to the live fleet ({dict(thrower.sent)}); learner "
        f"stats gap: baseline {baseline:.2f} s, fuzzing {during:.2f} s, paused "
        f"{paused_gap:.2f} s; the loop's longest turn: fuzzing {loop_during:.3f} s, paused "
        f"{loop_paused:.3f} s; flood: {accepted} accepted, {limited} rate_limited"
    )
    # No stall over 1 s: the longest turn of the learner's loop, which it measures itself
    # (stats' loop_gap_s); policy tests run in slices between its turns. Stats arrival gaps
    # also include delivery to this process and its own scheduling (0.5-2.2 s without the
    # fuzzer at load 12-24 here): they are bounded by the gaps measured before the fuzzer.
    held = [x for x in procs.log("up").splitlines() if "loop held" in x]  # loop_watch.py
    assert loop_during <= 1.0 and loop_paused <= 1.0, (loop_during, loop_paused, held)
    bound = max(5.0, 3 * baseline)
    assert during <= bound and paused_gap <= bound, (during, paused_gap, bound)

    os.kill(up.pid, signal.SIGTERM)
    assert procs.wait(up, 90) == 130, procs.log("up")[-3000:]
    assert procs.wait(rec, 60) == 0, procs.log("record")[-3000:]
    log = procs.log("up")
    assert "Traceback" not in log and "restarting" not in log, log[-3000:]
    assert "ignored" in log and "malformed learner stats" in log  # the launcher counted them
    rlog = procs.log("record")
    assert "Traceback" not in rlog and "recorder: ignored" in rlog, rlog[-3000:]
    import json

    summary = json.loads((tmp_path / "learner.json").read_text())
    assert Counter(summary["rejected"]) == thrower.rejected
    assert summary["duplicates"] == 0 and summary["gaps"] == 0
    for i in (0, 1):
        got = summary["actors"][str(i)]
        # At least what its newest stats the test saw said it had sent: an actor sends on
        # after those until the learner stops, and its last stats may not reach the test
        # (5,774 applied against 5,732 in those, here, loaded). With 0 gaps and 0
        # duplicates every applied seq below the newest was applied once.
        assert got["duplicates"] == 0 and got["batches"] >= stats.actors[i]["sent_batches"], i
    assert total >= 500
