"""Forged policy snapshots: version jumps and other learners' messages change nothing.

Messages are encoded and decoded as on the wire; the live version with a learner and an
actor process is tests/test_hostile_fleet.py.
"""

import numpy as np

from fleet_wire.protocol import SnapshotMessage, decode_snapshot, encode_snapshot
from fleet_wire.snapshots import VERSION_WINDOW, SnapshotAssembler, SnapshotDiffer

S, A = 20, 3
LEARNER = 123456789


def wire(msg: SnapshotMessage) -> SnapshotMessage:
    return decode_snapshot(encode_snapshot(msg), (S, A))


def real_stream(differ, q, versions, rng):
    for v in versions:
        q.reshape(-1)[rng.integers(0, S * A, 2)] += 1.0
        yield wire(differ.broadcast(q, v, learner_id=LEARNER))


def test_a_forged_far_version_does_not_freeze_the_actor():
    rng = np.random.default_rng(0)
    q = np.zeros((S, A))
    differ, asm = SnapshotDiffer((S, A)), SnapshotAssembler()
    assert asm.apply(wire(differ.reply(q, 0, learner_id=LEARNER))) is not None
    for msg in real_stream(differ, q, range(1, 10), rng):
        assert asm.apply(msg) is not None
    forged = wire(SnapshotMessage(2**62, 2**62, (S, A), np.full((S, A), 9.0), learner_id=LEARNER))
    assert asm.apply(forged) is None and asm.rejected["version_jump"] == 1
    assert asm.needs_resync  # the caller asks the learner which version is real
    reply = wire(differ.reply(q, 9, learner_id=LEARNER))
    assert asm.apply(reply, trusted=True) is None and not asm.needs_resync
    for msg in real_stream(differ, q, range(10, 20), rng):
        assert asm.apply(msg) is not None and asm.version == msg.version
    assert np.array_equal(asm.q, q)


def test_a_real_long_jump_is_adopted_through_the_learner_s_reply():
    q = np.zeros((S, A))
    differ, asm = SnapshotDiffer((S, A)), SnapshotAssembler()
    asm.apply(wire(differ.reply(q, 0, learner_id=LEARNER)))
    q[0, 0] = 5.0
    far = VERSION_WINDOW + 10
    assert asm.apply(wire(differ.broadcast(q, far, learner_id=LEARNER))) is None
    got = asm.apply(wire(differ.reply(q, far, learner_id=LEARNER)), trusted=True)
    assert got is not None and asm.version == far and np.array_equal(got, q)


def test_another_learner_s_snapshots_and_final_are_refused():
    q = np.zeros((S, A))
    differ, asm = SnapshotDiffer((S, A)), SnapshotAssembler()
    asm.apply(wire(differ.reply(q, 0, learner_id=LEARNER)))
    other = SnapshotMessage(1, 1, (S, A), np.ones((S, A)), final=True, learner_id=LEARNER + 1)
    assert asm.vet(wire(other)) == "foreign_learner"
    assert asm.apply(wire(other)) is None and asm.rejected["foreign_learner"] == 1
    assert asm.version == 0 and np.array_equal(asm.q, q)
