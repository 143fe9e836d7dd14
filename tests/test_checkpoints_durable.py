"""Checkpoints: bad files are one line and exit 2; writes are atomic, compressed,
checksummed, never replace a more-trained run, leave no temporary files; a full or
read-only checkpoint directory is reported while a real learner keeps learning."""

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from procs import GPP, ROOT, free_port

from gpp.config import run_defaults
from gpp.train import (
    CheckpointError,
    checkpoint_episodes,
    load_checkpoint,
    make_config,
    save_checkpoint,
    train,
)


@pytest.fixture(scope="module")
def trained():
    run = run_defaults("vrp")
    cfg = make_config({**run, "overrides": {**run["overrides"], "m": 2}, "episodes": 300})
    return train(cfg)


def gpp(*args):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([*GPP, *args], capture_output=True, text=True, timeout=120, env=env)


def _tampered(src: Path, dst: Path) -> None:
    """Same archive, one Q value changed, metadata (and its checksum) kept."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "learner.q.npy":
                with zin.open(item) as f:
                    q = np.lib.format.read_array(f)
                q.reshape(-1)[0] += 1.0
                with zout.open(item.filename, "w") as f:
                    np.lib.format.write_array(f, q)
                continue
            zout.writestr(item, data)


@pytest.mark.parametrize(
    ("case", "says"),
    [
        ("missing", "it does not exist"),
        ("directory", "it is a directory"),
        ("empty", "it is empty (0 bytes)"),
        ("truncated", "it is truncated or corrupt"),
        ("readme", "it is not a checkpoint"),
        ("tampered", "it fails its checksum"),
    ],
)
def test_gpp_test_on_a_bad_checkpoint_is_one_line_exit_2(trained, tmp_path, case, says):
    good = save_checkpoint(tmp_path / "good.npz", trained)
    path = tmp_path / f"{case}.npz"
    if case == "directory":
        path = tmp_path / "run"
        path.mkdir()
    elif case == "empty":
        path.write_bytes(b"")
    elif case == "truncated":
        raw = good.read_bytes()
        path.write_bytes(raw[: len(raw) // 2])
    elif case == "readme":
        path = ROOT / "README.md"
    elif case == "tampered":
        _tampered(good, path)
    r = gpp("test", str(path), "--episodes", "5")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert str(path) in lines[0] and says in lines[0], lines[0]
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_checkpoint(path)


def test_checkpoints_are_compressed_and_round_trip(tmp_path):
    """The default vrp table (250,000 x 16, Q and visit counts: 64 MB of arrays)."""
    res = train(make_config({**run_defaults("vrp"), "episodes": 2000}))
    t0 = time.perf_counter()
    path = save_checkpoint(tmp_path / "ck" / "checkpoint.npz", res)
    elapsed = time.perf_counter() - t0
    raw = sum(np.asarray(v).nbytes for v in res.learner.state_dict().values())
    size = path.stat().st_size
    assert raw > 60e6 and size < raw / 20, (raw, size)
    assert elapsed < 10, elapsed
    back = load_checkpoint(path)
    assert np.array_equal(back.snapshot.q, res.snapshot.q) and back.snapshot.version > 0
    assert checkpoint_episodes(path) == 2000
    assert [p.name for p in path.parent.iterdir()] == ["checkpoint.npz"]  # no tmp left


def test_stale_temporary_files_are_removed_and_live_ones_kept(trained, tmp_path):
    dead = subprocess.Popen(["true"])
    dead.wait()
    live = subprocess.Popen(["sleep", "30"])
    try:
        stale = tmp_path / f".checkpoint.npz.tmp-{dead.pid}"
        busy = tmp_path / f".checkpoint.npz.tmp-{live.pid}"
        stale.write_bytes(b"\0" * 1_000_000)
        busy.write_bytes(b"\0")
        save_checkpoint(tmp_path / "checkpoint.npz", trained)
        assert not stale.exists() and busy.exists()
    finally:
        live.kill()
        live.wait()


def test_a_more_trained_checkpoint_is_never_overwritten(trained, tmp_path):
    path = save_checkpoint(tmp_path / "checkpoint.npz", trained)
    before = path.read_bytes()
    with pytest.raises(CheckpointError, match="holds 300 trained episodes"):
        save_checkpoint(path, trained, episodes=10)
    assert path.read_bytes() == before
    save_checkpoint(path, trained, episodes=300)  # as trained: a resumed run may rewrite it


def test_gpp_up_refuses_zero_actors(tmp_path):
    r = gpp("up", "--actors", "0", "--checkpoint-dir", str(tmp_path / "ck"), "vrp", "m=2")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "'actors' = 0" in r.stderr and not (tmp_path / "ck").exists()


@contextlib.contextmanager
def small_disk(where: Path, mode: str):
    """A 1 MiB tmpfs at ``where``: 'full' (filled up) or 'readonly'; needs root."""
    where.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(where)])
    if r.returncode != 0:
        pytest.skip("mounting a tmpfs needs root")
    try:
        filler = where / "filler"
        if mode == "full":
            with contextlib.suppress(OSError), open(filler, "wb") as f:
                while True:
                    f.write(b"\0" * 4096)
                    f.flush()
        else:
            subprocess.run(["mount", "-o", "remount,ro", str(where)], check=True)
        yield filler
    finally:
        subprocess.run(["umount", "-l", str(where)])


@pytest.mark.parametrize("mode", ["full", "readonly"])
def test_learner_reports_an_unwritable_checkpoint_dir_and_keeps_learning(procs, tmp_path, mode):
    port, run = free_port(), f"disk{mode}"
    ck = tmp_path / "ck"
    with small_disk(ck, mode) as filler:
        learner = procs.start(
            "learner",
            *["learner", "--run", run, "--listen", f"tcp/127.0.0.1:{port}", "--quiet"],
            *["--checkpoint-dir", str(ck), "--checkpoint-s", "0.3"],
            *["--summary", str(tmp_path / "learner.json"), "--episodes", "100000000"],
            *["--batch", "64", "vrp", "m=2"],
        )
        actor = procs.start(
            "actor",
            *["actor", "--run", run, "--id", "0", "--connect", f"tcp/127.0.0.1:{port}"],
            *["--batch", "64", "--max-batches", "150", "--summary", str(tmp_path / "a.json")],
        )
        assert procs.wait(actor, 90) == 0, procs.log("actor")
        if mode == "full":  # space comes back: the next periodic checkpoint succeeds
            # Not before one write has failed: a fast actor can send its batches within
            # one checkpoint period.
            deadline = time.monotonic() + 20
            while "checkpoint not written" not in procs.log("learner"):
                assert time.monotonic() < deadline, procs.log("learner")
                time.sleep(0.1)
            filler.unlink()
            deadline = time.monotonic() + 20
            while not (ck / "checkpoint.npz").exists():
                assert time.monotonic() < deadline, procs.log("learner")
                time.sleep(0.1)
        os.kill(learner.pid, signal.SIGTERM)
        assert procs.wait(learner, 30) == 0, procs.log("learner")
        log = procs.log("learner")
        leftovers = [p.name for p in ck.iterdir() if ".tmp-" in p.name]
    assert "Traceback" not in log, log
    summary = json.loads((tmp_path / "learner.json").read_text())
    sent = json.loads((tmp_path / "a.json").read_text())
    assert summary["actors"]["0"]["batches"] == sent["sent_batches"] == 150
    assert summary["checkpoints"]["failed"] >= 1, summary["checkpoints"]
    assert leftovers == []
    if mode == "full":
        assert "MB free" in log and "No space left on device" in log, log
        assert summary["checkpoints"]["written"] >= 1
    else:
        assert "is not writable (Read-only file system)" in log, log
        assert "Read-only file system" in log.split("is not writable", 1)[1]
    # One line per kind of trouble, not one per attempt.
    assert log.count("checkpoint not written") < summary["checkpoints"]["failed"] + 1


def test_a_kill_during_a_write_leaves_the_old_checkpoint_and_the_next_start_cleans_up(
    procs, tmp_path
):
    """SIGKILL the process writing a checkpoint of the default vrp table, then the learner:
    the file left is the previous complete checkpoint, the learner reports the failed
    write and goes on, and the killed writer's temporary file is removed when the next
    learner starts.

    The file is written by a child process of the learner (learner_service/
    checkpoint_child.py) in milliseconds after a second or so of compression in memory; a
    kill as its temporary file appears can come after the rename, so the test kills the
    writer of each new write until one kill leaves the file behind."""
    port, run = free_port(), "killwrite"
    ck = tmp_path / "ck"
    args = ["--run", run, "--listen", f"tcp/127.0.0.1:{port}", "--quiet"]
    args += ["--checkpoint-dir", str(ck), "--episodes", "100000000", "--test-episodes", "5"]
    learner = procs.start("learner1", "learner", *args, "--checkpoint-s", "0.1")
    procs.start(
        "actor",
        *["actor", "--run", run, "--id", "0", "--connect", f"tcp/127.0.0.1:{port}"],
        *["--wait-s", "5"],
    )
    deadline = time.monotonic() + 120
    tmp, kills = None, 0
    while tmp is None or not tmp.exists():
        assert time.monotonic() < deadline and learner.poll() is None, procs.log("learner1")
        tmp = None
        while tmp is None:  # a write in progress after at least one complete checkpoint
            assert time.monotonic() < deadline, procs.log("learner1")
            if (ck / "checkpoint.npz").exists():
                tmp = next((p for p in ck.iterdir() if ".checkpoint.npz.tmp-" in p.name), None)
            time.sleep(0.001)
        with contextlib.suppress(ProcessLookupError):  # it had finished
            os.kill(int(tmp.name.rsplit("-", 1)[1]), signal.SIGKILL)
            kills += 1
        time.sleep(0.2)
    print(f"\n{kills} writer kills until one left its file")
    deadline = time.monotonic() + 10
    while "writer process exited -9" not in procs.log("learner1"):
        assert time.monotonic() < deadline and learner.poll() is None, procs.log("learner1")
        time.sleep(0.05)
    os.kill(learner.pid, signal.SIGKILL)
    learner.wait()
    assert tmp.exists()  # what every kill during a write used to leave for good
    assert load_checkpoint(ck / "checkpoint.npz").snapshot.q.shape == (250000, 16)  # complete
    port = free_port()
    args[3] = f"tcp/127.0.0.1:{port}"
    again = procs.start("learner2", "learner", *args, "--resume", "--checkpoint-s", "3600")
    deadline = time.monotonic() + 60
    while "removed" not in procs.log("learner2"):
        assert time.monotonic() < deadline and again.poll() is None, procs.log("learner2")
        time.sleep(0.05)
    assert not tmp.exists() and f"removed '{tmp.name}'" in procs.log("learner2")


def test_a_writer_whose_learner_dies_mid_send_renames_nothing(tmp_path):
    """The learner pipes the checkpoint to its writer process (checkpoint_child.py). A
    learner SIGKILLed mid-send closes the pipe before the kernel sends the writer its
    parent-death SIGTERM, so the writer sees an early end of input first: it must not
    rename that part over the checkpoint (seen on CI: a resumed learner found a
    checkpoint of exactly 65,536 bytes, one pipe buffer, "the archive is incomplete")."""
    from learner_service.checkpoints import CHILD, child_header

    path = tmp_path / "checkpoint.npz"
    path.write_bytes(b"the previous checkpoint")
    data = os.urandom(200_000)
    proc = subprocess.Popen(
        [sys.executable, "-I", "-S", str(CHILD), str(path), str(os.getpid())],
        stdin=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdin.write((child_header(len(data)) + data)[:65_536])  # the learner died here
    proc.stdin.close()
    err = proc.stderr.read().decode()
    assert proc.wait(10) == 2, err
    assert path.read_bytes() == b"the previous checkpoint"
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.npz"]  # no temporary file
    assert err.count("\n") == 1 and "incomplete" in err, err

    proc = subprocess.Popen(
        [sys.executable, "-I", "-S", str(CHILD), str(path), str(os.getpid())],
        stdin=subprocess.PIPE,
    )
    proc.stdin.write(child_header(len(data)) + data)  # a whole one is written
    proc.stdin.close()
    assert proc.wait(10) == 0 and path.read_bytes() == data
