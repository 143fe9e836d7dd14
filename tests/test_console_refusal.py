"""A command the learner cannot carry out is refused to the console that sent it, not
acknowledged as if done: `explore` on a fleet whose behaviour policy is lookahead (which
never acts at random) used to print "acknowledged by the learner" and change nothing.

Real learner process and real `gpp console` processes over Zenoh on 127.0.0.1."""

import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from procs import GPP, ROOT, Procs, free_port  # noqa: E402

RUN = "refusal"


def console(ep: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*GPP, "console", "--run", RUN, "--connect", ep, *args],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )  # fmt: skip


def operator_stats(ep: str) -> dict:
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        out = console(ep, "status", "--json")
        if out.returncode == 0:
            st = json.loads(out.stdout)
            if st.get("version") is not None:
                return st
        time.sleep(0.5)
    raise AssertionError(f"no status from the learner: {out.stderr}")


def test_explore_on_a_lookahead_fleet_is_refused_with_its_reason(tmp_path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    procs = Procs(tmp_path)
    try:
        learner = procs.start(
            "learner", "learner", "--run", RUN, "--listen", ep, "--no-checkpoint", "--quiet",
            "--stats-ms", "100", "--episodes", "100000000",
            "--learner", "rollout_pi", "--policy", "lookahead", "vrp-agent", "n=2", "m=2",
        )  # fmt: skip
        before = operator_stats(ep)
        assert learner.poll() is None, procs.log("learner")

        out = console(ep, "explore", "--greedy-prob", "0.5")
        assert out.returncode == 1, (out.stdout, out.stderr)
        assert "refused by the learner" in out.stderr and "lookahead" in out.stderr, out.stderr
        assert "acknowledged" not in out.stdout, out.stdout
        lines = [ln for ln in out.stderr.splitlines() if "refused" in ln]
        assert len(lines) == 1, out.stderr

        after = operator_stats(ep)
        rej0 = (before.get("human_rejected") or {}).get("not_applicable", 0)
        assert after["human_rejected"].get("not_applicable", 0) == rej0 + 1, after
        # Nothing changed: the learner still has no console exploration setting.
        assert after["explore"] == {"greedy_prob": None, "eta": None}, after
        assert any(r["reason"] == "not_applicable" for r in after["refused"].values()), after

        # A command it can carry out on the same fleet is still acknowledged.
        ok = console(ep, "pause")
        assert ok.returncode == 0 and "acknowledged by the learner" in ok.stdout, ok
    finally:
        procs.stop_all()
