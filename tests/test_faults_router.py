"""Exactly-once through router restarts, and a policy subscriber that never reads.

The router is a Zenoh session in this test process, closed and reopened on the same
loopback port twice while a learner and two actors (OS processes, Zenoh clients) run: all
of them lose the router for a few seconds and reconnect by themselves; the actors re-send
what the learner does not have. Then a client that subscribes to the policy and never
reads it: the learner must go on learning (snapshots go out with congestion control DROP).
"""

import sys
import time
from pathlib import Path

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from faults import (  # noqa: E402
    LearnerStats,
    actor_args,
    exactly_once,
    learner_args,
    read_json,
    router,
    settle,
    stop_fleet,
    until,
)
from procs import client_config, free_port, open_when_up  # noqa: E402

from fleet_wire.protocol import Keys  # noqa: E402

RUN = "rtr"


def reopen(port: int, timeout: float = 20.0) -> zenoh.Session:
    """The router again on the same port (the old listener may take a moment to go)."""
    return open_when_up(lambda: router(port), timeout)


def test_router_restarts_lose_and_double_nothing(procs, tmp_path):
    t0 = time.monotonic()
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    rt = router(port)
    stats = LearnerStats(rt, RUN)
    outages = []
    try:
        learner = procs.start(
            "learner",
            *learner_args(RUN, tmp_path, connect=endpoint),
            "--summary",
            str(tmp_path / "learner.json"),
        )
        actors = [
            procs.start(f"actor{i}", *actor_args(RUN, i, endpoint, tmp_path, "--cache", "16"))
            for i in range(2)
        ]
        # Both actors in the fleet before the first outage: one still asking for the
        # learner when the router goes has nothing to rejoin, and an actor's start (its
        # kernels loaded from numba's cache first) can outlast its peer's first 100 batches.
        until(
            lambda: "(2 live)" in procs.log("learner"),
            60,
            "both actors joining",
            log=lambda: procs.log("learner"),
        )
        for k in range(2):
            before = stats.batches()
            until(
                lambda before=before: stats.batches() > before + 100,
                60,
                "learning",
                log=lambda: procs.log("learner"),
            )
            stats.close()
            rt.close()
            down = time.monotonic()
            time.sleep(3.0)
            rt = reopen(port)
            stats.attach(rt)
            for i in range(2):  # every actor reconnects and rejoins the learner
                until(
                    lambda i=i, k=k: procs.log(f"actor{i}").count("learner is back") > k,
                    60,
                    f"actor {i} to rejoin",
                    log=lambda i=i: procs.log(f"actor{i}"),
                )
            until(lambda: stats.batches() > 0, 60, "stats after the restart")
            outages.append(round(time.monotonic() - down, 1))
        before = stats.batches()
        until(lambda: stats.batches() > before + 100, 60, "learning after the restarts")
        settle(stats)
        stop_fleet(procs, actors, learner)
    finally:
        procs.stop_all()
        stats.close()
        rt.close()
    got = read_json(tmp_path / "learner.json")
    sent = [read_json(tmp_path / f"actor{i}.json") for i in range(2)]
    assert exactly_once(got, sent) == [], (got["actors"], sent)
    assert all(s["dropped_unacked"] == 0 for s in sent), sent
    # Both outages were real for the fleet: at least one actor rejoined after each. (An
    # actor starved of CPU through a whole 3 s outage may not see its learner go; the
    # refill then repairs its stream, which exactly_once above checks.)
    assert max(s["rejoins"] for s in sent) >= 2, [s["rejoins"] for s in sent]
    print(
        f"\n2 router restarts (router gone, until stats flowed again: {outages} s): sent "
        f"{[s['sent_batches'] for s in sent]}, applied "
        f"{[got['actors'][str(s['actor'])]['batches'] for s in sent]}, re-sent "
        f"{[s['resent'] for s in sent]}, duplicates {got['duplicates']}, gaps {got['gaps']}, "
        f"zenoh_missed {got['zenoh_missed']}; {time.monotonic() - t0:.0f} s"
    )


def test_a_policy_subscriber_that_never_reads_does_not_stall_the_learner(procs, tmp_path):
    """Before, with BLOCK: 5.1 s of no learning (issue 10). The learner embeds the router
    here, as in `gpp up`; the never-reading subscriber's channel holds one message."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    learner = procs.start(
        "learner",
        *learner_args(RUN, tmp_path, listen=endpoint, extra=["--no-checkpoint"]),
        "--stats-ms",
        "50",
    )
    session = open_when_up(lambda: zenoh.open(client_config(port)), 30, procs.log("learner"))
    stats = LearnerStats(session, RUN)
    deaf_session = deaf = None
    try:
        procs.start("actor0", *actor_args(RUN, 0, endpoint, tmp_path))
        until(lambda: stats.batches() > 50, 60, "learning", log=lambda: procs.log("learner"))
        # Its own session: a full channel blocks the session's receive path (the stats).
        deaf_session = zenoh.open(client_config(port))
        deaf = deaf_session.declare_subscriber(Keys(RUN).policy, zenoh.handlers.FifoChannel(1))
        # Progress while it is deaf: the longest time between two rises of the applied count.
        start = last_rise = time.monotonic()
        last, longest = stats.batches(), 0.0
        while time.monotonic() - start < 10.0:
            b = stats.batches()
            now = time.monotonic()
            if b > last:
                longest, last, last_rise = max(longest, now - last_rise), b, now
            time.sleep(0.01)
        longest = max(longest, time.monotonic() - last_rise)
        applied = last
        assert learner.poll() is None
    finally:
        if deaf is not None:
            deaf.undeclare()
        if deaf_session is not None:
            deaf_session.close()
        stats.close()
        session.close()
    assert applied > 0
    # Not a speed assertion: with a stall the count stops for seconds (5.1 s before).
    assert longest < 3.0, longest
    print(f"\nnever-reading policy subscriber for 10 s: longest pause in learning {longest:.2f} s")
