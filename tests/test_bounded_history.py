"""The learner's episode history is bounded: memory and checkpoint size stay flat while
the totals (episodes, mean length and return) cover the whole run, across a resume."""

import numpy as np
import pytest
from test_hostile_ingest import KEYS, RUN

from fleet_wire.protocol import TransitionBatch, encode_transitions
from gpp.train import build_learner, load_checkpoint, make_config, make_problem
from gpp.transitions import Transitions
from learner_service import checkpoints
from learner_service.history import CAPACITY, EpisodeHistory, decimate
from learner_service.service import LearnerService, LearnerSettings

ROWS = 4096  # every row ends an episode: one batch finishes 4,096 episodes


def make_service(tmp_path, state=None, lengths=None, returns=None):
    config = make_config(
        {"problem": "vrp", "overrides": {"n": 2, "m": 2}, "learner": "smdp_q", "episodes": 10**9}
    )
    problem = make_problem(config.problem, config.overrides)
    learner = build_learner(config, problem, problem.n_states, problem.n_actions)
    settings = LearnerSettings(run=RUN, test_episodes=5, quiet=True, checkpoint_dir=tmp_path)
    return LearnerService(
        config,
        problem,
        learner,
        settings,
        session=None,
        service_state=state,
        lengths=lengths,
        returns=returns,
    )


def finishing_batch(svc, seq):
    rng = np.random.default_rng(seq)
    n = ROWS
    b = Transitions(
        episode=np.arange(n) + seq * n,
        step=np.zeros(n, np.int64),
        s=rng.integers(0, svc.S, n),
        a=rng.integers(0, svc.A, n),
        r=-np.ones(n),
        k=np.ones(n, np.int64),
        s2=rng.integers(0, svc.S, n),
        terminated=np.ones(n, bool),
        truncated=np.zeros(n, bool),
        greedy=np.ones(n, bool),
    )
    lengths = rng.integers(1, 50, n)
    return encode_transitions(
        TransitionBatch(0, 0, seq, b, 0, 0, lengths, -lengths.astype(np.float64))
    )


def run_to(svc, batches):
    for seq in range(svc.batches, batches):
        assert svc._apply(KEYS.transitions(0), finishing_batch(svc, seq))[0]


def test_checkpoint_size_and_history_stay_flat(tmp_path):
    svc = make_service(tmp_path)
    path = checkpoints.checkpoint_path(tmp_path)
    run_to(svc, 40)  # 163,840 episodes: already more than the ring holds
    svc.save_checkpoint()
    short = path.stat().st_size
    run_to(svc, 160)  # 655,360 episodes
    svc.save_checkpoint()
    long = path.stat().st_size
    assert svc.episodes == 160 * ROWS
    assert long < 1.1 * short, (short, long)
    lengths, _ = svc.lengths()
    assert len(lengths) == CAPACITY
    ck = load_checkpoint(path)
    assert len(ck.lengths) == CAPACITY
    # Totals cover the whole run, not only the ring (each return is minus its length).
    totals = ck.extra["service"]["history"]
    assert totals["episodes"] == 160 * ROWS
    assert totals["length_sum"] == -int(totals["return_sum"])


def test_resume_keeps_counting_from_the_totals(tmp_path):
    svc = make_service(tmp_path)
    run_to(svc, 50)
    svc.save_checkpoint()
    ck, state = checkpoints.load(checkpoints.checkpoint_path(tmp_path), svc.problem)
    again = make_service(tmp_path, state, ck.lengths, ck.returns)
    assert again.episodes == 50 * ROWS and again.history.length_sum == svc.history.length_sum
    assert np.array_equal(again.lengths()[0], svc.lengths()[0])


@pytest.mark.parametrize("n", [0, 5, CAPACITY - 1, CAPACITY, 3 * CAPACITY + 7])
def test_ring_keeps_the_newest_in_order(n):
    h = EpisodeHistory()
    x = np.arange(n)
    for chunk in np.array_split(x, 7):
        h.add(chunk, chunk * 2.0)
    lengths, returns = h.recent()
    assert np.array_equal(lengths, x[-CAPACITY:]) and np.array_equal(returns, 2.0 * lengths)
    assert h.count == n and h.length_sum == int(x.sum())
    back = EpisodeHistory.restore(lengths, returns, h.totals())
    assert back.count == n and np.array_equal(back.recent()[0], lengths)
    old = EpisodeHistory.restore(x, 2.0 * x, None)  # a checkpoint from before the ring
    assert old.count == n and old.length_sum == int(x.sum())


def test_stats_log_is_decimated():
    log = {"episode": [float(i) for i in range(5000)]}
    decimate(log, 4096)
    assert len(log["episode"]) == 2500 and log["episode"][-1] == 4998.0
