"""An actor killed while its learner is away, with and without ``--spool``.

A standalone router in the test process; a learner (checkpoints every 600 s, so none is
written before its crash) and actor 0. The learner is SIGKILLed: the actor keeps what it
sent and waits. The actor is SIGKILLed too: its in-memory buffer dies with it. Then a
learner with ``--resume`` (no checkpoint yet: it starts fresh) and actor 0 again.

With the spool, the restarted actor takes the next epoch, re-sends its predecessor's
batches (epoch 0) from disk and the learner ends with applied = sent for both epochs, no
gap, nothing applied twice (applied would exceed sent). Without it, epoch 0 is gone: the
learner applies the new epoch's batches only (the loss the spool removes).
"""

import os
import signal
import time

import pytest
from faults import (
    LearnerStats,
    actor_args,
    learner_args,
    read_json,
    router,
    settle,
    stop_fleet,
    until,
)
from procs import free_port

RUN = "spool"


@pytest.mark.parametrize(
    "spool,cap_mb",
    [(True, None), ("sync", None), (True, 0.05), (False, None)],
    ids=["spool", "synced", "capped", "none"],
)
def test_an_actor_killed_while_the_learner_is_away_resends_from_its_spool(
    procs, tmp_path, spool, cap_mb
):
    t0 = time.monotonic()
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    folder = tmp_path / "spooldir"
    extra = ("--spool", str(folder)) if spool else ()
    if spool == "sync":  # every batch fsynced before it is sent: the same outcome
        extra += ("--spool-sync",)
    if cap_mb is not None:  # a dozen batches: the spool drops on purpose, counted
        extra += ("--unacked-mb", str(cap_mb))
    rt = router(port)
    stats = LearnerStats(rt, RUN)
    summary = ["--summary", str(tmp_path / "learner.json")]
    rare = ["--checkpoint-s", "600"]
    try:
        learner = procs.start("learner1", *learner_args(RUN, tmp_path, connect=endpoint), *rare)
        actor = procs.start("actor1", *actor_args(RUN, 0, endpoint, tmp_path, *extra))
        until(lambda: stats.batches() >= 100, 90, "batches", log=lambda: procs.log("learner1"))
        os.kill(learner.pid, signal.SIGKILL)
        learner.wait(timeout=10)
        time.sleep(0.3)
        applied_before = stats.batches()
        until(lambda: "learner left" in procs.log("actor1"), 30, "the actor to see the learner go")
        os.kill(actor.pid, signal.SIGKILL)
        actor.wait(timeout=10)
        files = sorted(folder.glob("actor0/0-*.batch")) if spool else []
        seqs = sorted(int(p.name.split("-")[1].split(".")[0]) for p in files)
        sizes = [p.stat().st_size for p in files]
        learner = procs.start(
            "learner2",
            *learner_args(RUN, tmp_path, connect=endpoint, extra=["--resume"]),
            *rare,
            *summary,
        )
        actor = procs.start("actor2", *actor_args(RUN, 0, endpoint, tmp_path, *extra))
        t_restart = time.monotonic()

        def learning() -> bool:  # stats of the second learner, not the first one's last
            return stats.batches() > 50 + len(seqs) and stats.t_last > t_restart + 1.0

        until(learning, 90, "the restarted fleet to learn", log=lambda: procs.log("learner2"))
        settle(stats, log=lambda: procs.log("learner2"))
        stop_fleet(procs, [actor], learner)
    finally:
        procs.stop_all()
        stats.close()
        rt.close()
    got = read_json(tmp_path / "learner.json")
    a2 = read_json(tmp_path / "actor0.json")  # the restarted actor's summary
    mine = got["actors"]["0"]
    print(
        f"\n{'spool' if spool else 'no spool'} (cap {cap_mb or 128} MB): first learner applied "
        f"{applied_before} before its SIGKILL; spooled by the killed actor {len(seqs)} "
        f"(epoch 0, seq {seqs[0] if seqs else '-'}.., {sum(sizes):,} B); restarted actor "
        f"(epoch {a2['epoch']}) sent {a2['sent_batches']}, re-sent from the spool "
        f"{(a2['spool'] or {}).get('resent', 0)}, dropped on purpose {a2['dropped_unacked']}; "
        f"second learner applied {mine['batches']}, "
        f"gaps {mine['gaps']}, sender_dropped {mine['sender_dropped']}, duplicates "
        f"{got['duplicates']}; {time.monotonic() - t0:.0f} s"
    )
    assert mine["gaps"] == 0
    if cap_mb is not None:
        # Bounded: what it kept fits the cap (plus the batch that pushed it over).
        assert seqs and sum(sizes) <= cap_mb * 1e6 + max(sizes), sizes
        sent = seqs[-1] + 1 + a2["sent_batches"]  # all of epoch 0 up to its newest, epoch 1
        assert mine["batches"] + mine["sender_dropped"] == sent, (mine, seqs[-1])
        assert 0 < mine["sender_dropped"] <= seqs[0] + a2["dropped_unacked"]
        assert a2["spool"]["resent"] == len(seqs)
        return
    assert mine["sender_dropped"] == 0 and a2["dropped_unacked"] == 0
    if spool:
        # Nothing the killed actor sent was durable: all of it is in the spool, 0..last.
        assert seqs == list(range(len(seqs))) and len(seqs) >= applied_before, seqs[-3:]
        assert a2["epoch"] == 1 and a2["spool"]["resent"] == len(seqs)
        assert mine["batches"] == len(seqs) + a2["sent_batches"]  # applied = sent, once each
    else:
        assert a2["spool"] is None
        assert mine["batches"] == a2["sent_batches"]  # epoch 0's batches were lost


