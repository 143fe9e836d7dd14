"""The receivers behind the decoders, in-process, under the fuzzer of test_fuzz_decoders.py.

- the learner's ingest (``LearnerService._apply``, the call its loop makes per sample):
  forged ids, epochs, seqs (2**62), rewards (1.7e308), keys ('²', 5,000 digits) and
  mutated batches between the batches of a real actor stream;
- the learner's operator input (``OperatorInput.handle``) with mutated control and human
  messages, and its rate limit;
- the actor's snapshot assembler with forged versions, bases, learner ids and finals;
- the launcher's progress line and the recorder's handlers with mutated messages.

Properties: nothing but a counted rejection comes out (no exception; the learner's catch-
all ``apply_error`` never fires, which would mean a decoder let through something its
handler could not take); a rejected message leaves Q bit for bit as it was and adds exactly
one to one reason's counter (or to the duplicates); Q is always finite and within its
bound; the real actor's every batch is applied exactly once whatever came in between.
"""

from __future__ import annotations

import math
from collections import Counter

import msgpack
import numpy as np
import pytest
import rerun as rr
import zenoh
from hypothesis import example, given
from hypothesis import strategies as st
from test_fuzz_decoders import fuzz, mutated, rows, unpack

from fleet.launcher import progress_fields
from fleet_wire import codec
from fleet_wire import messages as m
from fleet_wire.protocol import Keys, WireError
from fleet_wire.snapshots import VERSION_WINDOW, SnapshotAssembler
from gpp.train import build_learner, make_config, make_problem
from learner_service.rate_limit import RateLimit
from learner_service.service import LearnerService, LearnerSettings

RUN = "fuzzrx"
KEYS = Keys(RUN)


def make_service(**settings) -> LearnerService:
    config = make_config(
        {"problem": "vrp", "overrides": {"n": 2, "m": 2}, "learner": "smdp_q", "episodes": 10**9}
    )
    problem = make_problem(config.problem, config.overrides)
    learner = build_learner(config, problem, problem.n_states, problem.n_actions)
    s = LearnerSettings(run=RUN, test_episodes=5, quiet=True, **settings)
    return LearnerService(config, problem, learner, s, session=None)


# -- the learner's ingest --------------------------------------------------------------------
class Stream:
    """A real actor (id 0, epoch 0) whose batches go in between the hostile ones."""

    def __init__(self, svc: LearnerService):
        self.svc, self.seq = svc, 0
        self.rng = np.random.default_rng(7)

    def next(self) -> bool:
        b, lengths, returns = rows(self.rng, 8, (self.svc.S, self.svc.A))
        payload = codec.encode_transitions(
            m.TransitionBatch(0, 0, self.seq, b, 0, 0, lengths, returns)
        )
        self.seq += 1
        return self.svc._apply(KEYS.transitions(0), payload)[0]


@pytest.fixture(scope="module")
def ingest():
    svc = make_service()
    stream = Stream(svc)
    assert stream.next()
    return svc, stream


FORGED_IDS = [1, 2, 3, 1000, 10**9, 2**32 - 1]
TAILS = ["\u00b2", "9" * 5000, "x", "-1", "01", "4294967296"]


