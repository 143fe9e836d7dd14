"""The up-front run-time estimate (gpp/estimate.py) and `gpp up`'s refusal of a run that
would not finish: the probe on real problems, and the launcher as a real process."""

import os
import socket
import subprocess
import sys
import time

import pytest

from fleet.launcher import Progress
from gpp.config import make_config, run_defaults
from gpp.estimate import Estimate, describe_refusal, probe, work_done
from gpp.train import make_problem
from tests.procs import GPP, ROOT, free_port


def _config(problem="vrp-agent", **overrides):
    d = run_defaults(problem)
    learning = {k: overrides.pop(k) for k in list(overrides) if k in ("episodes", "batch")}
    d["overrides"].update(overrides)
    d.update(learning)
    return make_config(d)


def _probe(config, **kw):
    return probe(config, make_problem(config.problem, config.overrides), **kw)


def test_probe_of_the_main_job_is_quick_and_finite():
    est = _probe(_config(), actors=2, test_episodes=100)
    assert isinstance(est, Estimate)
    assert est.probe_s < 1.5  # the budget; README's main job must not start noticeably later
    assert 0 < est.train_s < est.seconds < 3600
    assert not est.lower_bound
    # vrp-agent 3x3 with interruption: each of 3 agents decides at every option end.
    assert 3 <= est.decisions <= 30
    assert est.decisions <= est.rows_per_episode <= 3 * est.decisions


def test_interruption_multiplies_decisions_and_the_estimate():
    on = _probe(_config(n=4, m=6, interrupt=True, episodes=600), actors=2)
    off = _probe(_config(n=4, m=6, interrupt=False, episodes=600), actors=2)
    assert on.decisions > 2 * off.decisions
    assert on.train_s > 4 * off.train_s  # the lookahead's cost grows with D^2


def test_probe_is_only_for_the_lookahead():
    assert _probe(_config("vrp")) is None  # SMDP-Q with pi_3: no rollouts to the end


def test_work_done_counts_rows_against_the_estimate():
    est = Estimate(100.0, 80.0, 10.0, 10.0, 25.0, 0.1, False)
    assert work_done(0, est, 100) == 0.0
    assert work_done(1250, est, 100) == pytest.approx(0.5)  # 25 rows x 100 episodes
    assert work_done(10**9, est, 100) == 1.0


def test_refusal_is_one_line_with_the_estimate_and_the_alternatives():
    est = Estimate(7200.0, 6000.0, 1190.0, 287.0, 861.0, 1.2, False)
    alt = Estimate(240.0, 200.0, 30.0, 30.0, 90.0, 0.3, False)
    line = describe_refusal(est, alt, 1.0, 2)
    assert "\n" not in line
    for part in ("about 2.0 h", "287 decisions", "interrupt=false (about 4 min", "--episodes"):
        assert part in line, line
    assert "--policy pi3 --learner smdp_q" in line and "--no-estimate" in line
    # A run without interruption is not told to turn it off (it was: "use interrupt=false"
    # to `gpp up vrp-agent n=10 m=30 interrupt=false`).
    plain = describe_refusal(est, None, 1.0, 2)
    assert "interrupt" not in plain and "fewer --episodes" in plain, plain


def test_progress_eta_before_any_episode_from_the_estimate_then_transitions():
    est = Estimate(100.0, 80.0, 10.0, 10.0, 10.0, 0.1, False)
    p = Progress("r", "tcp/127.0.0.1:1", estimate=(est, 100))  # 1,000 rows in all
    t = p.started
    assert p._early_eta({"transitions": 0}, t + 20) == "ETA ~60 s (estimate)"
    assert p._early_eta({"transitions": 100}, t + 25) == "ETA ~55 s (estimate)"  # first rows
    # 100 more rows (a tenth) in 10 s: 80% left takes 80 s.
    assert p._early_eta({"transitions": 200}, t + 35) == "ETA ~80 s (from transitions)"
    assert Progress("r", "e")._early_eta({"transitions": 5}, t) == "ETA -"


def _up(tmp_path, *args, timeout=120, command="up"):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.monotonic()
    out = subprocess.run(
        [*GPP, command, *args], cwd=tmp_path, env=env, capture_output=True, text=True,
        timeout=timeout,
    )  # fmt: skip
    return out, time.monotonic() - t0


def test_train_refuses_10x30_with_interruption_before_its_run_folder(tmp_path):
    """`gpp train` shares the probe: the same run in one process is refused in one line
    before a run folder exists; a small lookahead run starts with its estimate shown."""
    out, _ = _up(tmp_path, "vrp-agent", "n=10", "m=30", command="train")
    assert out.returncode == 2, out.stdout + out.stderr
    (line,) = out.stderr.strip().splitlines()
    assert "run refused: estimated" in line and "with 1 process" in line, line
    assert "interrupt=false (about" in line, line
    assert not (tmp_path / "runs").exists()
    out, _ = _up(
        tmp_path, "vrp-agent", "n=2", "m=2", "--episodes", "64", "--test-episodes", "10",
        "--quiet", command="train",
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    first = out.stdout.splitlines()[0]
    assert first.startswith("training rollout_pi") and "; estimated about" in first, first


def test_up_refuses_10x30_with_interruption_before_any_process(tmp_path):
    port = free_port()
    folder = tmp_path / "run"
    out, took = _up(
        tmp_path, "vrp-agent", "n=10", "m=30", "--port", str(port), "--run", "big",
        "--checkpoint-dir", str(folder),
    )  # fmt: skip
    assert out.returncode == 2, out.stdout + out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert "run refused: estimated" in lines[0] and "interrupt=false (about" in lines[0]
    assert "started" not in out.stdout  # no learner, actor or recorder
    assert not folder.exists() and not (tmp_path / "runs").exists()
    with socket.socket() as s:  # the router's port was never taken
        s.bind(("127.0.0.1", port))
    assert took < 30


def test_up_bad_max_hours_is_one_line(tmp_path):
    out, _ = _up(tmp_path, "--max-hours", "nan", "--port", str(free_port()))
    assert out.returncode == 2
    assert "parameter 'max-hours' = nan is out of range" in out.stderr


def test_up_max_hours_governs_the_refusal_and_a_small_run_starts(tmp_path):
    base = ["vrp-agent", "n=3", "m=3", "--episodes", "200", "--actors", "1", "--no-record"]
    base += ["--test-episodes", "20", "--no-progress"]
    out, _ = _up(tmp_path, *base, "--max-hours", "1e-5", "--port", str(free_port()))
    assert out.returncode == 2 and "over --max-hours 1e-05" in out.stderr, out.stderr
    ok, _ = _up(tmp_path, *base, "--port", str(free_port()), "--run", "small")
    assert ok.returncode == 0, ok.stdout[-2000:] + ok.stderr[-2000:]
    first = ok.stdout.splitlines()[0]
    assert "; estimated about" in first and "probe" in first, first


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
