"""Run folders do not collide (issue 11): a unique run id per run, runs/latest, a busy port
or a running/existing run refused before any process starts, --resume recording a new
segment, and `gpp runs` listing and pruning only what it recognises.

Real `gpp` processes in a temporary working directory (so runs/ is the test's own).
"""

import os
import socket
import subprocess
import sys
import time

import pytest
from procs import GPP, ROOT, free_port

VRP22 = ["vrp", "m=2"]


def gpp(cwd, *args, timeout=120):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [*GPP, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )


def one_line_refusal(r, *needles):
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gpp: error: "), r.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    assert "started" not in r.stdout, r.stdout  # nothing was started


def rrd_ok(path):
    r = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "verify", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    return r.returncode == 0, r.stdout + r.stderr


def test_a_busy_port_is_refused_before_anything_starts(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = gpp(tmp_path, "up", *VRP22, "--episodes", "1000", "--port", str(port))
    one_line_refusal(r, f"port {port}", "--port")
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_a_second_fleet_cannot_join_or_corrupt_a_running_one(procs, tmp_path):
    """The issue's collision: a second `gpp up` on the same port (or the same run name)
    is refused in one line, and the first run's recording verifies afterwards."""
    port = free_port()
    up = procs.start(
        "up", "up", *VRP22, "--episodes", "50000000", "--port", str(port), cwd=tmp_path
    )
    deadline = time.monotonic() + 60
    while "gpp up: episode" not in procs.log("up"):  # its router is listening
        assert up.poll() is None and time.monotonic() < deadline, procs.log("up")
        time.sleep(0.2)
    first = os.readlink(tmp_path / "runs" / "latest")
    r = gpp(tmp_path, "up", *VRP22, "--episodes", "1000", "--port", str(port))
    one_line_refusal(r, f"port {port}")
    r = gpp(tmp_path, "up", *VRP22, "--run", first, "--port", str(free_port()))
    one_line_refusal(r, f"run '{first}' is running", f"--connect tcp/127.0.0.1:{port} stop")
    r = gpp(tmp_path, "up", "--resume", "--port", str(free_port()))
    one_line_refusal(r, "is running")
    assert os.readlink(tmp_path / "runs" / "latest") == first  # the refusals changed nothing
    r = gpp(tmp_path, "runs")
    assert r.returncode == 0 and first in r.stdout and "running" in r.stdout, r.stdout
    # A console given nothing talks to the latest run, on its port (not 7447's "fleet").
    r = gpp(tmp_path, "console", "status")
    assert r.returncode == 0, r.stdout + r.stderr
    up.send_signal(2)  # Ctrl-C: the launcher stops its fleet and the recorder flushes
    assert procs.wait(up, 60) == 130, procs.log("up")[-3000:]
    assert "%, ETA" in procs.log("up")  # the progress line says when it will be done
    ok, why = rrd_ok(tmp_path / "runs" / first / "run.rrd")
    assert ok, why


def test_runs_get_unique_folders_latest_and_resume_records_a_new_segment(tmp_path):
    a = gpp(tmp_path, "up", *VRP22, "--episodes", "2000", "--no-progress", "--port",
            str(free_port()), "--no-record")  # fmt: skip
    assert a.returncode == 0, a.stdout[-3000:] + a.stderr
    run_a = os.readlink(tmp_path / "runs" / "latest")
    b = gpp(tmp_path, "up", *VRP22, "--episodes", "20000", "--no-progress", "--port",
            str(free_port()))  # fmt: skip
    assert b.returncode == 0, b.stdout[-3000:] + b.stderr
    run_b = os.readlink(tmp_path / "runs" / "latest")
    assert run_a != run_b and (tmp_path / "runs" / run_a / "checkpoint.npz").is_file()
    folder = tmp_path / "runs" / run_b
    ck = (folder / "checkpoint.npz").read_bytes()
    # An existing run is not restarted over: refused, nothing overwritten.
    r = gpp(tmp_path, "up", *VRP22, "--run", run_b, "--port", str(free_port()))
    one_line_refusal(r, "already exists", "--resume")
    assert (folder / "checkpoint.npz").read_bytes() == ck
    rrd = (folder / "run.rrd").read_bytes() if (folder / "run.rrd").exists() else None
    # --resume continues the latest run: same folder, learner from its checkpoint, and
    # the recording goes to run.1.rrd beside the untouched run.rrd.
    c = gpp(tmp_path, "up", "--resume", "--episodes", "40000", "--no-progress", "--port",
            str(free_port()))  # fmt: skip
    assert c.returncode == 0, c.stdout[-3000:] + c.stderr
    assert "resuming" in c.stdout and run_b in c.stdout, c.stdout[-3000:]
    assert os.readlink(tmp_path / "runs" / "latest") == run_b
    if rrd is not None:
        assert (folder / "run.rrd").read_bytes() == rrd
    if (folder / "run.1.rrd").exists():
        ok, why = rrd_ok(folder / "run.1.rrd")
        assert ok, why
        assert "run*.rrd" in c.stdout
        # The segment's episode timeline continues where the checkpoint left off.
        first = min(episodes_recorded(folder / "run.1.rrd"), default=None)
        assert first is None or first >= 20000, first
    else:  # the recorder may miss a run shorter than its start-up; the launcher says so
        assert "no Rerun recording" in c.stdout, c.stdout[-2000:]
    listing = gpp(tmp_path, "runs")
    assert listing.returncode == 0 and run_a in listing.stdout and run_b in listing.stdout
    assert "40,0" in listing.stdout or "latest" in listing.stdout


def episodes_recorded(path):
    from rerun.chunk import RrdReader

    for c in RrdReader(str(path)).stream().to_chunks():
        if str(c.entity_path) == "/metrics/episode_length":
            rb = c.to_record_batch()
            if "episode" in rb.schema.names:
                yield from rb.column("episode").cast("int64").to_pylist()


def _fake_run(root, name, age_s, size=1000, marker="checkpoint.npz"):
    d = root / name
    d.mkdir(parents=True)
    (d / marker).write_bytes(b"x" * size)
    t = time.time() - age_s
    os.utime(d / marker, (t, t))
    os.utime(d, (t, t))
    return d


def test_prune_keeps_the_newest_and_touches_only_recognised_run_folders(tmp_path):
    root = tmp_path / "runs"
    old = [_fake_run(root, f"2026010{i}-000000-abcd", 86400 * (10 - i)) for i in range(4)]
    notes = root / "my-notes"  # not a run: no run files
    notes.mkdir()
    (notes / "ideas.txt").write_text("keep me")
    outside = tmp_path / "precious"
    outside.mkdir()
    (outside / "checkpoint.npz").write_bytes(b"y")
    os.symlink(outside, root / "link-to-outside")  # a run-looking link out of runs/
    os.symlink(old[3].name, root / "latest")

    dry = gpp(tmp_path, "runs", "prune", "--keep", "2", "--dry-run")
    assert dry.returncode == 0 and "would delete 2 runs" in dry.stdout, dry.stdout
    assert all(d.exists() for d in old)
    r = gpp(tmp_path, "runs", "prune", "--keep", "2")
    assert r.returncode == 0, r.stderr
    assert [d.exists() for d in old] == [False, False, True, True]
    assert (notes / "ideas.txt").exists() and (outside / "checkpoint.npz").exists()
    r = gpp(tmp_path, "runs", "prune", "--older-than", "9d")
    assert r.returncode == 0 and "deleted 0 runs" in r.stdout, r.stdout
    r = gpp(tmp_path, "runs", "prune", "--keep", "1", "--older-than", "6d")
    assert [d.exists() for d in old] == [False, False, False, True], r.stdout
    listing = gpp(tmp_path, "runs")
    assert old[3].name in listing.stdout and "latest" in listing.stdout
    assert "my-notes" not in listing.stdout and "link-to-outside" not in listing.stdout


@pytest.mark.parametrize(
    "args, needle",
    [
        (["runs", "prune"], "--keep N and/or --older-than"),
        (["runs", "prune", "--keep", "-1"], "parameter 'keep' = -1"),
        (["runs", "prune", "--older-than", "soon"], "parameter 'older-than' = 'soon'"),
        (["up", "--resume", "--port", "1"], "no run to continue"),
    ],
)
def test_bad_runs_input_is_one_line(tmp_path, args, needle):
    r = gpp(tmp_path, *args)
    one_line_refusal(r, needle)