def test_a_spool_that_cannot_be_made_is_one_line_and_exit_1(procs, tmp_path):
    """A file where the spool folder should be: the actor says so in one line and exits 1
    before it publishes anything (no traceback)."""
    port = free_port()
    rt = router(port)
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("x")
    try:
        actor = procs.start(
            "actor",
            *actor_args(RUN, 0, f"tcp/127.0.0.1:{port}", tmp_path, "--spool", str(blocker)),
        )
        assert procs.wait(actor, 60) == 1
    finally:
        rt.close()
    log = procs.log("actor")
    assert "Traceback" not in log and f"spool '{blocker}' cannot be used" in log, log
    assert len([ln for ln in log.splitlines() if "error" in ln]) == 1, log


def test_spool_sync_fsyncs_each_batch_and_its_folder(tmp_path, monkeypatch):
    """What --spool-sync adds (a host crash is not reproducible here): the file and then
    the folder are fsynced before ``add`` returns, i.e. before the batch is published."""
    from actors.spool import Spool

    synced = []
    real = os.fsync
    monkeypatch.setattr(
        os, "fsync", lambda fd: (synced.append(os.readlink(f"/proc/self/fd/{fd}")), real(fd))
    )
    plain, durable = Spool(tmp_path / "a", 0), Spool(tmp_path / "b", 0, sync=True)
    plain.add(0, 1, b"one")
    assert synced == []
    durable.add(0, 1, b"one")
    assert len(synced) == 2 and synced[1] == str(durable.dir), synced
    assert synced[0].endswith(".0-1.batch.tmp"), synced  # the data, before the rename
    assert durable.load() == {0: [(1, b"one")]} == plain.load()


@pytest.mark.parametrize("cmd", [["actor", "--run", RUN, "--id", "0"], ["up"]])
def test_spool_sync_without_a_spool_is_one_line_and_exit_2(cmd):
    import subprocess

    from procs import GPP, ROOT

    got = subprocess.run(
        [*GPP, *cmd, "--spool-sync"],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert got.returncode == 2 and "--spool-sync needs --spool" in got.stderr, got
    assert len(got.stderr.strip().splitlines()) == 1 and "Traceback" not in got.stderr
