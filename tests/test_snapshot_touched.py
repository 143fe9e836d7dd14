"""Links from the entries the learner touched are the links of a full comparison: the
learner compares only what it wrote since the last broadcast (issue 12: the full
comparison of a 4M-entry table was a third of the learner's time)."""

import numpy as np

from fleet_wire.snapshots import SnapshotDiffer
from gpp.learning.tables import DenseTable
from learner_service.guards import GuardedTable


def messages(track: bool, steps: int = 60):
    rng = np.random.default_rng(0)
    S, A = 400, 6
    table = GuardedTable(DenseTable(S, A))
    differ = SnapshotDiffer((S, A), delta_share=0.3)
    out = []
    last = np.zeros((S, A))  # the table as last broadcast
    for v in range(1, steps + 1):
        n = int(rng.integers(0, 60))
        s, a = rng.integers(0, S, n), rng.integers(0, A, n)
        delta = rng.standard_normal(n)
        delta[rng.random(n) < 0.2] = 0.0  # writes that change nothing
        table.add(s, a, delta)
        if v % 7 == 0:  # an entry put back to its value at the last broadcast
            table.assign(s[:1], a[:1], last[s[:1], a[:1]])
        if v == 40:
            table.load(np.zeros((S, A)))  # a bulk write: tracking falls back to "unknown"
        touched = table.touched() if track else None
        msg = differ.broadcast(table.view(), v, touched)
        last = table.view().copy()
        out.append((msg.version, msg.base, msg.prev, msg.index, msg.values, msg.q, msg.q_keys))
        if v % 11 == 0:
            reply = differ.reply(table.view(), v)
            out.append(("reply", reply.version, reply.base, reply.q_keys, reply.q_values))
    return out, differ


def test_tracked_deltas_equal_full_comparison():
    tracked, d1 = messages(True)
    full, d2 = messages(False)
    assert d1.delta_sent == d2.delta_sent > 10 and d1.full_sent == d2.full_sent > 1
    for x, y in zip(tracked, full, strict=True):
        for p, q in zip(x, y, strict=True):
            if isinstance(p, np.ndarray) or isinstance(q, np.ndarray):
                np.testing.assert_array_equal(p, q)
            else:
                assert p == q


def test_touched_gives_up_past_a_quarter_of_the_table():
    table = GuardedTable(DenseTable(10, 4))
    table.add(np.arange(11) % 10, np.zeros(11, np.int64), np.ones(11))
    assert table.touched() is None  # 11 writes > 40 // 4
    table.add(np.array([1]), np.array([2]), np.ones(1))
    assert table.touched().tolist() == [6]


def test_in_place_assembly_rebuilds_every_table():
    """The actor's assembler applies each link to one working table: every table it
    returns equals the learner's at that version; a skipped link is recovered by a reply."""
    from fleet_wire.snapshots import SnapshotAssembler

    rng = np.random.default_rng(1)
    S, A = 300, 5
    table = GuardedTable(DenseTable(S, A))
    differ = SnapshotDiffer((S, A), delta_share=0.2, keyframe_ratio=1.0)
    plain, fast = SnapshotAssembler(), SnapshotAssembler(in_place=True)
    for v in range(1, 80):
        n = int(rng.integers(1, 40))
        table.add(rng.integers(0, S, n), rng.integers(0, A, n), rng.standard_normal(n))
        msg = differ.broadcast(table.view(), v, table.touched())
        msg.learner_id = 7
        if rng.random() < 0.2 and msg.is_delta:
            continue  # a skipped message (latest-wins channel)
        a, b = plain.apply(msg), fast.apply(msg)
        if a is None:  # missed a link: the learner's reply is the chain's head
            assert plain.needs_resync and fast.needs_resync
            reply = differ.reply(table.view(), v, learner_id=7)
            a, b = plain.apply(reply, trusted=True), fast.apply(reply, trusted=True)
        np.testing.assert_array_equal(a, table.view())
        np.testing.assert_array_equal(b, table.view())
    assert plain.missed_links > 0 and plain.links > 0
    assert differ.full_sent > 1  # keyframes changed on the way
