"""Snapshots as a chain of links with keyframes (issue 12), dense and sparse.

Unit tests run the differ and the assembler through the real codec; the last test follows
a real learner's chain over Zenoh, drops links on purpose, recovers each by a query, and
ends on the learner's final table bit for bit, while a forger's corrupt and forged links
are refused or overwritten.
"""

import json
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from fleet_wire.protocol import SnapshotMessage, WireError, decode_snapshot, encode_snapshot
from fleet_wire.snapshots import SnapshotAssembler, SnapshotBudget, SnapshotDiffer
from gpp.learning.sparse import SparseQ, SparseTable
from gpp.learning.tables import DenseTable
from learner_service.guards import GuardedTable

sys.path.insert(0, str(Path(__file__).resolve().parent))
from procs import free_port  # noqa: E402

LEARNER = 42


def wire(msg, shape=None):
    return decode_snapshot(encode_snapshot(msg), shape)


def run_chain(table, differ, asm, rng, steps, drop=0.0, writes=30):
    """Write, broadcast, deliver (dropping links at rate ``drop``), resync by reply."""
    S, A = table.n_states, table.n_actions
    sizes = []
    for v in range(1, steps + 1):
        table.add(rng.integers(0, S, writes), rng.integers(0, A, writes), rng.normal(size=writes))
        msg = wire(differ.broadcast(table.view(), v, table.touched(), learner_id=LEARNER))
        sizes.append(len(msg.index) if msg.is_delta else -1)
        if msg.is_delta and rng.random() < drop:
            continue
        if asm.apply(msg) is None:
            assert asm.needs_resync
            asm.apply(wire(differ.reply(table.view(), v, learner_id=LEARNER)), trusted=True)
        assert asm.version == v
        np.testing.assert_array_equal(np.asarray(asm.q), np.asarray(table.view()))
    return sizes


def test_links_stay_the_size_of_one_period_as_the_table_fills():
    rng = np.random.default_rng(0)
    S, A = 5000, 4
    table, differ = GuardedTable(DenseTable(S, A)), SnapshotDiffer((S, A))
    asm = SnapshotAssembler(in_place=True)
    sizes = run_chain(table, differ, asm, rng, 300)
    links = [n for n in sizes if n >= 0]
    # Against the keyframe a delta would hold every entry written since it (thousands by
    # the end); a link holds at most one period's 30 writes.
    assert len(links) > 250 and max(links) <= 30
    assert asm.links == len(links) and asm.missed_links == 0


def test_dense_chain_with_dropped_links_recovers_by_reply():
    rng = np.random.default_rng(1)
    S, A = 400, 5
    table = GuardedTable(DenseTable(S, A))
    differ = SnapshotDiffer((S, A), keyframe_ratio=1.0)
    asm = SnapshotAssembler(in_place=True)
    run_chain(table, differ, asm, rng, 200, drop=0.1)
    assert asm.missed_links > 5 and differ.full_sent > 2  # periodic keyframes too


def test_early_keyframes_travel_sparse_and_rebuild_dense():
    S, A = 10_000, 10
    q = np.zeros((S, A))
    q[3, 4], q[9_999, 9] = 1.5, -2.0
    msg = SnapshotDiffer((S, A)).broadcast(q, 0)
    assert msg.q is None and msg.q_keys.tolist() == [34, 99_999]
    payload = encode_snapshot(msg)
    assert len(payload) < 2_000 < q.nbytes  # 800 kB dense
    got = SnapshotAssembler().apply(decode_snapshot(payload))
    assert isinstance(got, np.ndarray) and got.tobytes() == q.tobytes()


def test_sparse_table_too_large_to_make_dense_is_broadcast_and_adopted():
    """A 10**9 x 8 sparse table (64 GB dense) as keyframe and links; the actor holds a
    SparseQ whose rows equal the learner's."""
    rng = np.random.default_rng(2)
    S, A = 10**9, 8
    table = GuardedTable(SparseTable(S, A, init=-1.0))
    differ = SnapshotDiffer((S, A), init=-1.0)
    asm = SnapshotAssembler(in_place=True)
    hot = rng.integers(0, S, 500)  # the visited states
    # Stored entries to start from (a link must be under half the keyframe to be sent).
    keys = np.unique(rng.integers(0, S * A, 5000))
    table.load_items(keys, np.full(len(keys), 0.5))
    for v in range(60):
        s = rng.choice(hot, 40)
        table.add(s, rng.integers(0, A, 40), rng.normal(size=40))
        msg = wire(differ.broadcast(table.view(), v, table.touched(), learner_id=LEARNER), (S, A))
        assert (v == 0) == (not msg.is_delta)
        q = asm.apply(msg)
        assert isinstance(q, SparseQ) and asm.version == v
        probe = np.concatenate([hot[:50], rng.integers(0, S, 20)])
        np.testing.assert_array_equal(q[probe], table.view()[probe])
    assert asm.links == 59 and differ.full_sent == 1


