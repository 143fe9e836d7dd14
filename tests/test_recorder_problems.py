"""`gpp up` records every registered problem (issue 11): the recorder draws a world from
the problem's declared capabilities, so a problem without a plane world (chain) or a new
view of one (vrp-agent) records instead of crashing the recorder.

Real fleets on 127.0.0.1 at a tiny budget, each recording checked with `rerun rrd verify`.
"""

import os
import subprocess
import sys

import pytest
from procs import GPP, ROOT, free_port
from test_rerun_recording import read_rrd

# Budgets long enough for the recorder to connect and watch at least one episode (chain:
# 6,000 episodes took 11 s and recorded its watched episode; checked below).
CASES = {
    "chain": ["chain", "--episodes", "6000"],
    "vrp-agent": ["vrp-agent", "--episodes", "4000"],
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_up_records_problem_without_crashing_the_recorder(tmp_path, name):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run(
        [*GPP, "up", *CASES[name], "--no-progress", "--port", str(free_port()),
         "--run", "rec", "--grpc-port", str(free_port())],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-3000:]
    assert "recorder exit code" not in out and "Traceback" not in out, out[-4000:]
    rrd = tmp_path / "runs" / "rec" / "run.rrd"
    assert rrd.is_file(), out[-3000:]
    v = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "verify", str(rrd)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert v.returncode == 0, v.stdout + v.stderr
    assert "/watch/length" in read_rrd(rrd), "the recorder watched no episode"  # drew one
