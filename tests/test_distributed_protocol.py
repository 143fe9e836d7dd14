"""The wire protocol: round trips, exact snapshot deltas, rejections by reason, dedup."""

import msgpack
import numpy as np
import pytest

from fleet_wire.protocol import (
    REJECT_REASONS,
    Keys,
    SnapshotMessage,
    TransitionBatch,
    WireError,
    decode_snapshot,
    decode_transitions,
    encode_snapshot,
    encode_transitions,
)
from fleet_wire.snapshots import SnapshotAssembler, SnapshotDiffer
from gpp.params import ParamError
from gpp.transitions import SCHEMA, Transitions
from learner_service.dedup import SequenceTracker

S, A = 50, 4


def batch(n=8, seed=0) -> Transitions:
    rng = np.random.default_rng(seed)
    ended = np.zeros(n, bool)
    ended[[1, 5]] = True
    return Transitions(
        episode=np.arange(n) // 2,
        step=np.arange(n) % 2,
        s=rng.integers(0, S, n),
        a=rng.integers(0, A, n),
        r=rng.normal(size=n),
        k=rng.integers(1, 5, n),
        s2=rng.integers(0, S, n),
        terminated=ended,
        truncated=np.zeros(n, bool),
        greedy=rng.random(n) < 0.5,
    )


def message(b=None, **kw) -> TransitionBatch:
    b = batch() if b is None else b
    args = dict(actor=3, epoch=1, seq=7, batch=b, version=5, newest=6)
    args.update(kw)
    n_end = int(b.ended.sum())
    return TransitionBatch(
        **args, lengths=np.arange(1, n_end + 1), returns=np.ones(n_end), sync=False
    )


def raw(msg: TransitionBatch) -> dict:
    return msgpack.unpackb(encode_transitions(msg), raw=False)


def reason(payload: bytes) -> str:
    with pytest.raises(WireError) as e:
        decode_transitions(payload, S, A)
    assert "\n" not in str(e.value)
    return e.value.reason


def test_transitions_round_trip_exactly():
    b = batch()
    out = decode_transitions(encode_transitions(message(b)), S, A)
    assert (out.actor, out.epoch, out.seq, out.version, out.newest) == (3, 1, 7, 5, 6)
    for name, dt in SCHEMA.items():
        got = getattr(out.batch, name)
        assert got.dtype == dt and np.array_equal(got, getattr(b, name))
    assert out.episodes == 2 and list(out.lengths) == [1, 2]


def test_wire_is_packed_buffers_not_objects():
    fields = raw(message())["fields"]
    assert all(isinstance(v[1], bytes) for v in fields.values())
    per_row = sum(dt.itemsize for dt in SCHEMA.values())
    assert len(encode_transitions(message(batch(1024)))) < 1024 * per_row + 1024


def mutate(fn) -> bytes:
    d = raw(message())
    fn(d)
    return msgpack.packb(d, use_bin_type=True)


