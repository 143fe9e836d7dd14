"""Hostile transitions through the learner's ingest path (decode, bounds, dedup, update).

Every payload is a real encoded message decoded by ``LearnerService._apply``, the same
call the service loop makes for each Zenoh sample; a live-process version is in
tests/test_hostile_fleet.py.
"""

import time

import numpy as np
import pytest

from fleet_wire.protocol import Keys, TransitionBatch, encode_transitions
from gpp.train import build_learner, make_config, make_problem
from gpp.transitions import Transitions
from learner_service.dedup import MAX_AHEAD, PROMOTE, WINDOW, SequenceTracker
from learner_service.service import LearnerService, LearnerSettings

RUN = "hostile"
KEYS = Keys(RUN)


@pytest.fixture
def service():
    config = make_config(
        {"problem": "vrp", "overrides": {"n": 2, "m": 2}, "learner": "smdp_q", "episodes": 10**9}
    )
    problem = make_problem(config.problem, config.overrides)
    learner = build_learner(config, problem, problem.n_states, problem.n_actions)
    settings = LearnerSettings(run=RUN, test_episodes=5, quiet=True)
    return LearnerService(config, problem, learner, settings, session=None)


def rows(svc, n=8, seed=0, r=None) -> Transitions:
    rng = np.random.default_rng(seed)
    return Transitions(
        episode=np.arange(n) // 4 + 100 * seed,
        step=np.arange(n) % 4,
        s=rng.integers(0, svc.S, n),
        a=rng.integers(0, svc.A, n),
        r=rng.normal(size=n) if r is None else np.asarray(r, dtype=np.float64),
        k=np.ones(n, np.int64),
        s2=rng.integers(0, svc.S, n),
        terminated=np.zeros(n, bool),
        truncated=np.zeros(n, bool),
        greedy=np.ones(n, bool),
    )


def payload(svc, actor, epoch, seq, batch=None) -> bytes:
    b = rows(svc, seed=seq % 1000) if batch is None else batch
    return encode_transitions(
        TransitionBatch(
            actor=actor,
            epoch=epoch,
            seq=seq,
            batch=b,
            version=0,
            newest=0,
            lengths=np.zeros(0, np.int64),
            returns=np.zeros(0),
        )
    )


def empty(svc, actor, epoch, seq) -> bytes:
    return payload(svc, actor, epoch, seq, rows(svc, n=0))


def feed(svc, actor, epoch, seqs) -> int:
    return sum(svc._apply(KEYS.transitions(actor), payload(svc, actor, epoch, s))[0] for s in seqs)


def test_one_forged_far_seq_is_refused_and_the_real_stream_is_untouched(service):
    assert feed(service, 1, 0, range(100)) == 100
    ok, _ = service._apply(KEYS.transitions(1), empty(service, 1, 0, 2**62))
    assert not ok and service.rejected["seq_window"] == 1
    assert feed(service, 1, 0, range(100, 3311)) == 3211
    assert service.tracker.gaps == 0 and service.tracker.ack(1, 0) == 3310
    assert service.actors["1"]["batches"] == 3311


def test_forged_seqs_cannot_push_the_watermark_past_the_real_stream(service):
    """MAX_AHEAD + 1 forged far seqs used to write the real stream off as a gap: every
    real batch after them was then dropped as a duplicate."""
    assert feed(service, 1, 0, range(10)) == 10
    for i in range(MAX_AHEAD + 1):
        service._apply(KEYS.transitions(1), empty(service, 1, 0, 2**62 + i))
    assert service.rejected["seq_window"] == MAX_AHEAD + 1
    assert feed(service, 1, 0, range(10, 500)) == 490
    assert service.tracker.duplicates == 0 and service.tracker.gaps == 0


def test_forged_ids_are_capped_and_cost_the_real_actor_nothing(service):
    cap = service.settings.max_actors
    assert feed(service, 7, 0, range(5)) == 5
    for ident in range(1000, 1000 + 4671):
        service._apply(KEYS.transitions(ident), empty(service, ident, 0, 0))
    assert service.tracker.tracked_actors == cap and len(service.actors) == cap
    assert service.rejected["actor_cap"] == 4671 - (cap - 1)
    # The ack list and stats stay the size of the cap, and the real actor still gets in.
    assert len(service.tracker.acks()) == cap
    t0 = time.perf_counter()
    assert feed(service, 7, 0, range(5, 205)) == 200
    per_batch = (time.perf_counter() - t0) / 200
    assert per_batch < 0.01, per_batch
    assert len(service._delivery()["actors"]) == cap


