"""The learner service guards its table (learner_service/guards.py GuardedTable): a guarded
sparse table is still checkpointed as its stored entries, and the recorder's TD error reads
a sparse snapshot. The vrp-agent main job's order view has 87.6M states x 3 slots: a
freeze that densified it allocated 2.1 GB and took 15.9 s, so the final checkpoint of
`gpp up` was abandoned at its 5 s bound."""

from __future__ import annotations

import numpy as np

from gpp.train import build_learner, make_config, make_problem
from gpp.transitions import SCHEMA, Transitions
from learner_service import checkpoints
from learner_service.guards import GuardedTable


def sparse_learner():
    cfg = make_config(
        {"problem": "vrp-agent", "learner": "rollout_pi", "policy": "lookahead",
         "table": "sparse", "alpha": 1.0, "alpha_d": 1.0,
         "overrides": {"n": 3, "m": 3, "features": "order"}}
    )  # fmt: skip
    p = make_problem(cfg.problem, cfg.overrides)
    return cfg, p, build_learner(cfg, p, p.n_states, p.n_actions)


def rows(s: np.ndarray, a: np.ndarray, r: np.ndarray) -> Transitions:
    b = Transitions(**{k: np.zeros(len(s), dt) for k, dt in SCHEMA.items()})
    b.s[:], b.s2[:], b.a[:], b.r[:] = s, s, a, r
    b.terminated[:] = True
    return b


def test_a_guarded_sparse_table_checkpoints_its_entries_only():
    cfg, p, learner = sparse_learner()
    learner.table = GuardedTable(learner.table)  # as learner_service/ingest.py does
    s = np.array([7, 70_000_000, 87_616_607])
    learner.update(rows(s, np.array([0, 2, 1]), np.array([0.1, -0.2, 0.3])))
    d = learner.state_dict()
    assert "q" not in d and list(d["q.keys"]) == sorted(s * 3 + np.array([0, 2, 1]))
    frozen = checkpoints.freeze(cfg, learner, {}, np.zeros(1), np.zeros(1))
    held = frozen.learner.state_dict()
    assert sum(v.nbytes for v in held.values()) < 10_000  # not the dense 2.1 GB
    _, _, back = sparse_learner()
    back.table = GuardedTable(back.table)
    back.load_state_dict(held)
    assert np.array_equal(back.table.rows(s), learner.table.rows(s))


def test_the_recorder_takes_the_td_error_under_a_sparse_snapshot():
    from operator_console.recorder import Recorder, Sink

    cfg, p, learner = sparse_learner()
    s = np.array([5, 80_000_000])
    learner.update(rows(s, np.array([1, 0]), np.array([0.5, 0.25])))
    rec = Recorder("td", None, Sink())
    rec.problem, rec.config, rec.q = p, {"gamma": 1.0}, learner.table.snapshot()
    rec._add_td(rows(s, np.array([1, 0]), np.array([0.5, 0.0])))
    assert rec.td_n == 2 and abs(rec.td_sum - 0.25) < 1e-12  # |0.5-0.5| + |0-0.25|
