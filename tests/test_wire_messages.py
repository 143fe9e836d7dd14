"""Typed messages through the one codec: round trips, the control union, per-role stats
schema, and forged stats against a real `gpp up` (launcher and recorder)."""

import math
import time

import msgpack
import numpy as np
import pytest
from procs import client_config, free_port, open_when_up

from fleet_wire import codec, messages
from fleet_wire.codec import WireError


def reason_of(fn, *args) -> str:
    with pytest.raises(WireError) as err:
        fn(*args)
    assert "\n" not in str(err.value)
    return err.value.reason


def test_every_control_command_round_trips_as_its_own_type():
    sent = [
        messages.Stop(1, "c"),
        messages.Pause(2, "c"),
        messages.Resume(3, "c"),
        messages.Autonomy(4, "c", w=0.25),
        messages.Explore(5, "c", greedy_prob=0.5),
        messages.Explore(6, "c", eta=0.75),
        messages.PolicyTest(7, "c"),
        messages.OperatorCommand(8, "c", agent=1, task=None, decisions=3),
    ]
    for msg in sent:
        got = codec.decode_control(codec.encode_control(msg), f"gpp/r/control/{msg.command}")
        assert type(got) is type(msg)
        got.sent = msg.sent
        assert got == msg
    assert {type(m).command for m in sent} == set(messages.CONTROL_COMMANDS)


def test_control_rejections_by_reason():
    head = {"schema": codec.SCHEMA_VERSION, "kind": "control", "seq": 0, "sender": "t", "sent": 0.0}
    cases = [
        ({**head, "command": "launch"}, "header"),
        ({**head, "command": "autonomy", "w": 1.5}, "bad_weight"),
        ({**head, "command": "autonomy", "w": math.inf}, "nonfinite"),
        ({**head, "command": "explore"}, "header"),
        ({**head, "command": "command", "agent": 0, "task": -1}, "header"),
        ({**head, "command": "pause", "seq": -1}, "header"),
    ]
    for raw, reason in cases:
        assert reason_of(codec.decode_control, msgpack.packb(raw)) == reason, raw
    pause = codec.encode_control(messages.Pause())
    assert reason_of(codec.decode_control, pause, "gpp/r/control/autonomy") == "key_mismatch"


def test_human_messages_round_trip_and_pair_feedback_has_no_w():
    fb = messages.Feedback(3, -2.0, window=5, seconds=1.5, decay=0.5, seq=2, sender="c")
    assert codec.decode_feedback(codec.encode_feedback(fb), 10.0) == fb
    pf = messages.PairFeedback(4, 1, 0.5, seq=1, sender="run-x", agent=0, task=None)
    payload = codec.encode_pair_feedback(pf)
    assert "w" not in msgpack.unpackb(payload)
    assert codec.decode_pair_feedback(payload, 10, 3, 10.0) == pf
    assert reason_of(codec.decode_pair_feedback, payload, 4, 3, 10.0) == "unknown_state"
    assert reason_of(codec.decode_pair_feedback, payload, 10, 3, 0.1) == "out_of_bounds"
    adv = messages.Advice(feature={"name": "near", "agent": 1, "task": 0, "scale": 2.0})
    got = codec.decode_human("potential", codec.encode_advice(adv), n_states=5, n_actions=2,
                             value_bound=1.0, potential_bound=10.0)  # fmt: skip
    assert got.feature == adv.feature
    with pytest.raises(WireError):
        codec.decode_human("other", b"", n_states=5, n_actions=2, value_bound=1, potential_bound=1)


def learner_values(**over):
    v = {
        "run": "r", "done": False, "reason": "", "version": 3, "episodes": 10,
        "episodes_target": 100, "transitions": 50, "batches": 5, "updates": 50,
        "transitions_per_s": 1.5, "worst_lag": 0, "live_actors": ["0"], "actors": {},
        "rejected": {}, "duplicates": 0, "gaps": 0, "test_gap_to_greedy": None,
        "operator": {"w": 0.0},
    }  # fmt: skip
    v.update(over)
    return {k: x for k, x in v.items() if x is not ...}


def test_stats_are_checked_against_the_roles_schema():
    ok = codec.decode_stats(codec.encode_stats(messages.Stats("learner", 0, 7, learner_values())))
    assert (ok.role, ok.ident, ok.seq, ok["episodes"]) == ("learner", 0, 7, 10)
    for bad in (learner_values(episodes=...), learner_values(version="x"),
                learner_values(done=1), learner_values(episodes=True)):  # fmt: skip
        payload = codec.encode_stats(messages.Stats("learner", 0, 0, bad))
        assert reason_of(codec.decode_stats, payload) == "header", bad
    # Roles without a schema (and extra fields) pass: readers use .get for those.
    other = codec.decode_stats(codec.encode_stats(messages.Stats("probe", "x", 0, {"a": 1})))
    assert other.get("a") == 1 and other.get("b") is None


def test_snapshot_operator_state_is_validated():
    snap = messages.SnapshotMessage(1, 1, (2, 2), q=np.zeros((2, 2)))
    snap.operator = {"w": 0.5, "paused": True, "greedy_prob": 0.3, "eta": None}
    assert codec.decode_snapshot(codec.encode_snapshot(snap)).operator == snap.operator
    for bad, reason in (({"w": 0.5}, "header"), ({"w": 2.0, "paused": False}, "bad_weight")):
        snap.operator = bad
        assert reason_of(codec.decode_snapshot, codec.encode_snapshot(snap)) == reason


def test_forged_learner_stats_are_rejected_by_gpp_up_and_its_recorder(procs, tmp_path):
    """Issue 10: `gpp up` died with a KeyError (and the recorder with it) on a stats
    message lacking a field. Both now decode against the wire schema and count it."""
    import zenoh

    from fleet_wire.keys import Keys

    port, run = free_port(), "forged"
    # --insecure: with access control on, an anonymous forger cannot reach the stats key at
    # all (tests/test_access_control.py); launcher and recorder must still survive one.
    up = procs.start(
        "up",
        "up", "vrp", "m=2", "--episodes", "3000000", "--port", str(port), "--run", run,
        "--checkpoint-dir", str(tmp_path / "ck"), "--rrd", str(tmp_path / "run.rrd"),
        "--insecure",
    )  # fmt: skip
    session = open_when_up(lambda: zenoh.open(client_config(port)), 30, procs.log("up"))
    forged = [
        msgpack.packb(
            {"schema": codec.SCHEMA_VERSION, "kind": "stats", "role": "learner", "id": 0, "seq": 0}
        ),
        codec.encode_stats(messages.Stats("learner", 0, 1, learner_values(version="x"))),
    ]
    key = Keys(run).stats("learner", 0)
    try:
        deadline = time.monotonic() + 60
        while not ("ignored a learner stats message" in procs.log("up")
                   and "recorder: ignored" in procs.log("up")):  # fmt: skip
            assert up.poll() is None, procs.log("up")[-3000:]
            assert time.monotonic() < deadline, procs.log("up")[-3000:]
            for payload in forged:
                session.put(key, payload)
            time.sleep(0.2)
        session.put(Keys(run).control("stop"), codec.encode_control(messages.Stop(0, "test")))
        assert procs.wait(up, 60) == 0, procs.log("up")[-3000:]
    finally:
        session.close()
    log = procs.log("up")
    assert "KeyError" not in log and "Traceback" not in log, log[-3000:]
    assert "gpp up: recorder exit code" not in log and "recorder killed" not in log, log[-3000:]
    assert "header:" in log
