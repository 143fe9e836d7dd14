"""The notebook API (gpp/api.py, re-exported lazily from gpp): train, load, act,
policy-test and the recording path in a few lines, as README shows them."""

import os
import subprocess
import sys

import numpy as np
import pytest
from procs import ROOT

import gpp
from gpp.params import ParamError
from gpp.train import CheckpointError


@pytest.fixture
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_import_gpp_stays_cheap_and_loads_no_transport_or_ui():
    code = (
        "import sys, gpp; heavy = {'numpy', 'zenoh', 'rerun', 'msgpack', 'curses'} & "
        "set(sys.modules); print(sorted(heavy)); gpp.load; "
        "print(sorted({'zenoh', 'rerun', 'msgpack', 'curses'} & set(sys.modules)))"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    before, after = r.stdout.splitlines()
    assert before == "[]", before  # plain `import gpp`: nothing heavy
    assert after == "[]", after  # the API itself: still no transport or UI


def test_learn_load_act_test_in_a_few_lines(in_tmp):
    run = gpp.learn("chain", episodes=300, seed=3)
    assert run.checkpoint == in_tmp / "runs" / run.folder.name / "checkpoint.npz"
    assert os.readlink(in_tmp / "runs" / "latest") == run.folder.name
    assert len(run.lengths) == 300 and run.config.problem == "chain"

    policy = gpp.load("latest")
    assert np.array_equal(policy.q, run.policy.q)
    episodes = policy.reset(8, seed=0)
    s = policy.observe(episodes)
    a = policy.act(s)
    assert a.shape == (8,) and np.array_equal(a, policy.q[s].argmax(axis=1))
    # Given the episodes, unlearned states defer to greedy; learned ones act the same.
    learned_rows = (policy.q[s] != 0).any(axis=1)
    assert np.array_equal(policy.act(episodes)[learned_rows], a[learned_rows])

    rows = policy.test(episodes=20)
    names = [r["policy"] for r in rows]
    assert names[:2] == ["learned", "greedy"]
    # chain's optimum is walking right: the learned policy matches greedy here.
    learned = rows[0]
    assert learned["timeouts"] == 0
    assert "learned" in policy.table(rows)
    # The same table through the functional form and from a run folder.
    assert gpp.policy_test(run.folder, episodes=20)[0]["length_mean"] == learned["length_mean"]


def test_learn_uses_the_command_line_defaults_and_splits_kwargs(in_tmp):
    run = gpp.learn("vrp", m=1, episodes=2000, out=False)
    assert run.folder is None and run.checkpoint is None
    # The tuned vrp defaults of `gpp train` (gpp.config presets), with m replaced.
    assert run.config.learner == "smdp_q" and run.config.policy == "pi3"
    assert dict(run.config.overrides)["m"] == 1 and dict(run.config.overrides)["c"] == 5
    assert not (in_tmp / "runs").exists()


@pytest.mark.parametrize(
    "call, needle",
    [
        (lambda: gpp.learn("chain", colour=3, out=False), "unknown argument 'colour'"),
        (lambda: gpp.learn("nope", out=False), "unknown problem 'nope'"),
        (lambda: gpp.learn("vrp", m=-1, out=False), "parameter 'm' = -1"),
        (lambda: gpp.load("latest"), "no runs/latest"),
        (lambda: gpp.recording("latest"), "no runs/latest"),
        (lambda: gpp.recording(), "no run under runs/ has a Rerun recording"),
    ],
)
def test_bad_calls_say_what_is_wrong(in_tmp, call, needle):
    with pytest.raises(ParamError, match=needle):
        call()


def test_a_bad_checkpoint_is_one_line(in_tmp):
    (in_tmp / "empty.npz").write_bytes(b"")
    with pytest.raises(CheckpointError, match="empty"):
        gpp.load(in_tmp / "empty.npz")


def test_act_refuses_states_out_of_range(in_tmp):
    policy = gpp.learn("chain", episodes=50, out=False).policy
    with pytest.raises(ParamError, match="states must be in"):
        policy.act(np.array([policy.q.shape[0]]))
    with pytest.raises(ParamError, match="1-d array"):
        policy.act(np.array([[0]]))


def test_recording_names_the_run_rrd(in_tmp):
    import rerun as rr

    folder = in_tmp / "runs" / "r1"
    folder.mkdir(parents=True)
    rec = rr.RecordingStream("gpp-test", recording_id="r1")
    rec.set_sinks(rr.FileSink(str(folder / "run.rrd")))
    rec.log("x", rr.Scalars(1.0))
    rec.flush()
    os.symlink("r1", in_tmp / "runs" / "latest")
    assert gpp.recording() == folder / "run.rrd"
    assert gpp.recording("latest") == folder / "run.rrd"
    # A run without a recording since (a gpp train) does not hide the newest recording.
    (in_tmp / "runs" / "r2").mkdir()
    (in_tmp / "runs" / "r2" / "checkpoint.npz").write_bytes(b"x")
    os.utime(folder / "run.rrd", (1, 1))
    assert gpp.recording() == folder / "run.rrd"
    assert gpp.recording("r1") == folder / "run.rrd"
    with pytest.raises(ParamError, match="no Rerun recording"):
        gpp.recording(in_tmp)