def test_rejections_have_reasons():
    good = encode_transitions(message())
    assert reason(good[: len(good) // 2]) == "undecodable"
    assert reason(b"\x00\x01garbage") == "undecodable"
    assert reason(msgpack.packb([1, 2])) == "undecodable"
    assert reason(mutate(lambda d: d.update(schema=99))) == "schema"
    assert reason(mutate(lambda d: d.pop("schema"))) == "schema"
    assert reason(mutate(lambda d: d.update(kind="snapshot"))) == "kind"
    assert reason(mutate(lambda d: d.update(seq=-1))) == "header"
    assert reason(mutate(lambda d: d["fields"].pop("r"))) == "fields"
    assert reason(mutate(lambda d: d["fields"].update(extra=["<f8", b""]))) == "fields"

    def wrong_dtype(d):
        d["fields"]["s"] = ["<i4", np.zeros(8, np.int32).tobytes()]

    assert reason(mutate(wrong_dtype)) == "dtype"

    def truncated(d):
        d["fields"]["r"][1] = d["fields"]["r"][1][:-3]

    assert reason(mutate(truncated)) == "length"

    def short(d):
        d["fields"]["a"][1] = d["fields"]["a"][1][:-4]

    assert reason(mutate(short)) == "length"
    b = batch()
    b.r[2] = np.nan
    assert reason(encode_transitions(message(b))) == "nonfinite"
    b = batch()
    b.r[0] = np.inf
    assert reason(encode_transitions(message(b))) == "nonfinite"
    b = batch()
    b.s2[3] = S
    assert reason(encode_transitions(message(b))) == "state_range"
    b = batch()
    b.s[0] = -1
    assert reason(encode_transitions(message(b))) == "state_range"
    b = batch()
    b.a[0] = A
    assert reason(encode_transitions(message(b))) == "action_range"
    b = batch()
    b.k[0] = -2
    assert reason(encode_transitions(message(b))) == "value_range"
    bad = message()  # more finished episodes than ended rows
    bad.lengths = np.concatenate([bad.lengths, bad.lengths])
    bad.returns = np.concatenate([bad.returns, bad.returns])
    assert reason(encode_transitions(bad)) == "finished"
    fewer = message()  # fewer is fine: an ended row need not end an episode (rollout_pi)
    fewer.lengths, fewer.returns = fewer.lengths[:1], fewer.returns[:1]
    assert decode_transitions(encode_transitions(fewer), S, A).episodes == 1
    assert set(REJECT_REASONS) >= {"undecodable", "schema", "dtype", "length", "nonfinite"}


def test_snapshot_deltas_rebuild_the_table_exactly():
    rng = np.random.default_rng(1)
    q = np.zeros((S, A))
    differ, asm = SnapshotDiffer((S, A)), SnapshotAssembler()
    reply = decode_snapshot(encode_snapshot(differ.reply(q, 0, config={"problem": "vrp"})))
    assert reply.config == {"problem": "vrp"}
    assert np.array_equal(asm.apply(reply), q)
    kinds = []
    for v in range(1, 30):
        idx = rng.integers(0, S * A, 3 if v < 20 else S * A)
        q.reshape(-1)[idx] += rng.normal(size=len(idx)) / 3
        msg = decode_snapshot(encode_snapshot(differ.broadcast(q, v, acks=[(3, 1, v)])), (S, A))
        kinds.append(msg.is_delta)
        if v % 7 == 3 and msg.is_delta:
            continue  # dropped by a latest-wins channel: the next link asks for a resync
        got = asm.apply(msg)
        if got is None:
            assert asm.needs_resync and asm.missed_links > 0
            got = asm.apply(decode_snapshot(encode_snapshot(differ.reply(q, v))), trusted=True)
        assert got is not None and got.tobytes() == q.tobytes() and asm.version == v
    assert any(kinds) and not all(kinds)  # links while small, full keyframes when not
    assert msg.acks == [(3, 1, 29)]


def test_delta_against_an_unknown_keyframe_asks_for_a_resync():
    q = np.zeros((S, A))
    differ, asm = SnapshotDiffer((S, A)), SnapshotAssembler()
    differ.broadcast(q, 0)
    q[0, 0] = 1.0
    delta = decode_snapshot(encode_snapshot(differ.broadcast(q, 1)))
    assert delta.is_delta and asm.apply(delta) is None and asm.needs_resync
    assert np.array_equal(asm.apply(decode_snapshot(encode_snapshot(differ.reply(q, 1)))), q)
    assert not asm.needs_resync


def test_snapshot_rejections():
    good = encode_snapshot(SnapshotMessage(2, 2, (S, A), np.zeros((S, A))))
    with pytest.raises(WireError, match="length"):
        decode_snapshot(good, (S + 1, A))
    bad = np.zeros((S, A))
    bad[1, 1] = np.nan
    with pytest.raises(WireError) as e:
        decode_snapshot(encode_snapshot(SnapshotMessage(2, 2, (S, A), bad)))
    assert e.value.reason == "nonfinite"
    d = msgpack.unpackb(good)
    d["q"][1] = d["q"][1][:-1]
    with pytest.raises(WireError) as e:
        decode_snapshot(msgpack.packb(d))
    assert e.value.reason == "length"


def test_dedup_counts_duplicates_and_gaps():
    t = SequenceTracker()
    assert [t.observe(1, 0, s) for s in (0, 1, 1, 3, 0, 2, 5)] == [
        True,
        True,
        False,
        True,
        False,
        True,
        True,
    ]
    assert t.duplicates == 2 and t.gaps == 1 and t.ack(1, 0) == 3
    assert t.observe(1, 1, 0)  # a new epoch starts its own sequence
    assert t.acks() == [(1, 1, 0)]
    u = SequenceTracker()
    u.load_state_dict(t.state_dict())
    assert u.gaps == 1 and u.duplicates == 2 and not u.observe(1, 0, 5)


def test_keys_are_spelled_in_one_place():
    k = Keys("exp-1")
    assert k.transitions(4) == "gpp/exp-1/transitions/4"
    assert k.policy == "gpp/exp-1/policy" and k.policy_latest == "gpp/exp-1/policy/latest"
    assert k.stats("actor", 4) == "gpp/exp-1/stats/actor/4"
    assert k.alive("learner", 0) == "gpp/exp-1/alive/learner/0"
    assert k.control("stop") == "gpp/exp-1/control/stop"
    assert k.human_all == "gpp/exp-1/human/**"
    assert k.actor_of("gpp/exp-1/transitions/12") == 12
    for bad in ("a/b", "*", "", "x$y"):
        with pytest.raises(ParamError):
            Keys(bad)
