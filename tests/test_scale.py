"""Sparse value tables, the agent-centric vrp view and the rollout lookahead."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gpp import evaluation as ev
from gpp.learning.lookahead import LookaheadPolicy
from gpp.learning.rollout_pi import learn_advantages
from gpp.learning.sparse import PackedHash, SparseTable, make_table
from gpp.learning.tables import DenseTable
from gpp.params import ParamError
from gpp.problems import make
from gpp.problems.agent_view import IDLE, MISSING
from gpp.train import load_checkpoint, make_config, save_checkpoint, train

ROOT = Path(__file__).resolve().parents[1]


# -- sparse backend ---------------------------------------------------------------------------
def test_packed_hash_matches_a_dict_through_rehashes():
    rng = np.random.default_rng(3)
    h = PackedHash()
    ref: dict[int, float] = {}
    for _ in range(60):
        keys = rng.integers(0, 1 << 40, rng.integers(1, 400))
        slots = h.insert(keys)
        h.vals[slots] += 1.0
        for k in keys.tolist():
            ref[k] = ref.get(k, 0.0) + 1.0
    assert h.size == len(ref)
    keys = np.array(sorted(ref))
    found = h.find(keys)
    assert (found >= 0).all()
    assert np.array_equal(h.vals[found], [ref[k] for k in keys.tolist()])
    assert (h.find(np.array([(1 << 41) + 5])) < 0).all()


def test_grouped_packed_hash_matches_a_dict_and_keeps_rows_together():
    # A sparse table's layout: keys s * 25 + a, homed by their state, through rehashes.
    rng = np.random.default_rng(4)
    h = PackedHash(group=25)
    ref: dict[int, float] = {}
    for _ in range(60):
        keys = rng.integers(0, 40_000 * 25, rng.integers(1, 400))
        slots = h.insert(keys)
        np.add.at(h.vals, slots, 1.0)  # a batch may repeat a key
        for k in keys.tolist():
            ref[k] = ref.get(k, 0.0) + 1.0
    keys = np.array(sorted(ref))
    found = h.find(keys)
    assert h.size == len(ref) and (found >= 0).all()
    assert np.array_equal(h.vals[found], [ref[k] for k in keys.tolist()])
    assert np.array_equal(h.copy().find(keys), found) and h.copy().group == 25
    # A whole row inserted at once lands in consecutive slots (mod the table's size).
    full = PackedHash(capacity=4096, group=25)
    slots = full.insert(np.arange(25, dtype=np.int64) + 25 * 77)
    assert np.array_equal((slots - slots[0]) % full.capacity, np.arange(25))
    with pytest.raises(ValueError, match="group"):
        PackedHash(group=0)


def test_sparse_rows_in_one_pass_read_what_single_lookups_read():
    # SparseTable.rows (gpp.kernels.hash_rows) against get() entry by entry, with
    # absent entries (init), repeated states and a crowded table.
    rng = np.random.default_rng(8)
    t = SparseTable(5_000, 7, init=-0.25)
    keys = np.unique(rng.integers(0, 5_000 * 7, 9_000))
    t.load_items(keys, rng.standard_normal(keys.size))
    t.add(rng.integers(0, 5_000, 500), rng.integers(0, 7, 500), 1.5)
    s = np.concatenate([rng.integers(0, 5_000, 300), [0, 4_999, 17, 17]])
    want = np.stack([t.get(s, np.full(s.size, a)) for a in range(7)], axis=1)
    got = t.rows(s)
    assert got.shape == (s.size, 7) and np.array_equal(got, want)
    assert np.array_equal(t.max(s), want.max(axis=1))
    assert t.rows(np.zeros(0, np.int64)).shape == (0, 7)


@pytest.mark.parametrize("group", [1, 25])
def test_compiled_find_probes_as_the_table_was_filled(group):
    # Keys up to 2**62 (the hash's product wraps mod 2**64) in a small, crowded table,
    # looked up present and absent, against a probe written out in Python.
    from gpp.learning.sparse import _hash

    rng = np.random.default_rng(11)
    h = PackedHash(capacity=64, group=group)
    keys = np.unique(rng.integers(0, 1 << 62, 60))
    h.insert(keys)
    queries = np.concatenate([keys, rng.integers(0, 1 << 62, 200)])

    def probe(k: int) -> int:
        slot = int(_hash(np.array([k]), h.bits, group)[0])
        while True:
            if h.keys[slot] == k:
                return slot
            if h.keys[slot] == -1:
                return -1
            slot = (slot + 1) & (h.capacity - 1)

    assert h.find(queries).tolist() == [probe(int(k)) for k in queries]
    assert (h.find(keys) >= 0).all() and h.find(np.zeros(0, np.int64)).size == 0


@pytest.mark.parametrize("top", [1 << 20, 1 << 62])
def test_items_are_sorted_by_key_with_their_values(top):
    # Small keys take the packed sort, keys near 2**62 the argsort: the same answer.
    rng = np.random.default_rng(5)
    h = PackedHash(capacity=64)
    keys = rng.integers(0, top, 300)
    slots = h.insert(keys)
    h.vals[slots] = keys.astype(np.float64) * 0.5
    got_k, got_v = h.items()
    want = np.unique(keys)
    assert np.array_equal(got_k, want) and np.array_equal(got_v, want.astype(np.float64) * 0.5)
    empty = PackedHash()
    assert empty.items()[0].size == 0 and empty.items()[1].size == 0


def test_sparse_table_operations_equal_dense():
    rng = np.random.default_rng(0)
    S, A = 3000, 5
    d, s = DenseTable(S, A, init=0.25), SparseTable(S, A, init=0.25)
    written = set()
    for _ in range(100):
        n = int(rng.integers(1, 100))
        ss, aa, x = rng.integers(0, S, n), rng.integers(0, A, n), rng.normal(size=n)
        d.add(ss, aa, x)
        s.add(ss, aa, x)
        d.assign(ss[: n // 2], aa[: n // 2], x[: n // 2])
        s.assign(ss[: n // 2], aa[: n // 2], x[: n // 2])
        written.update((ss * A + aa).tolist())
    probe = rng.integers(0, S, 500)
    assert np.array_equal(d.rows(probe), s.rows(probe))
    assert np.array_equal(d.argmax(probe), s.argmax(probe))
    assert np.array_equal(d.max(probe), s.max(probe))
    assert np.array_equal(d.snapshot(), np.asarray(s.snapshot()))
    assert np.array_equal(s.snapshot()[probe], d.q[probe])
    assert np.array_equal(s.view()[probe], d.q[probe])
    # Exactly the written entries are stored, at a load factor of at least a quarter.
    assert s.stored == len(written)
    assert np.array_equal(s.items()[0], sorted(written))
    assert s.bytes_per_entry <= 64


VRP23 = {"n": 2, "m": 3, "c": 5, "cost_scale": "relative", "r_nloiter": 0.0, "r_ndualalloc": 0.0}


def _run(table: str, **kw):
    cfg = dict(
        problem="vrp",
        overrides=VRP23,
        learner="smdp_q",
        policy="pi3",
        alpha=0.5,
        alpha_d=0.05,
        episodes=3000,
        batch=64,
        record_every=1000,
        seed=11,
        table=table,
    )
    cfg.update(kw)
    return train(make_config(cfg))


def test_sparse_and_dense_learn_identically_on_vrp_2x3():
    dense, sparse = _run("dense"), _run("sparse")
    assert isinstance(sparse.learner.table, SparseTable)
    assert np.array_equal(dense.lengths, sparse.lengths)
    keys, vals = sparse.learner.table.items()
    assert keys.size > 100
    # Bit for bit on every entry the learner wrote; everything else is untouched in both.
    assert np.array_equal(dense.learner.table.q.reshape(-1)[keys], vals)
    rest = np.ones(dense.learner.table.q.size, bool)
    rest[keys] = False
    assert not dense.learner.table.q.reshape(-1)[rest].any()
    assert sparse.learner.table.nbytes * 50 < dense.learner.table.nbytes


def test_q_lambda_sparse_equals_dense_and_checkpoint_round_trips(tmp_path):
    kw = dict(learner="q_lambda", alpha_d=0.0, episodes=600)
    dense, sparse = _run("dense", **kw), _run("sparse", **kw)
    keys, vals = sparse.learner.table.items()
    assert np.array_equal(dense.learner.table.q.reshape(-1)[keys], vals)
    path = save_checkpoint(tmp_path / "c.npz", sparse)
    back = load_checkpoint(path)
    k2, v2 = back.learner.table.items()
    assert np.array_equal(k2, keys) and np.array_equal(v2, vals)
    assert path.stat().st_size < dense.learner.table.nbytes / 20


def test_wire_snapshots_of_a_sparse_table_rebuild_the_table():
    from fleet_wire.snapshots import SnapshotAssembler, SnapshotDiffer

    t = SparseTable(200, 4)
    differ, asm = SnapshotDiffer((200, 4)), SnapshotAssembler()
    rng = np.random.default_rng(1)
    for version in range(1, 6):
        t.add(rng.integers(0, 200, 30), rng.integers(0, 4, 30), rng.normal(size=30))
        q = asm.apply(differ.broadcast(t.view(), version))
        assert np.array_equal(q, np.asarray(t.snapshot()))
    assert differ.delta_sent > 0


def test_too_large_dense_table_is_refused_up_front_with_the_memory():
    with pytest.raises(ParamError, match=r"needs .* MiB .* use table=sparse"):
        make_table("dense", 10**9, 25)
    assert isinstance(make_table("auto", 10**9, 25), SparseTable)
    assert isinstance(make_table("auto", 100, 25), DenseTable)
    with pytest.raises(ParamError, match="agent-centric view"):
        make_table("sparse", 2**62, 16)


def test_cli_refuses_a_dense_table_over_budget_in_one_line(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "gpp.cli", "train", "vrp", "n=2", "m=4", "c=4",
         "--table", "dense", "--table-budget", "64", "--out", str(tmp_path / "r"), "--quiet"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "MiB" in err[0] and "table=sparse" in err[0]
    assert not (tmp_path / "r" / "checkpoint.npz").exists()


# -- agent-centric view ---------------------------------------------------------------------
def _mid_episode(problem, seed: int, steps: int):
    state = problem.reset(np.random.default_rng(seed), 64)
    rng = np.random.default_rng(seed + 1)
    for _ in range(steps):
        problem.decide(state, problem.greedy(state), rng)
    return state


def _permute_agents(state, perm):
    out = state.copy()
    for k in ("pos", "heading", "alloc", "last", "dist", "decided"):
        out[k] = state[k][:, perm]
    return out


def _permute_tasks(state, perm):
    out = state.copy()
    inv = np.argsort(perm)
    out["task"] = state["task"][:, perm]
    out["done"] = state["done"][:, perm]
    a = state["alloc"]
    out["alloc"] = np.where(a > 0, inv[np.maximum(a - 1, 0)] + 1, 0)
    return out, inv


@pytest.mark.parametrize("steps", [0, 2, 4])
def test_canonical_view_is_invariant_under_agent_and_task_permutations(steps):
    p = make("vrp-agent", n=3, m=5)
    state = _mid_episode(p, 5, steps)
    rng = np.random.default_rng(9)
    agent = p.decider(state)
    live = agent >= 0
    assert live.sum() > 10
    s, cand = p.agent_view(state, agent)
    for _ in range(3):
        pa = rng.permutation(3)
        moved = _permute_agents(state, pa)
        where = np.argsort(pa)[np.maximum(agent, 0)]  # the same agent's new index
        s2, cand2 = p.agent_view(moved, np.where(live, where, -1))
        assert np.array_equal(s2[live], s[live])
        assert np.array_equal(cand2[live], cand[live])
        pt = rng.permutation(5)
        moved, inv = _permute_tasks(state, pt)
        s3, cand3 = p.agent_view(moved, agent)
        assert np.array_equal(s3[live], s[live])
        real = np.where(cand >= 0, inv[np.maximum(cand, 0)], cand)
        assert np.array_equal(cand3[live], real[live])


def test_canonical_action_round_trips_to_the_real_task():
    p = make("vrp-agent", n=3, m=5)
    state = p.reset(np.random.default_rng(2), 128)
    for a in range(p.n_actions):
        st = state.copy()
        agent = p.decider(st)
        cand = p.candidates(st, agent)
        p.decide(st, np.full(len(st), a), np.random.default_rng(0))
        got = st["alloc"][np.arange(len(st)), agent] - 1
        want = np.where(cand[:, a] == MISSING, cand[:, 0], cand[:, a])
        assert np.array_equal(got, np.where(want == IDLE, -1, want))
        # At reset all three agents are free, so the first choice takes no time.
        assert (st["t"] == 0).all()


def test_agent_view_greedy_is_the_vrp_greedy():
    a, v = make("vrp-agent", n=3, m=5), make("vrp", n=3, m=5, c=2)
    sa, sv = ev.start_states(a, 200, 4), ev.start_states(v, 200, 4)
    ga = ev.run_policy(a, ev.greedy_policy, sa)
    gv = ev.run_policy(v, ev.greedy_policy, sv)
    assert np.array_equal(ga.steps, gv.steps)
    assert np.array_equal(ga.distance, gv.distance)


@pytest.mark.parametrize("interrupt", [False, True])
def test_factored_and_interrupted_decisions_never_dual_allocate(interrupt):
    p = make("vrp-agent", n=4, m=6, interrupt=interrupt)
    seen = []
    run_option = p.base.decide

    def spy(state, action, rng, gamma=1.0, budget=None):
        alloc = p.base.options.decode(action)
        live = np.asarray(budget) > 0
        for row in alloc[live]:
            busy = row[row > 0]
            seen.append(len(busy))
            assert len(set(busy.tolist())) == len(busy), row
        return run_option(state, action, rng, gamma, budget)

    p.base.decide = spy
    start = ev.start_states(p, 100, 8)
    res = ev.run_policy(p, ev.random_policy(3), start)
    assert res.completed.all()
    assert max(seen) >= 3  # options with several agents allocated were checked


def test_interrupt_lets_busy_agents_switch():
    calm, hasty = make("vrp-agent", n=3, m=6), make("vrp-agent", n=3, m=6, interrupt=True)
    start = ev.start_states(calm, 200, 6)
    a = ev.run_policy(calm, ev.greedy_policy, start)
    b = ev.run_policy(hasty, ev.greedy_policy, start)
    assert not np.array_equal(a.steps, b.steps)


def test_agent_view_builds_at_10x30_where_the_joint_view_cannot():
    with pytest.raises(ParamError):
        make("vrp", n=8, m=8, c=3)
    p = make("vrp-agent", n=10, m=30)
    res = ev.run_policy(p, ev.greedy_policy, ev.start_states(p, 8, 1))
    assert res.completed.all()


# -- lookahead and rollout learning ---------------------------------------------------------
def test_lookahead_never_loses_to_its_greedy_base():
    p = make("vrp-agent", n=3, m=4)
    start = ev.start_states(p, 150, 21)
    g = ev.run_policy(p, ev.greedy_policy, start)
    r = ev.run_policy(p, LookaheadPolicy([ev.greedy_policy]), start)
    # Continuous-time lengths are sums of real durations: the same route reached through
    # different decision sequences can differ in the last bits.
    assert (r.steps <= g.steps + 1e-9).all()
    assert (r.steps < g.steps).mean() > 0.2


def test_rollout_learning_is_seeded_and_backend_independent():
    p = make("vrp-agent", n=2, m=3)
    a = learn_advantages(p, episodes=200, batch=64, seed=4, table="dense")
    b = learn_advantages(p, episodes=200, batch=64, seed=4, table="sparse")
    keys, vals = b.learner.table.items()
    assert keys.size > 20
    assert np.array_equal(a.learner.table.q.reshape(-1)[keys], vals)
    c = learn_advantages(p, episodes=200, batch=64, seed=4, table="sparse")
    assert np.array_equal(c.learner.table.items()[1], vals)


def test_learned_table_alone_beats_both_greedy_heuristics_on_vrp_agent_2x3():
    # Measured at these settings: 9.1% shorter than greedy, 2.9% shorter than greedy with
    # interruption on 300 test episodes (seeds never used in training); bounds leave room
    # for noise but fail if the table stops improving on its base.
    p = make("vrp-agent", n=2, m=3, interrupt=True)
    res = learn_advantages(p, episodes=2000, batch=256, seed=1)
    start = ev.start_states(p, 300, 777)
    greedy = ev.run_policy(make("vrp-agent", n=2, m=3), ev.greedy_policy, start)
    greedy_int = ev.run_policy(p, ev.greedy_policy, start)
    learned = ev.run_policy(p, ev.table_policy(res.learner.table.view()), start)
    assert learned.completed.all()
    assert learned.length.mean() < 0.95 * greedy.length.mean()
    assert learned.length.mean() < 0.99 * greedy_int.length.mean()
