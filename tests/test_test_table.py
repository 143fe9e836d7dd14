"""The sparse learner's policy-test replica (learner_service/test_table.py), driven by a
real snapshot differ over a real guarded sparse table."""

from collections import Counter

import numpy as np

from fleet_wire.snapshots import SnapshotDiffer
from gpp.learning.sparse import SparseTable
from learner_service.guards import GuardedTable
from learner_service.test_table import TestTable

S, A = 5000, 7


def _items(q):
    keys, vals = q.items()
    return dict(zip(np.asarray(keys).tolist(), np.asarray(vals).tolist(), strict=True))


def test_replica_follows_the_broadcasts_and_holds_still_while_a_test_reads_it():
    rng = np.random.default_rng(0)
    table = GuardedTable(SparseTable(S, A), 1e9, Counter())
    differ, rep = SnapshotDiffer((S, A)), TestTable()
    version = 0

    def write_and_broadcast(n=300):
        nonlocal version
        s, a = rng.integers(0, S, n), rng.integers(0, A, n)
        table.add(s, a, rng.standard_normal(n))
        version += 1
        differ.broadcast(table.view(), version, table.touched())
        rep.note(differ.changes, version)

    write_and_broadcast()
    # Taken between broadcasts: copied at the learner's version, one copy only.
    table.add(np.array([1, 2]), np.array([0, 0]), np.array([5.0, 6.0]))
    q, v = rep.take(table, version + 1)
    assert v == version + 1 and rep.copies == 1 and _items(q) == _items(table.view())
    frozen = _items(q)
    for _ in range(5):
        write_and_broadcast()
    assert _items(q) == frozen  # the test reads one version throughout
    rep.release()
    assert rep.version == version and _items(rep.table) == _items(table.view())
    for _ in range(20):  # links and the keyframes that restart chains
        write_and_broadcast(2000)
        assert _items(rep.take(table, version)[0]) == _items(table.view())
        rep.release()
    assert differ.full_sent > 1 and rep.copies == 1  # keyframes needed no copy


def test_a_write_the_differ_cannot_follow_means_a_fresh_copy():
    table = GuardedTable(SparseTable(S, A), 1e9, Counter())
    differ, rep = SnapshotDiffer((S, A)), TestTable()
    table.add(np.arange(50), np.zeros(50, np.int64), np.ones(50))
    differ.broadcast(table.view(), 1, table.touched())
    rep.note(differ.changes, 1)
    rep.take(table, 1)
    rep.release()
    table.load_items(np.arange(10), np.full(10, 3.0))  # entries removed: a bulk load
    differ.broadcast(table.view(), 2, table.touched())
    assert differ.changes is None
    rep.note(differ.changes, 2)
    q, v = rep.take(table, 2)
    assert rep.copies == 2 and v == 2 and _items(q) == {i: 3.0 for i in range(10)}  # flat keys


def test_a_sparse_learner_tests_on_its_replica_copied_once(procs, tmp_path):
    """A real learner with a sparse table and a real actor over Zenoh on 127.0.0.1: its
    periodic policy tests read the replica, which was copied from the table once."""
    import json

    from procs import free_port
    from test_distributed_fleet import actor_args, learner_args

    port = free_port()
    learner = procs.start(
        "learner",
        *learner_args("tt", port, tmp_path, "--no-checkpoint", "--test-every-s", "0.3"),
        *["--episodes", "400000", "--test-episodes", "50", "--table", "sparse", "vrp", "m=2"],
    )
    actor = procs.start("actor", *actor_args("tt", port, 0))
    assert procs.wait(learner, 120) == 0, procs.log("learner")[-3000:]
    assert procs.wait(actor, 60) == 0, procs.log("actor")[-3000:]
    summary = json.loads((tmp_path / "learner.json").read_text())
    assert summary["tests_done"] >= 3, summary  # periodic ones and the final one
    assert summary["test_table_copies"] == 1, summary
    learned = next(r for r in summary["policy_test"] if r["policy"] == "learned")
    assert learned["gap_to_greedy"] <= 0.0, summary["policy_test"]
