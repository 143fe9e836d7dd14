"""A forger on the fleet's keys, against a real learner and a real actor process.

While the actor runs, a plain Zenoh client publishes what issue 10 found getting through:
a transitions batch with seq 2**62 under the actor's own id, batches from 600 forged ids
(the cap is 256), a batch with rewards of 1.7e308, a snapshot with version 2**62 and a
`final` snapshot carrying the learner's own id (copied from its broadcasts), and a
`final` from another learner id. The actor must finish its own work (not exit on a forged
final, not freeze on the forged version), every batch it sent must be applied once, each
forged message must be counted under its reason, and the learner's table stays finite.
"""

import json
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from procs import free_port  # noqa: E402
from test_distributed_fleet import VRP22, actor_args, client, learner_args  # noqa: E402

from fleet_wire.adapters import fetch_latest  # noqa: E402
from fleet_wire.protocol import (  # noqa: E402
    Keys,
    SnapshotMessage,
    TransitionBatch,
    decode_stats,
    encode_snapshot,
    encode_transitions,
)
from gpp.train import load_checkpoint  # noqa: E402
from gpp.transitions import Transitions  # noqa: E402

BLOCK = zenoh.CongestionControl.BLOCK


def rows(S, A, n, r=0.0):
    return Transitions(
        episode=np.zeros(n, np.int64),
        step=np.arange(n),
        s=np.zeros(n, np.int64),
        a=np.zeros(n, np.int64),
        r=np.full(n, r),
        k=np.ones(n, np.int64),
        s2=np.zeros(n, np.int64),
        terminated=np.zeros(n, bool),
        truncated=np.zeros(n, bool),
        greedy=np.ones(n, bool),
    )


def batch(actor, epoch, seq, b):
    return encode_transitions(
        TransitionBatch(actor, epoch, seq, b, 0, 0, np.zeros(0, np.int64), np.zeros(0))
    )


# Enough batches that the actor is still running when the forgeries arrive (a faster actor
# once finished 400 before the forged snapshots reached it).
BATCHES = 4000


def test_forged_messages_change_nothing_for_the_real_actor(procs, tmp_path):
    port, run = free_port(), "forged"
    keys = Keys(run)
    learner = procs.start(
        "learner",
        *learner_args(run, port, tmp_path, "--episodes", "100000000", "--batch", "64", *VRP22),
    )
    session = client(port)
    try:
        deadline = time.monotonic() + 30
        while (reply := fetch_latest(session, keys, timeout=0.5)) is None:
            assert time.monotonic() < deadline and learner.poll() is None, procs.log("learner")
        S, A = reply.shape
        actor = procs.start(
            "actor0",
            *actor_args(run, port, 0),
            "--batch",
            "64",
            "--max-batches",
            str(BATCHES),
            "--summary",
            str(tmp_path / "actor0.json"),
        )
        stats = session.declare_subscriber(keys.stats("learner", 0), zenoh.handlers.RingChannel(1))
        deadline = time.monotonic() + 60
        while True:  # wait until the actor is applied, so forgeries hit a live stream
            assert time.monotonic() < deadline, procs.log("learner")
            s = decode_stats(stats.recv().payload.to_bytes())
            if s["actors"].get("0", {}).get("batches", 0) >= 20:
                break
        stats.undeclare()
        epoch = s["actors"]["0"]["epoch"]
        put = lambda key, p: session.put(key, p, congestion_control=BLOCK)  # noqa: E731
        put(keys.transitions(0), batch(0, epoch, 2**62, rows(S, A, 0)))
        put(keys.transitions(1), batch(1, 0, 0, rows(S, A, 4, r=1.7e308)))
        for ident in range(1000, 1600):
            put(keys.transitions(ident), batch(ident, 0, 0, rows(S, A, 1)))
        lid = reply.learner_id
        forged = np.full((S, A), 1e6)
        put(
            keys.policy,
            encode_snapshot(SnapshotMessage(2**62, 2**62, (S, A), forged, learner_id=lid)),
        )
        v = s["version"] + 1
        put(
            keys.policy,
            encode_snapshot(SnapshotMessage(v, v, (S, A), forged, final=True, learner_id=lid)),
        )
        put(
            keys.policy,
            encode_snapshot(SnapshotMessage(v, v, (S, A), forged, final=True, learner_id=lid + 1)),
        )
        assert procs.wait(actor, 90) == 0, procs.log("actor0")
    finally:
        session.close()
    os.kill(learner.pid, signal.SIGTERM)
    assert procs.wait(learner, 30) == 0, procs.log("learner")
    summary = json.loads((tmp_path / "learner.json").read_text())
    sent = json.loads((tmp_path / "actor0.json").read_text())
    assert sent["reason"] == f"sent {BATCHES} batches", sent
    assert sent["version"] < 2**62 and sent["newest"] < 2**62
    rej = sent["snapshot_rejected"]
    assert rej.get("version_jump", 0) >= 1 and rej.get("foreign_learner", 0) >= 1, sent
    assert rej.get("unconfirmed_final", 0) == 1, sent
    got = summary["actors"]["0"]
    assert got["batches"] == sent["sent_batches"] == BATCHES and got["duplicates"] == 0
    assert got["transitions"] == sent["sent_transitions"] and summary["gaps"] == 0
    assert summary["rejected"]["seq_window"] == 1
    assert summary["rejected"]["reward_bound"] == 1
    # 255 forged ids fill the cap next to the real actor; the other 345 are refused.
    assert summary["rejected"]["actor_cap"] == 600 - 255
    assert len(summary["actors"]) == 256
    q = load_checkpoint(tmp_path / "ck" / "checkpoint.npz").snapshot.q
    assert np.isfinite(q).all() and np.abs(q).max() < 1e3
