"""Human feedback and advice: exact effects, w = 0, validation and rejection counts."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from gpp.learning.human import HumanChannel, HumanInputError
from gpp.learning.learners import SMDPQ, QLambda
from gpp.transitions import Transitions

S, A = 6, 3


def batch(s, a, episode=0, r=0.0, terminated=False):
    n = len(s)
    return Transitions(
        episode=np.full(n, episode),
        step=np.arange(n),
        s=s,
        a=a,
        r=np.full(n, r),
        k=np.ones(n),
        s2=(np.asarray(s) + 1) % S,
        terminated=np.full(n, terminated),
        truncated=np.zeros(n, bool),
        greedy=np.ones(n, bool),
    )


def fed_learner(**kw):
    L = QLambda(S, A, alpha=0.5, gamma=0.9, human=HumanChannel(S, A, alpha_h=0.25, **kw))
    L.update(batch([0, 1, 2, 3], [0, 1, 2, 0], episode=0, r=1.0), actor=0)
    L.update(batch([4, 5], [1, 1], episode=7, r=0.5), actor=1)
    L.update(batch([2, 1], [2, 2], episode=0, r=0.0), actor=0)
    return L


def test_feedback_changes_exactly_the_credited_pairs():
    L = fed_learner()
    before = L.table.snapshot()
    v0 = L.version
    n = L.human.feedback(2.0, actor=0, w=0.5, window=3, decay=0.5)
    assert n == 3
    assert (L.table.snapshot() == before).all()  # queued, not applied yet
    assert L.apply_human() == 3
    # Actor 0's decisions, newest first: (1,2), (2,2), (3,0). Increment 0.25*0.5*2*0.5**i.
    expected = before.copy()
    for i, (s, a) in enumerate([(1, 2), (2, 2), (3, 0)]):
        expected[s, a] += 0.25 * 0.5 * 2.0 * 0.5**i
    np.testing.assert_array_equal(L.table.snapshot(), expected)
    assert L.version > v0


def test_a_fast_actor_does_not_push_a_slow_ones_decisions_out():
    """Each actor keeps its own newest decisions: a shared ring of 4,096 lost actor 1's
    to a few of actor 0's batches, and feedback for actor 1 was refused (no_history);
    that made the console test's two rewards to actor 1 fail on a loaded CI run."""
    h = HumanChannel(S, A, history=8, max_actors=2)
    h.record(1, np.array([4, 5]), np.array([1, 2]))
    for _ in range(5):  # 40 of actor 0's decisions after actor 1's last
        h.record(0, np.zeros(8, np.int64), np.zeros(8, np.int64))
    assert h.feedback(1.0, actor=1, window=3) == 2  # both of actor 1's, nothing of actor 0's
    s, a, delta = h.drain()[0][0]
    assert list(zip(s, a, strict=True)) == [(5, 2), (4, 1)] and list(delta) == [1.0, 1.0]
    h.record(2, np.array([3]), np.array([0]))  # a third actor: the least recent one goes
    assert h.feedback(1.0, actor=0) == 1
    with pytest.raises(HumanInputError, match="no recent decisions"):
        h.feedback(1.0, actor=1)
    assert h.nbytes == 2 * 8 * 32


def test_duplicate_pairs_in_the_window_get_both_increments():
    L = QLambda(S, A, human=HumanChannel(S, A, alpha_h=1.0))
    L.update(batch([0, 0], [1, 1], terminated=False))
    before = L.table.snapshot()
    L.human.feedback(1.0, window=5)
    L.apply_human()
    assert L.table.snapshot()[0, 1] == before[0, 1] + 2.0


def test_zero_weight_changes_nothing():
    L = fed_learner()
    before = L.table.snapshot()
    L.human.feedback(5.0, actor=0, w=0.0, window=10)
    L.apply_human()
    np.testing.assert_array_equal(L.table.snapshot(), before)


