"""`gpp learner` run alone takes a fresh, locked run folder like `gpp up` (issue 11): a new
run id under runs/, runs/latest pointing at it, the lock held while it runs (a second
learner on the same run is refused in one line before it touches anything), and
`--resume` without `--run` continuing the latest run from its checkpoint.

Real processes on 127.0.0.1: a learner and one actor per leg, at a tiny budget.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

from procs import Procs, free_port

from gpp import runs

PROBLEM = ["vrp", "n=2", "m=2"]


def _wait_for(procs: Procs, p, name: str, text: str, timeout: float = 60.0) -> str:
    deadline = time.monotonic() + timeout
    while text not in procs.log(name):
        assert p.poll() is None, procs.log(name)
        assert time.monotonic() < deadline, procs.log(name)
        time.sleep(0.1)
    return procs.log(name)


def _leg(procs: Procs, tmp: Path, name: str, episodes: int, *extra: str) -> tuple[str, str]:
    """One learner (plus an actor once it is up) to its budget; returns (run id, log)."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    learner = procs.start(
        name, "learner", "--listen", ep, "--episodes", str(episodes), *extra, *PROBLEM, cwd=tmp
    )
    log = _wait_for(procs, learner, name, "learner: run '")
    run = re.search(r"learner: run '([^']+)'", log)[1]
    folder = tmp / runs.ROOT / run
    # While it runs: the folder is held by this learner and is the latest run.
    assert runs.RunLock(folder).holder() == learner.pid
    assert (tmp / "runs" / "latest").resolve() == folder.resolve()
    meta = json.loads((folder / "run.json").read_text())
    assert meta["kind"] == "learner" and meta["run"] == run and meta["port"] == port

    # A second learner on the same run is refused in one line, exit 2, before it starts.
    other = procs.start(
        f"{name}-second", "learner", "--run", run, "--listen", f"tcp/127.0.0.1:{free_port()}",
        *PROBLEM, cwd=tmp,
    )  # fmt: skip
    assert procs.wait(other, 60) == 2
    err = procs.log(f"{name}-second").strip().splitlines()
    assert len(err) == 1 and "is in use by another run" in err[0] and str(learner.pid) in err[0]

    actor = procs.start(
        f"{name}-actor", "actor", "--run", run, "--id", "0", "--connect", ep, cwd=tmp
    )
    assert procs.wait(learner, 90) == 0, procs.log(name)
    assert procs.wait(actor, 30) == 0, procs.log(f"{name}-actor")
    assert runs.RunLock(folder).holder() is None  # released at the end
    return run, procs.log(name)


def test_learner_alone_uses_a_fresh_locked_folder_and_resume_finds_it(tmp_path):
    from gpp.train import checkpoint_episodes

    procs = Procs(tmp_path)
    try:
        first, _ = _leg(procs, tmp_path, "learner1", 2000)
        folder = tmp_path / "runs" / first
        done = checkpoint_episodes(folder / "checkpoint.npz")
        assert done is not None and done >= 2000
        assert not (tmp_path / "runs" / "fleet").exists()

        # A second plain start is a new run, not the first one's folder.
        second, log2 = _leg(procs, tmp_path, "learner2", 1000)
        assert second != first and "resuming" not in log2

        # --resume without --run continues the latest run (the second), from its checkpoint.
        resumed, log3 = _leg(procs, tmp_path, "learner3", 3000, "--resume")
        assert resumed == second
        assert f"resuming runs/{second}/checkpoint.npz" in log3, log3
        assert checkpoint_episodes(tmp_path / "runs" / second / "checkpoint.npz") >= 3000
        assert json.loads((tmp_path / "runs" / second / "run.json").read_text())["ended"]
    finally:
        procs.stop_all()


def test_resume_without_any_run_is_one_line(tmp_path):
    procs = Procs(tmp_path)
    try:
        p = procs.start("learner", "learner", "--resume", *PROBLEM, cwd=tmp_path)
        assert procs.wait(p, 60) == 2
        err = procs.log("learner").strip().splitlines()
        assert len(err) == 1 and "--resume has no run to continue" in err[0], err
        assert not (tmp_path / "runs").exists()
    finally:
        procs.stop_all()
