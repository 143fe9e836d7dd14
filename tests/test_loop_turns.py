"""The learner's loop keeps turning (issue 10: "no stall over 1 s"); real processes on
127.0.0.1, the bound read from the loop's own figure (stats' loop_gap_s) and from the
times its stats were sent.

- A long policy test: vrp-agent 10x30 with 2,000 test episodes, whose first test (greedy's
  baseline, then the table) takes seconds. It ran whole on the loop, so for those seconds
  nothing was applied, no stats went out and no operator message was acknowledged (on
  main: a 2.05 s stats gap, an operator test acknowledged after 2.04 s). It now runs in
  slices (learner_service/policy_tests.py).
- A blocked link: see the second test's docstring.
"""

import os
import signal
import threading
import time

import numpy as np
import zenoh
from faults import read_json, until
from procs import client_config, free_port, open_when_up

from fleet_wire.keys import Keys
from fleet_wire.protocol import WireError, decode_stats
from operator_console.client import ConsoleClient

BIG = ["vrp-agent", "n=10", "m=30", "interrupt=false"]
STATS_MS = 100
WATCH_S = 8.0  # longer than the first test takes here idle (about 2 s of its own work)


class Sent:
    """When the learner sent each of its stats: the Zenoh timestamp its router puts on every
    sample (the learner's clock), so the test's own pace of reading does not count."""

    def __init__(self, session: zenoh.Session, run: str):
        self.times: list[float] = []
        self.loop_gaps: list[tuple[float, float]] = []  # (sent at, the loop's longest turn)
        self.last: dict = {}
        self.sub = session.declare_subscriber(
            Keys(run).stats("learner", 0), zenoh.handlers.FifoChannel(100_000)
        )

    def poll(self) -> list[float]:
        while (sample := self.sub.try_recv()) is not None:
            try:
                self.last = decode_stats(sample.payload.to_bytes()).values
            except WireError:
                continue
            at = sample.timestamp.get_time().timestamp()
            self.times.append(at)
            self.loop_gaps.append((at, float(self.last.get("loop_gap_s", 0.0))))
        return self.times

    def gaps(self, since: float) -> list[float]:
        t = [x for x in self.poll() if x >= since]
        return list(np.diff(t))


def test_a_long_policy_test_leaves_the_loop_turning(procs, tmp_path):
    port = free_port()
    learner = procs.start(
        "learner",
        "learner", "--run", "turns", "--listen", f"tcp/127.0.0.1:{port}",
        "--stats-ms", str(STATS_MS), "--quiet", "--test-episodes", "2000",
        "--summary", str(tmp_path / "learner.json"), "--checkpoint-dir", str(tmp_path / "ck"),
        *BIG,
    )  # fmt: skip
    session = open_when_up(lambda: zenoh.open(client_config(port)), 60)
    try:
        stats = Sent(session, "turns")
        until(
            lambda: len(stats.poll()) > 0,
            60,
            "the learner's stats",
            log=lambda: procs.log("learner"),
        )
        t0 = time.monotonic()
        since = stats.times[0]
        with ConsoleClient(client_config(port), "turns", sender="turns-console") as console:
            # Asked at once, inside the first test: acknowledged at the loop's next turn,
            # answered when the test under way and then its own are done.
            rec = console.policy_test(wait=False)
            acked = console.wait_ack(rec["seq"], timeout=30)
            acked_s = time.monotonic() - t0
            result = console.wait_test(rec["seq"], timeout=120)
        time.sleep(max(0.0, t0 + WATCH_S - time.monotonic()))
        gaps, last = stats.gaps(since), stats.last
        stats.sub.undeclare()
    finally:
        session.close()
    os.kill(learner.pid, signal.SIGTERM)
    assert procs.wait(learner, 30) == 0, procs.log("learner")[-3000:]
    summary = read_json(tmp_path / "learner.json")
    print(
        f"\n10x30, 2,000 test episodes: longest stats gap {max(gaps):.2f} s over "
        f"{len(gaps)} gaps; the loop's longest turn {summary['loop_gap_max_s']:.2f} s; "
        f"operator test acked in {acked_s:.2f} s, result {result}"
    )
    assert acked and acked_s < 1.0, (acked, acked_s)
    test = result
    assert test is not None and test["seq"] == rec["seq"], (rec, test)
    assert test["gap_to_greedy"] is not None and test["episodes"] == 2000, test
    assert last["operator"]["policy_test"]["seq"] == rec["seq"], last["operator"]
    # Stats every 100 ms: a gap over 1 s is a held loop (or a held receiver: the loop's own
    # figure says which).
    assert len(gaps) >= WATCH_S / (4 * STATS_MS / 1000), gaps
    assert summary["loop_gap_max_s"] < 1.0, summary["loop_gap_max_s"]
    assert max(gaps) < 1.0, gaps