@st.composite
def forged_batch(draw, shape) -> tuple[str, bytes]:
    """A well-formed batch with adversarial tags or values, on its own or another key."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    b, lengths, returns = rows(rng, draw(st.integers(0, 6)), shape)
    actor = draw(st.sampled_from([0, *FORGED_IDS]))
    if actor == 0:  # the real actor's id: only tags that must be refused
        epoch, seq = draw(st.sampled_from([(0, 2**62), (0, 2**40), (2**62, 0), (2**40, 5)]))
    else:
        epoch = draw(st.sampled_from([0, 1, 3, 1023, 1024, 2**62]))
        seq = draw(st.sampled_from([0, 1, 2, 65535, 65536, 2**62, 2**63 - 1]))
    r = draw(st.sampled_from([None, 1.7e308, -1.7e308, 1e6 + 1, 1e6]))
    if r is not None and len(b):
        b.r[draw(st.integers(0, len(b) - 1))] = r
    if len(returns) and draw(st.booleans()):
        returns[0] = 1.7e308
    key = draw(st.sampled_from([actor, actor, actor + 1, *TAILS]))
    payload = codec.encode_transitions(
        m.TransitionBatch(actor, epoch, seq, b, int(draw(st.sampled_from([0, -1, 2**62]))),
                          0, lengths, returns)
    )  # fmt: skip
    tail = str(key)
    return f"gpp/{RUN}/transitions/{tail}", payload


def snapshot_of(svc):
    return (
        svc.learner.table.view().copy(),
        Counter(svc.rejected),
        svc.tracker.duplicates,
        svc.batches,
    )


def hostile_transitions(shape):
    mutated_on_key = st.tuples(
        st.sampled_from([f"gpp/{RUN}/transitions/{i}" for i in (0, 1, 5)]),
        mutated("transitions", shape).map(lambda c: c[0]),
    )
    return st.lists(st.one_of(forged_batch(shape), mutated_on_key), min_size=1, max_size=5)


_svc = make_service()
SHAPE = (_svc.S, _svc.A)
del _svc


@example(cases=[(f"gpp/{RUN}/transitions/\u00b2", b"\x80")])
@example(cases=[(f"gpp/{RUN}/transitions/" + "9" * 5000, b"\x80")])
@fuzz(400)
@given(cases=hostile_transitions(SHAPE))
def test_hostile_batches_are_counted_and_leave_q_and_the_real_stream_alone(ingest, cases):
    svc, stream = ingest
    for key, payload in cases:
        q0, rej0, dup0, n0 = snapshot_of(svc)
        ok, _ = svc._apply(key, payload)
        q, rej, dup, n = snapshot_of(svc)
        assert np.isfinite(q).all() and np.abs(q).max() <= svc.settings.q_bound
        assert rej["apply_error"] == rej0["apply_error"], "a decoder let a bad batch through"
        if ok:
            assert n == n0 + 1
            continue
        assert np.array_equal(q, q0), (key, rej - rej0)
        assert n == n0 and (sum((rej - rej0).values()), dup - dup0) in ((1, 0), (0, 1))
    applied0 = svc.actors["0"]["batches"]
    assert stream.next(), "the real actor's next batch was not applied"
    assert svc.actors["0"]["batches"] == applied0 + 1 == stream.seq
    assert svc.actors["0"]["duplicates"] == 0 and svc.tracker.gaps_of(0) == 0


# -- the learner's operator input ------------------------------------------------------------
OPERATOR_KINDS = ["control", "feedback", "pair_feedback", "potential"]


@pytest.fixture(scope="module")
def operator():
    svc = make_service(operator_rate=0.0)  # unlimited: every handler is reached
    Stream(svc).next()  # actor 0 has decisions to credit
    svc.operator.handle(
        KEYS.control("autonomy"), codec.encode_control(m.Autonomy(0, "setup", w=1.0)), "control"
    )
    return svc


def operator_key(kind: str, payload: bytes) -> tuple[str, str]:
    if kind != "control":
        return KEYS.human(kind), kind
    try:
        command = msgpack.unpackb(payload, raw=False).get("command")
    except Exception:
        command = None
    command = command if isinstance(command, str) and command in m.CONTROL_TYPES else "pause"
    return KEYS.control(command), "control"


@fuzz(800)
@given(
    case=st.sampled_from(OPERATOR_KINDS).flatmap(
        lambda k: st.tuples(st.just(k), mutated(k, SHAPE).map(lambda c: c[0]))
    )
)
def test_hostile_operator_messages_are_counted_and_rejected_ones_leave_q_alone(operator, case):
    kind, payload = case
    svc = operator
    if kind == "feedback":  # credit the real actor, so that accepted feedback is possible
        try:
            msg = unpack(payload)
        except Exception:  # truncated or flipped: sent as it is
            msg = None
        if isinstance(msg, dict) and msg.get("actor") in (1, 2, 3):
            msg["actor"] = 0
            payload = msgpack.packb(msg)
    key, what = operator_key(kind, payload)
    op = svc.operator
    q0, acc0, rej0 = svc.learner.table.view().copy(), Counter(op.accepted), Counter(op.rejected)
    ok = op.handle(key, payload, what)
    q, acc, rej = svc.learner.table.view(), Counter(op.accepted), Counter(op.rejected)
    assert np.isfinite(q).all()
    assert rej["apply_error"] == 0, "a decoder let through what its handler could not take"
    if ok:
        assert sum((acc - acc0).values()) == 1 and rej == rej0
    else:
        assert np.array_equal(q, q0) and acc == acc0 and sum((rej - rej0).values()) == 1
    assert 0 <= op.state.w <= 1 and len(op.acks) <= 64


# -- the rate limit --------------------------------------------------------------------------
class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def test_a_sender_gets_its_burst_then_its_rate_and_others_are_not_affected():
    clock = Clock()
    lim = RateLimit(10, 20, total_rate=40, total_burst=80, clock=clock)
    assert sum(lim.allow("a") for _ in range(1000)) == 20
    assert lim.allow("b")  # another console still gets through
    clock.t += 1.0
    assert sum(lim.allow("a") for _ in range(1000)) == 10
    assert not RateLimit(0).enabled and all(RateLimit(0).allow("a") for _ in range(100))


def test_rotating_sender_ids_are_bounded_by_the_shared_bucket_and_the_id_cap():
    clock = Clock()
    forgot = []
    lim = RateLimit(10, 20, total_rate=40, total_burst=80, max_senders=8, clock=clock)
    lim.on_forget = forgot.append
    allowed = sum(lim.allow(f"id{i}") for i in range(10_000))
    assert allowed == 8  # one message per id until the cap; then newcomers wait
    assert len(lim) == 8
    clock.t += 10.0  # every tracked id has refilled: the oldest is forgotten for a newcomer
    assert lim.allow("new") and forgot == ["id0"] and len(lim) == 8


@fuzz(200)
@given(
    st.lists(
        st.tuples(st.sampled_from(["a", "b", "c"] + [f"r{i}" for i in range(80)]),
                  st.sampled_from([0.0, 0.0, 0.001, 0.01, 0.1, 0.5, 3.0])),
        min_size=1, max_size=200,
    )
)  # fmt: skip
def test_no_schedule_gets_more_than_burst_plus_rate_times_time(schedule):
    clock = Clock()
    lim = RateLimit(10, 20, total_rate=40, total_burst=80, max_senders=64, clock=clock)
    t0, per = clock.t, Counter()
    for sender, dt in schedule:
        clock.t += dt
        per[sender] += lim.allow(sender)
        assert len(lim) <= 64
    elapsed = clock.t - t0
    assert sum(per.values()) <= 80 + 40 * elapsed + 1e-9
    assert all(v <= 20 + 10 * elapsed + 1e-9 for v in per.values())


def test_the_simulated_human_and_a_clicking_human_fit_under_the_default():
    for period in (0.5, 0.1):  # scripted.py's default --period, and five times faster
        clock = Clock()
        lim = RateLimit(clock=clock)
        got = []
        for _ in range(6000):
            got.append(lim.allow("console-1"))
            clock.t += period
        assert all(got), period


def test_a_flood_of_4000_rewards_from_one_console_is_cut_to_the_burst():
    svc = make_service()  # the default rate
    Stream(svc).next()
    op = svc.operator
    assert op.handle(
        KEYS.control("autonomy"), codec.encode_control(m.Autonomy(0, "c", w=1.0)), "control"
    )
    q0 = svc.learner.table.view().copy()
    for seq in range(1, 4001):
        fb = codec.encode_feedback(m.Feedback(0, 10.0, 1, None, 1.0, seq, "c"))
        op.handle(KEYS.human("feedback"), fb, "feedback")
    accepted = op.accepted["feedback"]
    # The burst (20, one spent on autonomy), plus what refilled while the loop ran.
    assert 19 <= accepted < 4000 - op.rejected["rate_limited"] + 1
    assert accepted + op.rejected["rate_limited"] == 4000
    assert op.acks["c"] == 4000  # refused messages are still acknowledged
    gain = np.abs(svc.learner.table.view() - q0).max()
    assert gain <= 10.0 * accepted + 1e-6 and gain < 1e4


def test_a_console_refused_at_the_sender_cap_is_told_why():
    """64 senders that all sent within the last 2 s fill the learner's tracked ids; a new
    console's message is then refused untracked (no ack, no trace per sender). The stats
    say so in bounded form (a count and the last one refused), and the console reads it
    instead of waiting for an ack that cannot come."""
    svc = make_service()
    op = svc.operator
    for i in range(op.limit.max_senders):
        op.handle(KEYS.control("pause"), codec.encode_control(m.Pause(0, f"busy{i}")), "control")
    assert len(op.limit) == op.limit.max_senders
    fb = codec.encode_feedback(m.Feedback(0, 1.0, 1, None, 1.0, 7, "late-console"))
    assert not op.handle(KEYS.human("feedback"), fb, "feedback")
    stats = op.stats()
    assert "late-console" not in stats["acks"] and "late-console" not in stats["refused"]
    untracked = stats["untracked"]
    assert untracked["count"] == 1 and untracked["max_senders"] == op.limit.max_senders
    assert untracked["last"]["sender"] == "late-console" and untracked["last"]["seq"] == 7
    for i in range(100):  # forged ids: the record stays one entry
        fb = codec.encode_feedback(m.Feedback(0, 1.0, 1, None, 1.0, i, f"forged{i}"))
        op.handle(KEYS.human("feedback"), fb, "feedback")
    assert op.stats()["untracked"]["count"] == 101
    assert op.stats()["untracked"]["last"]["sender"] == "forged99"


# -- the actor's snapshot assembler ----------------------------------------------------------
LEARNER_ID = 12345


@st.composite
def forged_snapshot(draw, shape, version):
    lid = draw(st.sampled_from([LEARNER_ID, LEARNER_ID, LEARNER_ID + 1, 0, 2**63 - 1]))
    v = draw(
        st.sampled_from(
            [version + 1, version + VERSION_WINDOW, version + VERSION_WINDOW + 1, 2**62,
             2**63 - 1, 0, version]
        )
    )  # fmt: skip
    full = draw(st.booleans())
    base = v if full else draw(st.sampled_from([0, version, v - 1 if v else 0]))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    msg = m.SnapshotMessage(
        v, min(base, v), shape,
        q=rng.normal(size=shape) if full or base == v else None,
        index=None if full else np.array([0, 1], np.int32),
        values=None if full else np.array([1e6, -1e6]),
        final=draw(st.booleans()), learner_id=lid,
    )  # fmt: skip
    return codec.encode_snapshot(msg)


@fuzz(300)
@given(st.lists(forged_snapshot(SHAPE, 100), min_size=1, max_size=6))
def test_forged_snapshots_never_move_an_actor_beyond_the_window_or_to_another_learner(payloads):
    asm = SnapshotAssembler(in_place=True)
    q0 = np.zeros(SHAPE)
    real = m.SnapshotMessage(100, 100, SHAPE, q=q0, learner_id=LEARNER_ID)
    asm.apply(codec.decode_snapshot(codec.encode_snapshot(real), SHAPE), trusted=True)
    for payload in payloads:
        try:
            msg = codec.decode_snapshot(payload, SHAPE)
        except WireError:
            continue
        before = asm.version
        asm.apply(msg)
        assert asm.learner_id == LEARNER_ID
        assert asm.version <= before + VERSION_WINDOW
        assert asm.q is None or np.isfinite(asm.q).all()
        if msg.learner_id != LEARNER_ID:
            assert asm.version == before


# -- the launcher and the recorder -----------------------------------------------------------
class Sample:
    """What the recorder's handlers read of a Zenoh sample (payload and key only)."""

    class _Payload:
        def __init__(self, b: bytes):
            self.b = b

        def to_bytes(self) -> bytes:
            return self.b

    def __init__(self, key: str, payload: bytes):
        self.key_expr, self.payload = key, self._Payload(payload)
        self.kind = zenoh.SampleKind.PUT


