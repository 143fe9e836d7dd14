"""Update rules checked against plain hand-written loops on tiny hand-made episodes."""

from __future__ import annotations

import numpy as np
import pytest

from gpp.learning.learners import SMDPQ, QLambda, SarsaLambda, make_learner, waves
from gpp.learning.tables import DenseTable
from gpp.transitions import Transitions

S, A = 5, 3


def rows(*items, episode=0):
    """Transitions from (s, a, r, k, s2, terminated, truncated, greedy) tuples."""
    cols = list(zip(*items, strict=True))
    n = len(items)
    return Transitions(
        episode=np.full(n, episode),
        step=np.arange(n),
        s=cols[0],
        a=cols[1],
        r=cols[2],
        k=cols[3],
        s2=cols[4],
        terminated=cols[5],
        truncated=cols[6],
        greedy=cols[7],
    )


def random_episode(rng, n, episode=0, end="terminated"):
    s = rng.integers(0, S, n + 1)
    items = []
    for t in range(n):
        last = t == n - 1
        items.append(
            (
                int(s[t]),
                int(rng.integers(0, A)),
                float(rng.normal()),
                int(rng.integers(1, 4)),
                int(s[t + 1]),
                last and end == "terminated",
                last and end == "truncated",
                bool(rng.random() < 0.7),
            )
        )
    return rows(*items, episode=episode)


# -- plain reference loops (Sutton & Barto style, one row at a time) ---------------------------
def ref_smdp_q(batch, alpha, gamma, q=None):
    q = np.zeros((S, A)) if q is None else q.copy()
    for i in range(len(batch)):
        s, a, s2 = batch.s[i], batch.a[i], batch.s2[i]
        boot = 0.0 if batch.terminated[i] else gamma ** int(batch.k[i]) * q[s2].max()
        delta = batch.r[i] + boot - q[s, a]
        q[s, a] += alpha * delta
    return q


def ref_q_lambda(batch, alpha, gamma, lam, replacing, trace_min=1e-4, cut="actor"):
    q = np.zeros((S, A))
    e: dict[tuple[int, int], float] = {}
    for i in range(len(batch)):
        s, a, k = int(batch.s[i]), int(batch.a[i]), int(batch.k[i])
        # Watkins: the trace built so far is cut when this row's action is exploratory.
        explore = (cut in ("actor", "both") and not batch.greedy[i]) or (
            cut in ("learner", "both") and q[s, a] < q[s].max()
        )
        if explore:
            e = {}
        boot = 0.0 if batch.terminated[i] else gamma**k * q[batch.s2[i]].max()
        delta = batch.r[i] + boot - q[s, a]
        e[(s, a)] = 1.0 if replacing else e.get((s, a), 0.0) + 1.0
        for (x, y), v in e.items():
            q[x, y] += (alpha * v) * delta
        factor = gamma**k * lam
        e = {key: v * factor for key, v in e.items() if abs(v * factor) >= trace_min}
        if batch.terminated[i] or batch.truncated[i]:
            e = {}
    return q


def ref_sarsa_lambda(batch, alpha, gamma, lam, replacing, trace_min=1e-4):
    q = np.zeros((S, A))
    e: dict[tuple[int, int], float] = {}
    n = len(batch)
    for i in range(n):
        s, a, k = int(batch.s[i]), int(batch.a[i]), int(batch.k[i])
        if batch.terminated[i]:
            boot = 0.0
        elif batch.truncated[i]:
            boot = gamma**k * q[batch.s2[i]].max()
        else:
            boot = gamma**k * q[batch.s2[i], batch.a[i + 1]]
        delta = batch.r[i] + boot - q[s, a]
        e[(s, a)] = 1.0 if replacing else e.get((s, a), 0.0) + 1.0
        for (x, y), v in e.items():
            q[x, y] += (alpha * v) * delta
        factor = gamma**k * lam
        e = {key: v * factor for key, v in e.items() if abs(v * factor) >= trace_min}
    return q