def test_a_blocked_link_does_not_hold_the_learners_snapshots(procs, tmp_path):
    """A client that stops reading (its handler full), and another that floods it with
    messages sent with congestion control BLOCK, through the learner's own router. Zenoh
    holds that link's queue for the blocked sender (up to its 5 s wait_before_close), and
    the learner's snapshot put to the same link waited behind it, though sent with DROP:
    the fuzz test caught the loop held 3.5 s in `_broadcast`, one run in twelve at load
    7-9. The learner sends on its own priority now (fleet_wire.zsession.LATEST_PRIORITY)."""
    port = free_port()
    run = "blocked"
    learner = procs.start(
        "learner",
        "learner", "--run", run, "--listen", f"tcp/127.0.0.1:{port}", "--stats-ms", "100",
        "--quiet", "--summary", str(tmp_path / "learner.json"),
        "--checkpoint-dir", str(tmp_path / "ck"), "--episodes", "100000000", "vrp", "m=2",
    )  # fmt: skip
    # (Episodes enough to be running at the SIGTERM below: with the default 1,000,000 the
    # learner finished first in one CI run and was killed in its exit, -15.)
    procs.start("actor", "actor", "--run", run, "--id", "0", "--connect", f"tcp/127.0.0.1:{port}")
    keys = Keys(run)
    junk = f"{keys.prefix}/junk"
    watch = open_when_up(lambda: zenoh.open(client_config(port)), 60)
    stuck = zenoh.open(client_config(port))
    flood = zenoh.open(client_config(port))
    try:
        stats = Sent(watch, run)
        until(lambda: stats.last.get("batches", 0) > 20 if stats.poll() else False, 60,
              "the actor's batches applied", log=lambda: procs.log("learner"))  # fmt: skip
        # Never read: once one sample waits in each channel, Zenoh's delivery to this
        # session blocks, and so does its socket.
        subs = [
            stuck.declare_subscriber(k, zenoh.handlers.FifoChannel(1)) for k in (junk, keys.policy)
        ]
        pub = flood.declare_publisher(junk, congestion_control=zenoh.CongestionControl.BLOCK)
        blob = bytes(256 * 1024)
        sent, t0 = 0, time.time()  # stats are stamped with wall-clock time
        stop = time.monotonic() + 8.0

        def push() -> None:
            nonlocal sent
            while time.monotonic() < stop:
                pub.put(blob)  # blocks once the stuck session's link is full
                sent += 1

        pusher = threading.Thread(target=push, daemon=True)
        pusher.start()
        time.sleep(max(0.0, stop - time.monotonic()) + 1.0)
        stats.poll()
        turns = [v for v in stats.loop_gaps if v[0] >= t0]
        longest = max((g for _, g in turns), default=float("inf"))
        batches = stats.last.get("batches", 0)
        for s in subs:
            s.undeclare()
    finally:
        for s in (stuck, flood, watch):
            s.close()
    os.kill(learner.pid, signal.SIGTERM)
    assert procs.wait(learner, 30) == 0, procs.log("learner")[-3000:]
    print(f"\nflooded a stuck client with {sent} x 256 KB (BLOCK): the learner's longest "
          f"turn {longest:.2f} s over {len(turns)} stats, {batches} batches applied")  # fmt: skip
    assert sent > 0 and turns, (sent, turns)
    assert longest < 1.0, [x for x in procs.log("learner").splitlines() if "loop held" in x]
