"""The single-process trainer: config validation, TOML, determinism, checkpoints."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from gpp.params import ParamError
from gpp.problems.maze import Maze
from gpp.train import load_checkpoint, load_experiment, make_config, save_checkpoint, train

SMALL = dict(episodes=60, batch=8, t_max=300, seed=3)


@pytest.fixture(scope="module")
def maze():
    return Maze({"w": 10})


def test_config_validation_names_the_field():
    with pytest.raises(ParamError, match="'alpha'"):
        make_config({"alpha": 0.0})
    with pytest.raises(ParamError, match="'learner'"):
        make_config({"learner": "dqn"})
    with pytest.raises(ParamError, match="'epsilon_min'"):
        make_config({"epsilon_min": 0.9, "epsilon_max": 0.1})
    with pytest.raises(ParamError, match="unknown parameter 'alhpa'"):
        make_config({"alhpa": 0.1})


def test_toml_experiment(tmp_path):
    p = tmp_path / "exp.toml"
    p.write_text('learner = "smdp_q"\nlambda = 0.3\nepisodes = 20\n[overrides]\nw = 6\n')
    cfg = load_experiment(p)
    assert cfg.learner == "smdp_q" and cfg.lambda_ == 0.3 and cfg.overrides == {"w": 6}
    bad = tmp_path / "bad.toml"
    bad.write_text("[train]\ngamma = 1.5\n")
    with pytest.raises(ParamError, match=r"'gamma'.*|.*bad\.toml"):
        load_experiment(bad)
    res = train(cfg)  # problem built from the name and overrides
    assert res.learner.n_states == 36


@pytest.mark.parametrize("learner", ["q_lambda", "sarsa_lambda", "smdp_q"])
def test_seeded_runs_are_identical(maze, learner):
    cfg = make_config({**SMALL, "learner": learner, "policy": "pi3", "sweeping": True})
    a, b = train(cfg, problem=maze), train(cfg, problem=maze)
    np.testing.assert_array_equal(a.snapshot.q, b.snapshot.q)
    np.testing.assert_array_equal(a.lengths, b.lengths)
    c = train(make_config({**SMALL, "learner": learner, "seed": 4}), problem=maze)
    assert not np.array_equal(a.snapshot.q, c.snapshot.q)


def test_train_records_metrics(maze):
    seen = []
    res = train(make_config({**SMALL, "record_every": 20}), problem=maze, progress=seen.append)
    assert len(res.lengths) == 60
    assert set(res.log) >= {"episode", "utility", "td_mean_abs", "coverage"}
    assert seen and "charts/utility" in seen[0]
    assert res.updates_per_second > 0 and res.wall_time > 0


def test_checkpoint_round_trip_is_exact(tmp_path, maze):
    res = train(make_config({**SMALL, "learner": "sarsa_lambda", "alpha_d": 0.1}), problem=maze)
    path = save_checkpoint(tmp_path / "run" / "ckpt.npz", res)
    assert [p.name for p in path.parent.iterdir()] == ["ckpt.npz"]  # no temp file left
    back = load_checkpoint(path)
    np.testing.assert_array_equal(back.snapshot.q, res.snapshot.q)
    assert back.snapshot.version == res.snapshot.version
    assert back.config == res.config
    np.testing.assert_array_equal(back.lengths, res.lengths)
    a, b = res.learner.state_dict(), back.learner.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert back.learner.pending == res.learner.pending


def test_learning_code_imports_no_transport_or_ui():
    root = Path(__file__).resolve().parents[1] / "gpp"
    files = [root / "rollout.py", root / "train.py", *sorted((root / "learning").glob("*.py"))]
    for f in files:
        for node in ast.walk(ast.parse(f.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            for n in names:
                assert n.split(".")[0] not in ("zenoh", "rerun"), (f, n)