# -- SMDP-Q ---------------------------------------------------------------------------------
def test_smdp_q_bootstraps_with_gamma_to_the_k():
    gamma, alpha = 0.9, 0.5
    L = SMDPQ(S, A, alpha=alpha, gamma=gamma)
    L.table.load(np.arange(S * A, dtype=float).reshape(S, A))
    # One option of 3 primitive steps from s=0 to s=4, path reward 2.0 (already discounted).
    b = rows((0, 1, 2.0, 3, 4, False, False, True))
    L.update(b)
    target = 2.0 + gamma**3 * 14.0  # max_o Q(4, o) = 14
    assert L.table.get(np.array([0]), np.array([1]))[0] == pytest.approx(1 + 0.5 * (target - 1))


def test_smdp_q_terminated_does_not_bootstrap_but_truncated_does():
    L = SMDPQ(S, A, alpha=1.0, gamma=0.5)
    L.table.load(np.full((S, A), 8.0))
    L.update(rows((0, 0, 1.0, 2, 1, True, False, True), episode=0))
    L.update(rows((2, 0, 1.0, 2, 1, False, True, True), episode=1))
    q = L.table.snapshot()
    assert q[0, 0] == 1.0
    assert q[2, 0] == 1.0 + 0.25 * 8.0


def test_smdp_q_matches_plain_loop_bit_for_bit():
    rng = np.random.default_rng(3)
    b = random_episode(rng, 60)
    L = SMDPQ(S, A, alpha=0.3, gamma=0.9)
    L.update(b)
    np.testing.assert_array_equal(L.table.snapshot(), ref_smdp_q(b, 0.3, 0.9))


# -- Watkins Q(lambda) ---------------------------------------------------------------------------
@pytest.mark.parametrize("traces", ["replacing", "accumulating"])
@pytest.mark.parametrize("cut", ["actor", "learner", "both"])
def test_q_lambda_matches_plain_loop(traces, cut):
    rng = np.random.default_rng(7)
    b = random_episode(rng, 80)
    L = QLambda(S, A, alpha=0.2, gamma=0.9, lambda_=0.7, traces=traces, cut=cut)
    L.update(b)
    ref = ref_q_lambda(b, 0.2, 0.9, 0.7, traces == "replacing", cut=cut)
    np.testing.assert_array_equal(L.table.snapshot(), ref)


def test_q_lambda_trace_cut_after_exploratory_action():
    # s0 -a0-> s1 -a0-> s2 -a0-> s3(goal, +1). With the middle action exploratory, the
    # goal reward must not reach (s0, a0): its trace was cut.
    def episode(greedy_middle):
        return rows(
            (0, 0, 0.0, 1, 1, False, False, True),
            (1, 0, 0.0, 1, 2, False, False, greedy_middle),
            (2, 0, 1.0, 1, 3, True, False, True),
        )

    kw = dict(alpha=1.0, gamma=1.0, lambda_=1.0, cut="actor")
    greedy, exploring = QLambda(S, A, **kw), QLambda(S, A, **kw)
    greedy.update(episode(True))
    exploring.update(episode(False))
    assert greedy.table.snapshot()[[0, 1, 2], 0].tolist() == [1.0, 1.0, 1.0]
    assert exploring.table.snapshot()[[0, 1, 2], 0].tolist() == [0.0, 1.0, 1.0]


def test_replacing_versus_accumulating_traces():
    # The pair (0, 0) is visited twice, then a reward arrives. gamma = lambda = 1.
    b = rows(
        (0, 0, 0.0, 1, 0, False, False, True),
        (0, 0, 0.0, 1, 1, False, False, True),
        (1, 0, 1.0, 1, 2, True, False, True),
    )
    out = {}
    for traces in ("replacing", "accumulating"):
        L = QLambda(S, A, alpha=0.5, gamma=1.0, lambda_=1.0, traces=traces)
        L.update(b)
        out[traces] = L.table.snapshot()[0, 0]
    # Last step: delta = 1. Replacing: e(0,0) = 1 -> +0.5. Accumulating: e = 2 -> +1.0.
    assert out == {"replacing": 0.5, "accumulating": 1.0}


