"""A slow checkpoint disk, for real: an ext4 file system on a loop device whose writes the
kernel's block throttle (cgroup v1 blkio, ``blkio.throttle.write_bps_device`` of the root
group, which the flusher's writeback runs in) holds to a few KB/s. No hook in the writer:
the learner's own write, fsync and rename meet the slow device.

Needs root, losetup, mkfs.ext4 and the v1 blkio controller (skipped otherwise, saying
which is missing). Device-mapper's dm-delay would be the usual tool; this kernel has no
device-mapper (/dev/mapper/control: no such device), the block throttle is what it has.

Checked: a write that outlasts ``--checkpoint-slow-s`` is said and counted in the stats
while the learner goes on applying batches; a SIGTERM while it still runs ends the learner
within ``--checkpoint-stop-s`` (plus the stop's fixed costs), saying it abandoned the write,
with the previous checkpoint intact on disk and no temporary file; a final write that the
bound allows is saved and said so.
"""

import os
import signal
import time
from pathlib import Path

import pytest
import zenoh
from faults import VRP22, LearnerStats, actor_args, until
from procs import client_config, free_port, open_when_up
from slow_disk import SlowDisk, Unavailable

from gpp.train import checkpoint_episodes, load_checkpoint


@pytest.fixture
def slow_disk(tmp_path, procs):
    try:
        disk = SlowDisk(tmp_path)
    except Unavailable as exc:
        pytest.skip(str(exc))
    try:
        yield disk
    finally:
        # The test's processes first (this fixture is torn down before ``procs``): a
        # learner a failed assertion left running holds the mount, and umount gave up.
        # Unthrottled before: a process in fsync cannot die until that returns.
        disk.throttle(0)
        procs.stop_all()
        disk.close()


def start_fleet(procs, tmp_path, folder: Path, *extra: str):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    run = f"slow{port}"
    learner = procs.start(
        "learner",
        *["learner", "--run", run, "--listen", endpoint, "--checkpoint-dir", str(folder)],
        *["--checkpoint-s", "1", "--stats-ms", "100", "--episodes", "100000000"],
        *["--batch", "64", "--quiet", "--test-episodes", "5", *extra, *VRP22],
    )
    actor = procs.start("actor", *actor_args(run, 0, endpoint, tmp_path))
    session = open_when_up(lambda: zenoh.open(client_config(port)), 60, "learner")
    return learner, actor, session, LearnerStats(session, run)


def checkpoints(stats: LearnerStats) -> dict:
    return stats.poll().get("checkpoints") or {}


def test_a_slow_write_is_reported_learning_goes_on_and_the_stop_abandons_it(
    procs, tmp_path, slow_disk
):
    folder = slow_disk.mount / "ck"
    learner, _, session, stats = start_fleet(
        procs, tmp_path, folder, "--checkpoint-slow-s", "2", "--checkpoint-stop-s", "3"
    )
    log = lambda: procs.log("learner")  # noqa: E731
    try:
        until(
            lambda: (
                checkpoints(stats).get("written", 0) >= 2
                and (checkpoint_episodes(folder / "checkpoint.npz") or 0) > 0
            ),
            90,
            "two checkpoints, the last with trained episodes",  # a loaded actor starts late
            log=log,
        )
        slow_disk.throttle(2048)  # a checkpoint of this run is tens of KB: half a minute
        until(lambda: checkpoints(stats).get("slow", 0) >= 1, 60, "a slow write", log=log)
        held = checkpoint_episodes(folder / "checkpoint.npz")  # the write before the slow one
        assert held is not None and held > 0
        b0, t0 = stats.batches(), time.monotonic()
        time.sleep(3.0)
        b1, writing = stats.batches(), stats.poll().get("checkpoint_writing_s")
        print(f"\nduring the slow write: {b1 - b0} batches applied in 3 s; write at {writing} s")
        assert b1 > b0, "the learner stopped learning during the slow write"
        assert writing is not None and writing > 2, stats.poll()
        assert "checkpoint write still running after" in log()
        t_term = time.monotonic()
        os.kill(learner.pid, signal.SIGTERM)
        assert procs.wait(learner, 30) == 0, log()[-3000:]
        took = time.monotonic() - t_term
        print(f"SIGTERM to exit: {took:.2f} s (--checkpoint-stop-s 3), {t_term - t0:.0f} s slow")
    finally:
        stats.close()
        session.close()
    out = log()
    assert "abandoned" in out and f"previous checkpoint ({held:,} episodes), intact" in out, out
    # drain 0.5 s + bound 3 s + the stop's own costs; far less than the write left to do.
    assert took < 3 + 4, out[-3000:]
    slow_disk.throttle(0)  # the told writer returns from fsync, removes its file and exits
    until(lambda: not [p.name for p in folder.iterdir() if ".tmp-" in p.name], 30, "no tmp file")
    assert checkpoint_episodes(folder / "checkpoint.npz") == held
    assert load_checkpoint(folder / "checkpoint.npz").extra["service"]["batches"] > 0


def test_a_final_write_the_bound_allows_is_saved(procs, tmp_path, slow_disk):
    folder = slow_disk.mount / "ck"
    learner, _, session, stats = start_fleet(procs, tmp_path, folder, "--checkpoint-stop-s", "30")
    log = lambda: procs.log("learner")  # noqa: E731
    try:
        until(lambda: checkpoints(stats).get("written", 0) >= 3, 90, "checkpoints", log=log)
        size = (folder / "checkpoint.npz").stat().st_size  # it grows with the episodes
        slow_disk.throttle(max(4096, size // 3))  # about 3 s a write, two in all at most
        t_term = time.monotonic()
        os.kill(learner.pid, signal.SIGTERM)
        assert procs.wait(learner, 60) == 0, log()[-3000:]
        took = time.monotonic() - t_term
    finally:
        stats.close()
        session.close()
    out = log()
    print(f"\nSIGTERM to exit: {took:.2f} s")
    assert "final checkpoint saved in" in out and "abandoned" not in out, out[-3000:]
    saved = float(out.split("final checkpoint saved in ")[1].split(" s")[0])
    assert saved > 1.0, "the throttle did not slow the final write"
    slow_disk.throttle(0)
    assert checkpoint_episodes(folder / "checkpoint.npz") >= 1


@pytest.mark.parametrize("flag", ["--checkpoint-slow-s", "--checkpoint-stop-s"])
def test_a_bound_that_is_not_positive_is_one_line_and_exit_2(procs, flag):
    p = procs.start("learner", "learner", "--run", "bad", "--no-checkpoint", flag, "0", *VRP22)
    assert procs.wait(p, 60) == 2
    log = procs.log("learner")
    assert "Traceback" not in log and flag.lstrip("-").replace("-", "_") in log, log
