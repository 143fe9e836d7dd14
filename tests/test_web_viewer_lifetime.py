"""`gpp up --viewer web`: the served viewer stays for a look after the run and ends with
the command (issue 11: it used to outlive `gpp up`, native child included, with no
documented way to stop it)."""

from __future__ import annotations

import os
import signal
import time
import urllib.request

from procs import free_port


def _serving(port: int) -> bool:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as r:
            return r.status == 200
    except OSError:
        return False


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


def _viewer_group(recorder_pid: int) -> int:
    """The process group of the recorder's `rerun --serve-web` child (its own session)."""
    for line in os.popen(f"ps -o pid=,pgid= --ppid {recorder_pid}").read().splitlines():
        pid, pgid = map(int, line.split())
        if pid == pgid:
            return pgid
    raise AssertionError(f"recorder {recorder_pid} has no web-viewer child")


def _children(pid: int, name: str) -> list[int]:
    out = os.popen(f"ps -o pid=,args= --ppid {pid}").read().splitlines()
    return [int(line.split()[0]) for line in out if name in line]


def test_web_viewer_serves_after_the_run_and_ends_with_gpp_up(tmp_path, procs):
    port, web, grpc = free_port(), free_port(), free_port()
    up = procs.start(
        "up", "up", "vrp", "--episodes", "2000", "--port", str(port), "--no-progress",
        "--viewer", "web", "--web-port", str(web), "--grpc-port", str(grpc),
        "--checkpoint-dir", str(tmp_path / "run"), cwd=tmp_path,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while "keeps serving" not in procs.log("up"):
        assert up.poll() is None, procs.log("up")[-3000:]
        assert time.monotonic() < deadline, procs.log("up")[-3000:]
        time.sleep(0.5)
    assert f"http://127.0.0.1:{web}/" in procs.log("up")
    # After the run: the learner and actors are gone, the viewer still answers.
    recorder = _children(up.pid, " record ")
    assert len(recorder) == 1, os.popen(f"ps -o pid=,args= --ppid {up.pid}").read()
    pgid = _viewer_group(recorder[0])
    time.sleep(2.0)
    assert up.poll() is None, "gpp up ended while its viewer was serving"
    assert _serving(web), "the web viewer does not answer after the run"
    assert (tmp_path / "run" / "run.rrd").stat().st_size > 0  # the file is already whole
    os.kill(up.pid, signal.SIGINT)  # what Ctrl-C sends gpp up
    assert procs.wait(up, 30) in (0, 130), procs.log("up")[-3000:]
    deadline = time.monotonic() + 10
    while _group_alive(pgid) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _group_alive(pgid), "the web viewer (or its native child) outlived gpp up"
    assert not _serving(web)
