"""`gpp up` through faults, with real processes: a SIGSTOPped actor, a learner SIGKILLed
twice (the launcher restarts it with --resume) and an actor SIGKILLed three times (the
launcher restarts it). The fleet runs --insecure on a free loopback port, so that this
test's client session can read the stats; the pids are the ones the launcher prints.
At the end (Ctrl-C, i.e. SIGINT to the launcher): nothing applied twice, no gaps, and
every batch the never-killed actor sent was applied.
"""

import os
import re
import signal
import sys
import time
from pathlib import Path

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from faults import VRP22, LearnerStats, read_json, until  # noqa: E402
from procs import client_config, free_port, open_when_up  # noqa: E402

from fleet_wire.protocol import Keys, decode_stats  # noqa: E402
from gpp.train import load_checkpoint  # noqa: E402

RUN = "upfaults"


def pid_of(log: str, name: str) -> int:
    return int(re.findall(rf"started {name} \(pid (\d+)\)", log)[-1])


class ActorStats:
    def __init__(self, session):
        self.sub = session.declare_subscriber(
            Keys(RUN).stats("actor", "*"), zenoh.handlers.FifoChannel(4096)
        )
        self.sent: dict[int, int] = {}
        self.epoch: dict[int, int] = {}
        self.t: dict[int, float] = {}  # when each actor's newest stats were read (monotonic)

    def poll(self):
        while (s := self.sub.try_recv()) is not None:
            st = decode_stats(s.payload.to_bytes())
            self.sent[int(st.ident)] = int(st["sent_batches"])
            self.epoch[int(st.ident)] = int(st["epoch"])
            self.t[int(st.ident)] = time.monotonic()
        return self.sent

    def sending(self, ident: int, epoch: int) -> bool:
        """Actor ``ident`` runs as incarnation ``epoch`` and has sent batches."""
        self.poll()
        return self.epoch.get(ident) == epoch and self.sent.get(ident, 0) > 10


def holds(learner: dict, actor: int, epoch: int, upto: int) -> bool:
    """The learner has applied every batch of (actor, epoch) up to seq ``upto``: nothing
    missing below the newest one seen, and it has seen ``upto`` or later."""
    a = learner.get("actors", {}).get(str(actor))
    return bool(a) and a["epoch"] == epoch and a["gaps"] == 0 and a["seq"] >= upto