def test_sparse_fallback_compare_and_bulk_load_start_a_new_chain():
    rng = np.random.default_rng(3)
    S, A = 1000, 4
    t = SparseTable(S, A)  # unguarded: no touched tracking, the differ compares
    differ, asm = SnapshotDiffer((S, A)), SnapshotAssembler()
    t.load_items(np.arange(0, 4000, 2), np.ones(2000))
    for v in range(1, 20):
        t.add(rng.integers(0, S, 20), rng.integers(0, A, 20), rng.normal(size=20))
        if v == 10:  # entries removed
            t.load_items(np.arange(1, 4000, 2), np.full(2000, 2.0))
        msg = wire(differ.broadcast(t.view(), v))
        assert msg.is_delta != (v in (1, 10))
        np.testing.assert_array_equal(asm.apply(msg), t.dense())


@pytest.mark.parametrize(
    "corrupt, reason",
    [
        (lambda d: d.update(index=["<i4", np.array([7, 3], "<i4").tobytes()]), "value_range"),
        (lambda d: d.update(index=["<i4", np.array([3, 3], "<i4").tobytes()]), "value_range"),
        (lambda d: d.update(index=["<i4", np.array([1, 10**6], "<i4").tobytes()]), "value_range"),
        (lambda d: d.update(values=["<f8", np.array([np.nan, 0], "<f8").tobytes()]), "nonfinite"),
        (lambda d: d.update(values=["<f8", b"\0" * 8]), "length"),
        (lambda d: d.update(prev=99), "header"),
        (lambda d: d.update(prev=d["version"]), "header"),
        (lambda d: d.update(index=["<i8", b"\0" * 16]), "dtype"),
    ],
)
def test_corrupt_links_are_refused_with_a_reason(corrupt, reason):
    S, A = 100, 4
    q = np.zeros((S, A))
    differ, asm = SnapshotDiffer((S, A)), SnapshotAssembler()
    asm.apply(wire(differ.broadcast(q, 0, learner_id=LEARNER)))
    q[0, 1] = q[1, 2] = 1.0
    d = msgpack.unpackb(encode_snapshot(differ.broadcast(q, 1, learner_id=LEARNER)))
    corrupt(d)
    with pytest.raises(WireError) as e:
        decode_snapshot(msgpack.packb(d), (S, A))
    assert e.value.reason == reason
    assert asm.version == 0  # what it held is unchanged


def test_a_forged_link_is_overwritten_at_the_next_real_link():
    S, A = 50, 3
    q = np.zeros((S, A))
    differ, asm = SnapshotDiffer((S, A)), SnapshotAssembler(in_place=True)
    asm.apply(wire(differ.broadcast(q, 0, learner_id=LEARNER)))
    # A forger who copied learner_id and the head: indistinguishable, adopted ...
    forged = SnapshotMessage(1, 0, (S, A), None, np.array([0]), np.array([1e9]), prev=0)
    forged.learner_id = LEARNER
    assert asm.apply(wire(forged)) is not None and asm.q[0, 0] == 1e9
    # ... until the learner's next link, whose prev is the real head, not the forgery.
    q[2, 2] = 3.0
    assert asm.apply(wire(differ.broadcast(q, 2, learner_id=LEARNER))) is None
    assert asm.needs_resync and asm.missed_links == 1
    got = asm.apply(wire(differ.reply(q, 2, learner_id=LEARNER)), trusted=True)
    assert got.tobytes() == q.tobytes()


def test_snapshot_budget_reports_once_per_doubling_with_the_fix():
    budget = SnapshotBudget(1000)
    key = SnapshotMessage(1, 1, (10, 10), np.zeros((10, 10)))
    link = SnapshotMessage(2, 1, (10, 10), None, np.arange(5), np.zeros(5), prev=1)
    assert budget.note(900, key) is None
    w = budget.note(1500, key)
    assert "keyframe" in w and "table=sparse" in w and "--snapshot-budget-mib" in w
    assert budget.note(2000, key) is None  # not doubled yet
    w = budget.note(3500, link)
    assert "link" in w and "--snapshot-every" in w
    st = budget.stats()
    assert st["snapshot_over_budget"] == 3 and st["snapshot_largest_bytes"] == 3500
    # A sparse keyframe is told a coarser state or a larger budget, not table=sparse
    # (the 10M-entry sparse table's learner was told to use table=sparse).
    sparse = SnapshotMessage(3, 3, (10, 10), None, q_keys=np.arange(5), q_values=np.zeros(5))
    w = budget.note(8000, sparse)
    assert "keyframe" in w and "table=sparse" not in w and "coarser state" in w