def test_trace_memory_is_bounded():
    L = QLambda(S, A, alpha=0.1, gamma=0.99, lambda_=0.99, max_trace=8, max_episodes=4)
    rng = np.random.default_rng(0)
    for ep in range(10):  # ten unfinished episodes: only four slots may stay live
        L.update(random_episode(rng, 30, episode=ep, end="none"))
    assert L.live_episodes <= 4
    assert L.ts.shape[1] == 8 and L.ts.shape[0] <= 4
    assert (L.te != 0).sum(axis=1).max() <= 8


# -- SARSA(lambda) ------------------------------------------------------------------------------
@pytest.mark.parametrize("traces", ["replacing", "accumulating"])
@pytest.mark.parametrize("end", ["terminated", "truncated"])
def test_sarsa_lambda_matches_plain_loop_across_batch_boundaries(traces, end):
    rng = np.random.default_rng(11)
    b = random_episode(rng, 50, end=end)
    ref = ref_sarsa_lambda(b, 0.25, 0.9, 0.6, traces == "replacing")
    whole = SarsaLambda(S, A, alpha=0.25, gamma=0.9, lambda_=0.6, traces=traces)
    whole.update(b)
    np.testing.assert_array_equal(whole.table.snapshot(), ref)
    split = SarsaLambda(S, A, alpha=0.25, gamma=0.9, lambda_=0.6, traces=traces)
    for lo, hi in [(0, 1), (1, 2), (2, 17), (17, 18), (18, 50)]:
        split.update(b.take(np.arange(lo, hi)))
        # Until the episode ends, its last row waits for the next action.
        assert split.pending == (0 if hi == 50 else 1)
    np.testing.assert_array_equal(split.table.snapshot(), ref)


def test_sarsa_bootstraps_on_next_action_from_the_next_batch():
    L = SarsaLambda(S, A, alpha=1.0, gamma=0.5, lambda_=0.0)
    L.table.load(np.array([[0.0] * 3, [4.0, 8.0, 2.0]] + [[0.0] * 3] * 3))
    L.update(rows((0, 0, 1.0, 1, 1, False, False, True)))
    assert L.table.snapshot()[0, 0] == 0.0  # not applied yet
    second = rows((1, 2, 0.0, 1, 3, False, False, False))
    L.update(second)
    assert L.table.snapshot()[0, 0] == 1.0 + 0.5 * 2.0  # Q(1, a'=2), not max = 8


# -- several episodes in one batch ----------------------------------------------------------------
def test_interleaved_independent_episodes_equal_separate_runs():
    rng = np.random.default_rng(5)
    # Episodes on disjoint states: 0-1 and 3-4 cannot interact.
    e0 = rows(
        *[
            (t % 2, t % A, float(rng.normal()), 1, (t + 1) % 2, False, False, True)
            for t in range(20)
        ],
        episode=0,
    )
    e1 = rows(
        *[
            (3 + t % 2, t % A, float(rng.normal()), 1, 3 + (t + 1) % 2, False, False, True)
            for t in range(13)
        ],
        episode=1,
    )
    both = Transitions.concat([e0, e1])
    order = np.argsort(np.r_[np.arange(20) * 2, np.arange(13) * 3 + 1], kind="stable")
    mixed = both.take(order)
    for cls in (SMDPQ, QLambda, SarsaLambda):
        joint = cls(S, A, alpha=0.3, gamma=0.9)
        joint.update(mixed)
        apart = cls(S, A, alpha=0.3, gamma=0.9)
        apart.update(e0)
        apart.update(e1)
        np.testing.assert_array_equal(joint.table.snapshot(), apart.table.snapshot())