def test_gpp_up_reports_a_stopped_actor_and_restarts_a_killed_learner(procs, tmp_path):
    t0 = time.monotonic()
    port = free_port()
    up = procs.start(
        "up",
        "up",
        "--insecure",
        "--run",
        RUN,
        "--port",
        str(port),
        "--checkpoint-dir",
        str(tmp_path / "ck"),
        "--checkpoint-s",
        "1",
        "--stall-s",
        "3",
        "--no-record",
        "--summary",
        str(tmp_path / "learner.json"),
        "--episodes",
        "100000000",
        "--batch",
        "64",
        *VRP22,
    )
    log = lambda: procs.log("up")  # noqa: E731
    session = open_when_up(lambda: zenoh.open(client_config(port)), 30, log())
    stats = LearnerStats(session, RUN)
    actors = ActorStats(session)
    try:
        until(lambda: stats.batches() > 50, 60, "the fleet to learn", log=log)

        # 1. SIGSTOP actor 1: the launcher names it, the learner and actor 0 go on.
        a1 = pid_of(log(), "actor 1")
        os.kill(a1, signal.SIGSTOP)
        try:
            until(lambda: "actor 1 (pid" in log() and "is stalled" in log(), 30, "stall", log=log)
            b0, s0 = stats.batches(), actors.poll().get(0, 0)
            until(lambda: "(stalled: actor 1)" in log(), 15, "the progress line", log=log)
            until(lambda: stats.batches() > b0 + 100, 30, "learning without actor 1", log=log)
            until(lambda: actors.poll().get(0, 0) > s0 + 20, 30, "actor 0 to keep sending")
        finally:
            os.kill(a1, signal.SIGCONT)
        until(lambda: "actor 1 reports again" in log(), 30, "actor 1 back", log=log)
        assert re.search(r"actors 2/2 .*stalled", log()) is None  # never "2/2" while stalled

        # 2. SIGKILL the learner twice: restarted with --resume, learning goes on.
        restarts = []  # (s to the restarted learner's first stats, s to pass the old count)
        for k in range(2):
            pid = pid_of(log(), "learner")
            until(lambda k=k: log().count("joined (2 live)") > k, 60, "both actors", log=log)
            before = stats.batches()
            os.kill(pid, signal.SIGKILL)
            killed = time.monotonic()
            until(lambda k=k: log().count("restarting it with --resume") > k, 30, "restart")
            until(lambda pid=pid: pid_of(log(), "learner") != pid, 30, "a new learner")
            until(
                lambda before=before: stats.batches() > before + 50,
                90,
                "the restarted learner to catch up",
                log=log,
            )
            first = min(t for t in stats.arrivals if t > killed + 0.2)  # not the dead one's
            restarts.append((round(first - killed, 1), round(time.monotonic() - killed, 1)))

        # Phase 3 starts once the learner holds all actor 0 sent before the crash: a batch
        # handed to Zenoh is safe only once the learner has it. Killed while re-sending, an
        # actor takes the rest with it, and the newest 1,024 (its cache, replayed by Zenoh's
        # history) read as gaps: a learner and an actor crash in one recovery (docs/faults.md).
        until(lambda: actors.poll() and actors.t.get(0, 0) > killed + 0.5, 60, "actor 0 stats")
        sent0 = actors.sent[0]  # sent after the kill: includes all the dead learner had
        until(
            lambda: holds(stats.poll(), 0, 0, sent0 - 1),
            120,
            f"the restarted learner to hold actor 0's first {sent0:,} batches",
            log=log,
        )
        held = round(time.monotonic() - killed, 1)

        # 3. SIGKILL actor 0 three times while it sends: restarted each time, a new epoch.
        for k in range(3):
            until(lambda k=k: actors.sending(0, k), 60, f"actor 0 epoch {k} to send", log=log)
            os.kill(pid_of(log(), "actor 0"), signal.SIGKILL)
        until(lambda: actors.sending(0, 3), 60, "the last actor 0 to send", log=log)
        time.sleep(1.0)
        os.kill(up.pid, signal.SIGINT)
        assert procs.wait(up, 60) == 130, log()[-3000:]
    finally:
        stats.close()
        actors.sub.undeclare()
        session.close()
    text = log()
    got = read_json(tmp_path / "learner.json")
    assert got["gaps"] == 0 and got["sender_dropped"] == 0, got
    # Per (actor, epoch) stream in the final checkpoint: contiguous, nothing held above a gap,
    # and the applied batches per actor are exactly the sum of its streams.
    rows = load_checkpoint(tmp_path / "ck" / "checkpoint.npz").extra["service"]["dedup"]
    streams = [r for r in rows if isinstance(r[0], int)]
    assert all(not r[3] and r[4] == 0 for r in streams), streams
    for aid in ("0", "1"):
        applied = sum(r[2] for r in streams if str(r[0]) == aid)
        assert got["actors"][aid]["batches"] == applied, (aid, got["actors"][aid], streams)
    assert len({r[1] for r in streams if r[0] == 0}) == 4  # actor 0: 1 + 3 restarts
    # Actor 1 was never killed (one epoch): everything it sent was applied exactly once.
    sent1 = re.findall(r"actor 1: stopped \(SIGTERM\): sent ([\d,]+) batches", text)
    assert sent1, text[-3000:]
    assert got["actors"]["1"]["batches"] == int(sent1[-1].replace(",", "")), (sent1, got)
    assert "learner failed" not in text and text.count("restarting it with --resume") == 2
    print(
        f"\ngpp up faults: applied {got['actors']['0']['batches']} (actor 0, 4 epochs) and "
        f"{got['actors']['1']['batches']} (actor 1, sent {sent1[-1]}), duplicates recognised "
        f"{got['duplicates']}, gaps {got['gaps']}; learner restarts (s from SIGKILL to its "
        f"first stats, to past the pre-crash count): {restarts}; the last one held the "
        f"{sent0:,} batches actor 0 had sent {held} s after the kill; "
        f"{time.monotonic() - t0:.0f} s"
    )