def test_a_real_learner_s_chain_with_dropped_links_ends_on_its_final_table(procs, tmp_path):
    from test_distributed_fleet import VRP22, actor_args, client, learner_args

    from fleet_wire.adapters import fetch_latest
    from fleet_wire.protocol import Keys
    from gpp.train import load_checkpoint

    port, run = free_port(), "chain"
    keys = Keys(run)
    learner = procs.start(
        "learner",
        *learner_args(run, port, tmp_path, "--episodes", "60000", "--batch", "64", *VRP22),
    )
    session = client(port)
    try:
        sub = session.declare_subscriber(keys.policy, zenoh.handlers.FifoChannel(100_000))
        deadline = time.monotonic() + 60
        while (reply := fetch_latest(session, keys, timeout=0.5)) is None:
            assert time.monotonic() < deadline and learner.poll() is None, procs.log("learner")
        asm = SnapshotAssembler(in_place=True)
        assert asm.apply(reply) is not None
        actor = procs.start(
            "actor", *actor_args(run, port, 0), "--summary", str(tmp_path / "a.json")
        )
        forger = session.declare_publisher(keys.policy)
        seen, dropped, resyncs, corrupt = 0, 0, 0, 0
        final = False
        while not final:
            assert time.monotonic() < deadline + 120, procs.log("learner")[-2000:]
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.001)
                continue
            try:
                msg = decode_snapshot(sample.payload.to_bytes(), reply.shape)
            except WireError:
                corrupt += 1
                continue
            if msg.learner_id != reply.learner_id:
                continue
            seen += 1
            if seen == 20:  # a corrupt link (unsorted index) and a forged one, mid-run
                links_before = asm.links
                bad = msgpack.unpackb(sample.payload.to_bytes())
                bad["index"] = ["<i4", np.array([5, 1], "<i4").tobytes()]
                bad["values"] = ["<f8", np.zeros(2).tobytes()]
                forger.put(msgpack.packb(bad))
                forged = SnapshotMessage(
                    msg.version + 1, msg.base, msg.shape, None, np.array([0]), np.array([7.0]),
                    prev=msg.version, learner_id=msg.learner_id,
                )  # fmt: skip
                forger.put(encode_snapshot(forged))
            final = msg.final
            if msg.is_delta and not final and seen % 6 == 0 and seen < 60:
                dropped += 1  # as a latest-wins channel would
                continue
            if asm.apply(msg) is None and asm.needs_resync:
                again = fetch_latest(session, keys, timeout=2.0, learner_id=reply.learner_id)
                assert again is not None and not again.is_delta
                asm.apply(again, trusted=True)
                resyncs += 1
        assert procs.wait(learner, 120) == 0 and procs.wait(actor, 60) == 0
        ck = load_checkpoint(tmp_path / "ck" / "checkpoint.npz").snapshot
        assert asm.version == ck.version
        assert np.asarray(asm.q).tobytes() == np.asarray(ck.q).tobytes()
        a = json.loads((tmp_path / "a.json").read_text())
        assert a["bad_snapshots"] >= 1, json.dumps(a)  # the corrupt link, counted
        assert a["reason"] == "learner finished"
        # Adoption figures come from a bounded sample of every timed adoption off the
        # channel (the join's keyframe came by query), whose size the summary says.
        assert 1 <= a["adoptions_timed"] <= a["adopted"], json.dumps(a)
        assert a["adoptions_sampled"] == min(a["adoptions_timed"], 4096)
        assert a["link_adoption_ms_p50"] is not None
        assert a["adoption_ms_p50"] <= a["adoption_ms_p99"]
        assert dropped >= 5 and resyncs >= dropped and asm.missed_links >= dropped
        # The chain went on after the corrupt link (not only resync keyframes): how many
        # links follow depends on the learner's speed, so no total is asserted.
        assert corrupt == 1 and asm.links - links_before >= 10, (links_before, asm.links)
    finally:
        session.close()
