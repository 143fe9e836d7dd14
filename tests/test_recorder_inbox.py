"""A recorder whose loop is busy (a Rerun flush, a policy test, a rotation, a starved
process) still reads its subscriptions (operator_console/inbox.py): it counts every batch,
and it never holds the fleet's BLOCK messages at the router. Real Zenoh sessions on
127.0.0.1: a router (the learner's embedded one), the recorder's client session, a sender,
and a subscriber on the router's session standing where the learner's are."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
import zenoh
from procs import client_config, free_port, open_when_up

from fleet_wire import codec
from fleet_wire import messages as m
from fleet_wire.keys import Keys
from fleet_wire.zsession import reliable_publisher
from gpp.transitions import SCHEMA, Transitions
from operator_console.recorder import Recorder, Sink

RUN = "inbox"


@pytest.fixture
def fleet():
    """(router session, recorder, sender session); all closed afterwards."""
    port = free_port()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    router = zenoh.open(conf)
    rec = Recorder(RUN, None, Sink())
    rec.session = open_when_up(lambda: zenoh.open(client_config(port)), 20)
    sender = open_when_up(lambda: zenoh.open(client_config(port)), 20)
    rec.set_config({"problem": "vrp", "overrides": {"n": 2, "m": 2}})
    rec._declare()
    try:
        yield router, rec, sender
    finally:
        rec._undeclare()
        for s in (sender, rec.session, router):
            s.close()


def settle(rec: Recorder, done, timeout: float = 20.0) -> None:
    """The recorder's loop, back from being busy: poll until ``done()``."""
    deadline = time.monotonic() + timeout
    while not done() and time.monotonic() < deadline:
        rec._poll()
        time.sleep(0.01)
    rec._poll()


def test_a_busy_recorder_counts_every_batch(fleet):
    _, rec, sender = fleet
    pub = reliable_publisher(sender, Keys(RUN).transitions(3))
    time.sleep(0.5)  # the recorder's subscription reaches the router
    n = 3000
    b = Transitions(**{k: np.zeros(2, dt) for k, dt in SCHEMA.items()})
    b.terminated[1] = True  # the row that ends the batch's episode
    for seq in range(n):  # the loop does not poll meanwhile: it is busy
        length = np.array([float(seq % 7 + 1)])
        pub.put(codec.encode_transitions(m.TransitionBatch(3, 0, seq, b, 0, 0, length, -length)))
        if seq % 20 == 19:  # 2,000 batches/s at most, 5-10x two actors' rate (vrp 2x2)
            time.sleep(0.01)
    time.sleep(1.0)
    settle(rec, lambda: rec.counts["batches"] >= n)
    # The former ring of 64 polled by the loop only: 64 of 3,000, and none of the others
    # counted as dropped (the first seq it saw was 2,936).
    assert rec.dropped == 0 and rec.counts["batches"] == n, (rec.dropped, rec.counts)
    assert rec.episode == n
    pts = rec.pending["metrics/episode_length"]
    raw = np.concatenate([v for i, v in pts if len(i) and i[0] < 2048])[:2048]
    assert list(raw) == [float(s % 7 + 1) for s in range(2048)]


def test_a_busy_recorder_never_holds_the_fleets_block_messages(fleet):
    router, rec, sender = fleet
    keys = Keys(RUN)
    got, lock = [0], threading.Lock()

    def learner(_sample) -> None:
        with lock:
            got[0] += 1

    sub = router.declare_subscriber(keys.human("feedback"), learner)
    pub = reliable_publisher(sender, keys.human("feedback"))
    time.sleep(0.5)
    # With the recorder's former FIFO handlers (full at 1,024, then blocking Zenoh), the
    # learner's subscriber got 41,397 of these 400,000 in 26.9 s; now all, in about 4 s.
    n = 400_000
    slowest, t0 = 0.0, time.monotonic()
    for seq in range(n):  # the recorder's loop is busy all along
        fb = codec.encode_feedback(m.Feedback(0, 1.0, 1, None, 1.0, seq, "busy-recorder"))
        t = time.monotonic()
        pub.put(fb)
        slowest = max(slowest, time.monotonic() - t)
    deadline = time.monotonic() + 20
    while got[0] < n and time.monotonic() < deadline:
        time.sleep(0.05)
    took = time.monotonic() - t0
    sub.undeclare()
    assert got[0] == n, f"the learner's subscriber got {got[0]} of {n} in {took:.1f} s"
    assert slowest < 2.0, f"a put was held {slowest:.2f} s"  # BLOCK waits up to 5 s
    # What reached the recorder was either handled or counted as dropped (its queue keeps
    # 4,096 while the loop is busy).
    settle(rec, lambda: rec.counts["human"] + rec.inbox.dropped["human"] >= n)
    assert rec.counts["human"] + rec.inbox.dropped["human"] == n
    assert rec.inbox.dropped["human"] > 0