def test_seconds_window_uses_arrival_time():
    now = [100.0]
    L = QLambda(S, A, human=HumanChannel(S, A, alpha_h=1.0, clock=lambda: now[0]))
    L.update(batch([0], [0]))
    now[0] = 110.0
    L.update(batch([1], [1], episode=1))
    before = L.table.snapshot()
    assert L.human.feedback(1.0, window=10, seconds=5.0) == 1  # only the newer decision
    L.apply_human()
    diff = L.table.snapshot() - before
    assert diff[1, 1] == 1.0 and np.count_nonzero(diff) == 1


def test_feedback_is_applied_before_the_next_update():
    L = SMDPQ(S, A, alpha=0.5, gamma=0.9, human=HumanChannel(S, A, alpha_h=1.0))
    L.update(batch([0], [0], r=0.0, terminated=True))
    L.human.feedback(4.0)
    L.update(batch([0], [0], episode=1, r=0.0, terminated=True))
    # Q(0,0) = 0 -> +4 (feedback) -> halfway back to the target 0.
    assert L.table.snapshot()[0, 0] == 2.0


def test_potential_advice_becomes_weighted_shaping():
    L = SMDPQ(S, A, alpha=1.0, gamma=0.9)
    phi = np.arange(S, dtype=float)
    L.human.advise(phi, w=0.25)
    L.update(batch([2], [1], r=4.0, terminated=False))  # s2 = 3
    L.update(batch([4], [0], episode=1, r=4.0, terminated=True))  # Phi(terminal) = 0
    q = L.table.snapshot()
    # R = (1 - w) R_I + w (gamma Phi(s2) - Phi(s)); no other bootstrap (Q = 0 elsewhere).
    assert q[2, 1] == pytest.approx(0.75 * 4.0 + 0.25 * (0.9 * 3.0 - 2.0))
    assert q[4, 0] == pytest.approx(0.75 * 4.0 + 0.25 * (0.0 - 4.0))
    L.human.advise({1: 2.0}, w=1.0)  # sparse form
    L.apply_human()
    np.testing.assert_array_equal(L.shaper.advice, [0, 2.0, 0, 0, 0, 0])


@pytest.mark.parametrize(
    "call, reason",
    [
        (lambda h: h.feedback(float("nan")), "non_finite"),
        (lambda h: h.feedback(float("inf")), "non_finite"),
        (lambda h: h.feedback(1e9), "out_of_bounds"),
        (lambda h: h.feedback(1.0, w=1.5), "bad_weight"),
        (lambda h: h.feedback(1.0, w=-0.1), "bad_weight"),
        (lambda h: h.feedback(1.0, window=0), "bad_window"),
        (lambda h: h.feedback(1.0, actor=99), "no_history"),
        (lambda h: h.advise({S + 3: 1.0}, w=0.5), "unknown_state"),
        (lambda h: h.advise({-1: 1.0}, w=0.5), "unknown_state"),
        (lambda h: h.advise(np.zeros(S + 1), w=0.5), "bad_shape"),
        (lambda h: h.advise(np.full(S, np.nan), w=0.5), "non_finite"),
        (lambda h: h.advise(np.full(S, 1e12), w=0.5), "out_of_bounds"),
        (lambda h: h.advise(np.zeros(S), w=2.0), "bad_weight"),
    ],
)
def test_bad_input_is_rejected_and_counted(call, reason):
    L = fed_learner()
    before = L.table.snapshot()
    with pytest.raises(HumanInputError) as info:
        call(L.human)
    assert isinstance(info.value, ValueError)
    assert "\n" not in str(info.value)
    assert info.value.reason == reason
    assert L.human.rejections[reason] == 1
    assert sum(L.human.rejections.values()) == 1
    L.apply_human()
    np.testing.assert_array_equal(L.table.snapshot(), before)


def test_feedback_from_another_thread_between_updates():
    L = QLambda(S, A, human=HumanChannel(S, A, alpha_h=0.01))
    L.update(batch([0], [0]))
    done = threading.Event()

    def human():
        for _ in range(200):
            L.human.feedback(1.0, window=2)
        done.set()

    t = threading.Thread(target=human)
    t.start()
    for ep in range(200):
        L.update(batch([ep % S], [ep % A], episode=ep + 1))
    t.join()
    L.apply_human()
    assert done.is_set() and L.human.accepted == 200
    assert np.isfinite(L.table.snapshot()).all()