def test_forged_epochs_are_bounded(service):
    assert feed(service, 2, 0, range(3)) == 3
    assert not service._apply(KEYS.transitions(2), empty(service, 2, 2**62, 0))[0]
    assert not service._apply(KEYS.transitions(9), empty(service, 9, 2**40, 0))[0]
    assert service.rejected["epoch_window"] == 2
    assert service.tracker.acks() == [(2, 0, 2)]  # the real epoch is still the newest
    for e in range(1, 8):  # restarts: epochs beyond EPOCHS_KEPT fold into the gap count
        assert feed(service, 2, e, range(2)) == 2
    assert not service._apply(KEYS.transitions(2), empty(service, 2, 0, 5))[0]
    assert service.rejected["stale_epoch"] == 1


def test_huge_rewards_are_refused_and_the_table_stays_finite(service):
    q0 = service.learner.table.view().copy()
    b = rows(service, r=[1.7e308] * 8)
    ok, _ = service._apply(KEYS.transitions(1), payload(service, 1, 0, 0, b))
    assert not ok and service.rejected["reward_bound"] == 1
    assert np.array_equal(service.learner.table.view(), q0)
    assert "1" not in service.actors
    assert feed(service, 1, 0, range(1, 20)) == 19  # the refused seq is not taken either
    assert np.isfinite(service.learner.table.view()).all()


def test_the_table_guard_clips_whatever_the_arithmetic_does(service):
    """Even with the ingest bound lifted, no Q entry becomes non-finite."""
    service.ingest.reward_bound = float("inf")
    for seq in range(4):
        b = rows(service, seed=1, r=[1.7e308] * 8)
        with np.errstate(over="ignore"):  # the learner's TD statistics overflow; Q must not
            assert service._apply(KEYS.transitions(1), payload(service, 1, 0, seq, b))[0]
    q = service.learner.table.view()
    assert np.isfinite(q).all() and np.abs(q).max() <= service.settings.q_bound
    assert service.guarded["q_clipped"] > 0


def test_tracker_state_round_trips_with_evictions():
    t = SequenceTracker(epochs_kept=2)
    for e in range(3):
        assert t.observe(1, e, 0) and t.observe(1, e, 2)  # one gap per epoch
    assert t.gaps == 3 and t.admit(1, 0, 1) == "stale_epoch"
    u = SequenceTracker(epochs_kept=2)
    u.load_state_dict(t.state_dict())
    assert u.gaps == 3 and u.acks() == [(1, 2, 0)] and u.admit(1, 2, WINDOW + 1) == "seq_window"


def test_a_stream_new_to_this_learner_re_anchors_after_consecutive_far_seqs(service):
    """A learner started without --resume while an actor keeps its epoch at seq 100,000:
    PROMOTE - 1 batches are refused on the way, then the stream is followed again."""
    far = 100_000
    got = [
        service._apply(KEYS.transitions(4), payload(service, 4, 3, far + i))[0] for i in range(20)
    ]
    assert got == [False] * (PROMOTE - 1) + [True] * (20 - PROMOTE + 1)
    assert service.rejected["seq_window"] == PROMOTE - 1
    assert service.tracker.ack(4, 3) == far + 19 and service.tracker.gaps == far + PROMOTE - 1


def test_a_live_stream_never_re_anchors(service):
    assert feed(service, 1, 0, range(3)) == 3
    for i in range(1000):  # a forged consecutive run far ahead
        service._apply(KEYS.transitions(1), empty(service, 1, 0, 2**40 + i))
    assert service.rejected["seq_window"] == 1000
    assert feed(service, 1, 0, range(3, 50)) == 47 and service.tracker.gaps == 0


def test_a_stream_loaded_from_a_checkpoint_may_re_anchor_once():
    t = SequenceTracker()
    assert all(t.observe(1, 0, s) for s in range(10))
    u = SequenceTracker()
    u.load_state_dict(t.state_dict())  # resumed from an old checkpoint
    far = 10 + WINDOW + 5
    verdicts = [u.admit(1, 0, far + i) for i in range(PROMOTE)]
    assert verdicts == ["seq_window"] * (PROMOTE - 1) + ["new"]
    assert u.admit(1, 0, 2**50) == "seq_window"  # now live: no second jump