def test_collision_in_one_wave_uses_effective_step():
    alpha = 0.9
    L = SMDPQ(S, A, alpha=alpha, gamma=0.5)
    b = Transitions.concat(
        [rows((0, 0, r, 1, 1, True, False, True), episode=e) for e, r in enumerate([1.0, 3.0, 5.0])]
    )
    L.update(b)
    # Three parallel updates toward targets 1, 3, 5 from Q = 0: step 1 - 0.1^3 toward 3.
    assert L.table.snapshot()[0, 0] == pytest.approx((1 - (1 - alpha) ** 3) * 3.0, abs=1e-12)
    assert [w.tolist() for w in waves(np.array([5, 5, 2, 5, 2]))] == [[0, 2], [1, 4], [3]]


def test_decaying_alpha_uses_visit_counts():
    L = SMDPQ(S, A, alpha=1.0, alpha_d=0.5, gamma=0.9)
    for r in (2.0, 4.0, 6.0):
        L.update(rows((0, 0, r, 1, 1, True, False, True)))
    # alpha = 1/(1 + 0.5 n): 1, 2/3, 1/2 -> Q = 2, 2 + 2/3*2, then halfway to 6.
    q1 = 2.0
    q2 = q1 + (1 / 1.5) * (4.0 - q1)
    q3 = q2 + 0.5 * (6.0 - q2)
    assert L.table.snapshot()[0, 0] == pytest.approx(q3, abs=1e-12)
    assert L.counts[0, 0] == 3


# -- checkpoints, versions, determinism -----------------------------------------------------------
@pytest.mark.parametrize("kind", ["q_lambda", "sarsa_lambda", "smdp_q"])
def test_state_dict_round_trip_is_exact(kind):
    rng = np.random.default_rng(2)
    eps = [random_episode(rng, 40, episode=e, end="none") for e in range(3)]
    mk = lambda: make_learner(kind, S, A, alpha=0.3, alpha_d=0.1, gamma=0.9, lambda_=0.8)  # noqa: E731
    a = mk()
    for e in eps:
        a.update(e.take(np.arange(20)))
    state = a.state_dict()
    b = mk()
    b.load_state_dict({k: np.copy(v) for k, v in state.items()})
    assert b.version == a.version
    for e in eps:
        a.update(e.take(np.arange(20, 40)))
        b.update(e.take(np.arange(20, 40)))
    np.testing.assert_array_equal(a.table.snapshot(), b.table.snapshot())
    assert a.snapshot().version == b.snapshot().version


def test_versions_increase_and_snapshots_are_copies():
    L = QLambda(S, A)
    v0 = L.snapshot()
    L.update(rows((0, 0, 1.0, 1, 1, True, False, True)))
    v1 = L.snapshot()
    assert v1.version > v0.version
    assert v0.q[0, 0] == 0.0 and v1.q[0, 0] != 0.0


def test_dense_table_semantics():
    t = DenseTable(3, 2, init=1.0, dtype=np.float32)
    t.add(np.array([0, 0, 2]), np.array([1, 1, 0]), np.array([1.0, 2.0, 5.0]))
    assert t.snapshot().tolist() == [[1.0, 4.0], [1.0, 1.0], [6.0, 1.0]]
    t.assign(np.array([1, 1]), np.array([0, 0]), np.array([7.0, 9.0]))  # last wins
    assert t.get(np.array([1]), np.array([0]))[0] == 9.0
    assert t.argmax(np.array([1, 2])).tolist() == [0, 0]
    t.load(np.ones((3, 2)))
    assert t.argmax(np.array([0])).tolist() == [0]  # ties -> lowest index
    assert t.nbytes == 3 * 2 * 4
    with pytest.raises(ValueError):
        t.load(np.ones((2, 2)))