@pytest.fixture(scope="module")
def recorder():
    from operator_console.recorder import Recorder, Sink

    rr.init("gpp-fuzz", spawn=False)
    rr.memory_recording()  # logged for real, kept in memory
    rec = Recorder(RUN, zenoh.Config(), Sink(), quiet=True)
    rec.config = {"problem": "vrp", "overrides": {"n": 2, "m": 2}, "gamma": 0.99}
    rec.problem = make_problem("vrp", {"n": 2, "m": 2})
    rec.q = np.zeros(SHAPE)
    return rec


RECORDED = {
    "stats": lambda r: r._on_stats,
    "snapshot": lambda r: r._on_policy,
    "transitions": lambda r: r._on_transitions,
    "control": lambda r: r._on_control,
    "feedback": lambda r: r._on_human,
    "pair_feedback": lambda r: r._on_human,
    "potential": lambda r: r._on_human,
}


def recorder_key(kind: str, payload: bytes) -> str:
    if kind == "stats":
        return KEYS.stats("learner", 0)
    if kind == "snapshot":
        return KEYS.policy
    if kind == "transitions":
        return KEYS.transitions(1)
    return operator_key(kind, payload)[0]


def _none_in_rejected() -> bytes:
    from test_fuzz_decoders import LEARNER_STATS

    values = {**LEARNER_STATS, "rejected": {"header": None}}
    return codec.encode_stats(m.Stats("learner", 0, 1, values))


# Found by this fuzzer: a None among the learner's 'rejected' counts raised TypeError out of
# the recorder's loop (fixed in operator_console/recorder.py).
@example(case=("stats", _none_in_rejected()))
@fuzz(800)
@given(
    case=st.sampled_from(sorted(RECORDED)).flatmap(
        lambda k: st.tuples(st.just(k), mutated(k, SHAPE).map(lambda c: c[0]))
    )
)
def test_the_recorder_and_the_launcher_take_anything_decoded(recorder, case, monkeypatch):
    kind, payload = case
    # A resync query would need a session: the recorder asks only on a version jump.
    monkeypatch.setattr(recorder, "_fetch_config", lambda timeout=1.0: False)
    handler = RECORDED[kind](recorder)
    try:
        handler(Sample(recorder_key(kind, payload), payload))
    except WireError:
        pass
    if kind == "stats":
        try:
            st_ = codec.decode_stats(payload)
        except WireError:
            return
        fields = progress_fields(st_.values)
        if fields is not None:
            # The one text field is the baseline's name, from a fixed set (not the sender's).
            assert fields.pop("baseline") in ("greedy", "greedy_interrupt")
            assert all(
                v is None or (isinstance(v, int | float) and math.isfinite(v))
                for v in fields.values()
            )
