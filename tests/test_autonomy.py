"""The adjustable-autonomy blend (operator_console.autonomy) on hand-made Q rows.

Options of a 2-agent, 2-task problem: o = 3 * c0 + c1 with per-agent choice c (0 none,
1 task 0, 2 task 1). Values are binary fractions so the threshold cases are exact.
"""

import math

import numpy as np
import pytest

from fleet_wire.protocol import SCHEMA_VERSION, WireError, decode_control, encode_control
from gpp.params import ParamError
from gpp.state_map import JointIndex
from operator_console.autonomy import (
    Command,
    CommandBook,
    Timed,
    blend,
    check_command,
    check_w,
    from_wire,
    learned_values,
    parse_script,
    satisfying,
    to_wire,
)

OPTS = JointIndex(2, 3)
ALL_BUT_IDLE = np.array([o != 0 for o in range(9)])  # everybody idle is invalid
NEG = -100.0  # the value of invalid options: must never matter


def row(**values: float) -> np.ndarray:
    """A Q row with o<index>=value entries; the rest -8 (the row minimum)."""
    q = np.full(9, -8.0)
    q[0] = NEG
    for k, v in values.items():
        q[int(k[1:])] = v
    return q


def test_option_encoding_is_what_the_tests_assume():
    assert OPTS.decode(np.array([5]))[0].tolist() == [1, 2]  # a0 -> t0, a1 -> t1
    assert satisfying(OPTS, [Command(0, 1)]).tolist() == [0, 0, 0, 0, 0, 0, 1, 1, 1]
    assert satisfying(OPTS, [Command(1, None)]).tolist() == [1, 0, 0, 1, 0, 0, 1, 0, 0]
    both = satisfying(OPTS, [Command(0, 1), Command(1, None)])
    assert both.tolist() == [1, 0, 0, 1, 0, 0, 2, 1, 1]


def test_normalisation_over_valid_options():
    q = row(o5=0.0, o7=-2.0, o6=-6.0)
    qn = learned_values(q, ALL_BUT_IDLE)
    assert qn[0] == -np.inf  # invalid, whatever its value
    assert qn[5] == 1.0 and qn[7] == 0.75 and qn[6] == 0.25 and qn[1] == 0.0
    flat = learned_values(np.full(9, 3.0), ALL_BUT_IDLE)
    assert (flat[1:] == 1.0).all()  # no spread: no preference
    unknown = learned_values(np.zeros(9), ALL_BUT_IDLE, heuristic=4)
    assert unknown[4] == 1.0 and unknown[[1, 2, 3, 5, 6, 7, 8]].tolist() == [0.0] * 7


def test_w0_ignores_the_command():
    q = row(o5=0.0, o7=-2.0)
    b = blend(q, ALL_BUT_IDLE, OPTS, [Command(0, 1)], 0.0)
    assert b.choice == b.learned == 5
    assert b.commanded == 7 and b.loss == 0.25 and not b.obeyed


def test_w1_obeys_with_the_best_valued_obeying_option():
    q = row(o5=0.0, o8=-7.0, o6=-5.0, o7=-6.0)  # obeying options 6, 7, 8: best is 6
    b = blend(q, ALL_BUT_IDLE, OPTS, [Command(0, 1)], 1.0)
    assert b.choice == b.commanded == 6 and b.obeyed
    # Even when obeying costs the whole value range (the worst option), w = 1 obeys.
    worst = row(o5=0.0, o1=-1.0, o2=-1.0, o3=-1.0, o4=-1.0)  # 6, 7, 8 at the minimum -8
    b = blend(worst, ALL_BUT_IDLE, OPTS, [Command(0, 1)], 1.0)
    assert b.loss == 1.0 and b.obeyed and b.choice == 6  # ties: lowest index


@pytest.mark.parametrize(
    ("w", "obeys"),
    [(0.5, True), (0.25, True), (0.2, False), (0.0, False)],
)
def test_w_half_obeys_a_cheap_command(w, obeys):
    q = row(o5=0.0, o7=-2.0)  # obeying (o7) loses 0.25 of the range
    b = blend(q, ALL_BUT_IDLE, OPTS, [Command(0, 1)], w)
    assert b.loss == 0.25
    assert b.choice == (7 if obeys else 5) and b.obeyed == obeys


@pytest.mark.parametrize(
    ("w", "obeys"),
    [(0.5, False), (0.74, False), (0.75, True), (1.0, True)],
)
def test_w_half_overrules_an_expensive_command(w, obeys):
    q = row(o5=0.0, o6=-6.0)  # obeying (o6) loses 0.75 of the range
    b = blend(q, ALL_BUT_IDLE, OPTS, [Command(0, 1)], w)
    assert b.loss == 0.75
    assert b.choice == (6 if obeys else 5) and b.obeyed == obeys


def test_two_commands_each_worth_w():
    # a0 -> t1 and a1 -> none: o6 obeys both (loss 0.75), o7 obeys one (loss 0.25).
    q = row(o5=0.0, o7=-2.0, o6=-6.0)
    cmds = [Command(0, 1), Command(1, None)]
    assert blend(q, ALL_BUT_IDLE, OPTS, cmds, 0.2).choice == 5
    assert blend(q, ALL_BUT_IDLE, OPTS, cmds, 0.3).choice == 7  # one command is worth it
    assert blend(q, ALL_BUT_IDLE, OPTS, cmds, 0.5).choice == 6  # 0.25 + 0.5 * 2 > 0.75 + 0.5
    b = blend(q, ALL_BUT_IDLE, OPTS, cmds, 1.0)
    assert b.choice == b.commanded == 6 and b.obeyed


def test_unknown_row_defers_to_the_heuristic_unless_w_is_one():
    q = np.zeros(9)
    for w in (0.0, 0.5, 0.99):
        assert blend(q, ALL_BUT_IDLE, OPTS, [Command(0, 1)], w, heuristic=4).choice == 4
    assert blend(q, ALL_BUT_IDLE, OPTS, [Command(0, 1)], 1.0, heuristic=4).choice == 6


def test_invalid_options_are_never_chosen():
    valid = ALL_BUT_IDLE & (np.arange(9) < 6)  # agent 0 may not take task 1 here
    q = row(o5=0.0)
    q[6:] = 50.0  # attractive but invalid
    b = blend(q, valid, OPTS, [Command(0, 1)], 1.0)
    assert b.commanded is None and math.isnan(b.loss)
    assert b.choice == b.learned == 5 and not b.obeyed


def _reference(q, valid, cmds, w, heuristic=None):
    """The documented rule as a plain loop over options."""
    opts = [o for o in range(len(q)) if valid[o]]
    if heuristic is not None and all(x == 0 for x in q):
        qn = {o: 1.0 if o == heuristic else 0.0 for o in opts}
    else:
        lo, hi = min(q[o] for o in opts), max(q[o] for o in opts)
        qn = {o: 1.0 if hi == lo else (q[o] - lo) / (hi - lo) for o in opts}

    def pref(o):
        alloc = OPTS.decode(np.array([o]))[0]
        return sum(int(alloc[c.agent] == (0 if c.task is None else c.task + 1)) for c in cmds)

    best, key = None, None
    for o in opts:
        p = pref(o) if w > 0 else 0
        k = (qn[o] + w * p, p, qn[o], -o)
        if key is None or k > key:
            best, key = o, k
    return best


def test_blend_matches_a_plain_loop_on_random_rows():
    rng = np.random.default_rng(7)
    for _ in range(300):
        q = rng.integers(-4, 2, 9).astype(float) * 0.5  # ties on purpose
        valid = rng.random(9) < 0.8
        valid[rng.integers(9)] = True
        cmds = [
            Command(int(a), None if t < 0 else int(t))
            for a, t in zip(
                rng.permutation(2)[: rng.integers(0, 3)], rng.integers(-1, 2, 2), strict=False
            )
        ]
        w = float(rng.choice([0.0, 0.25, 0.5, 0.75, 1.0, rng.random()]))
        h = int(rng.choice(np.flatnonzero(valid)))
        if rng.random() < 0.2:
            q = np.zeros(9)
        got = blend(q, valid, OPTS, cmds, w, heuristic=h).choice
        assert got == _reference(q, valid, cmds, w, heuristic=h), (q, valid, cmds, w)


# -- expiry ------------------------------------------------------------------------------------
def test_command_expiry():
    book = CommandBook(2, 2)
    book.add(Command(0, 1))  # until task 1 is done
    book.add(Command(1, None, decisions=2))
    assert [c.agent for c in book.fresh()] == [0, 1]
    assert book.tick() == []
    assert book.fresh() == []  # both have been applied once
    assert book.expire_done(np.array([True, False])) == []  # task 0 done: not ours
    assert [c.agent for c in book.tick()] == [1]  # two decisions used up
    assert [c.task for c in book.expire_done(np.array([True, True]))] == [1]
    assert len(book) == 0


def test_newer_command_replaces_and_episode_end_clears():
    book = CommandBook(2, 2)
    book.add(Command(0, 0))
    old = book.add(Command(0, None))
    assert old == Command(0, 0) and book.active() == [Command(0, None)]
    assert book.expire_done(np.array([True, True])) == []  # a "none" command has no task
    assert book.clear() == [Command(0, None)] and len(book) == 0


def test_bad_commands_and_weights():
    with pytest.raises(ParamError, match="agent 2 is unknown"):
        check_command(Command(2, 0), 2, 2)
    with pytest.raises(ParamError, match="task 5 is unknown"):
        check_command(Command(0, 5), 2, 2)
    with pytest.raises(ParamError, match="decisions"):
        check_command(Command(0, 0, decisions=0), 2, 2)
    for w in (-0.1, 1.5, float("nan"), "x"):
        with pytest.raises(ParamError, match="'w'"):
            check_w(w)
    assert check_w("0.3") == 0.3


def test_script_parsing():
    got = parse_script("# header\n3 0 1\n1:0 1 none 2  # episode 1\n0 1 -\n")
    assert got == [
        Timed(3, Command(0, 1, None, "script:2", 2)),
        Timed(0, Command(1, None, 2, "script:3", 3), episode=1),
        Timed(0, Command(1, None, None, "script:4", 4)),
    ]
    assert got[1].due(k=9, episode=1, step=0) and not got[1].due(k=0, episode=0, step=0)
    assert got[0].due(k=3, episode=0, step=3) and not got[0].due(k=2, episode=1, step=0)
    for bad, what in (
        ("0 0", "expected"),
        ("x 0 1", "integers"),
        ("0 0 t1", "task"),
        ("-1 0 1", ">= 0"),
    ):
        with pytest.raises(ParamError, match=what):
            parse_script(bad, where="f")


def test_command_wire_round_trip_and_rejects():
    payload = encode_control(to_wire(Command(1, None, decisions=3), seq=4, sender="con"))
    cmd = from_wire(decode_control(payload))
    assert (cmd.agent, cmd.task, cmd.decisions, cmd.seq, cmd.source) == (1, None, 3, 4, "zenoh:con")
    import msgpack

    head = {"schema": SCHEMA_VERSION, "kind": "control", "seq": 0, "sender": "t"}
    for payload, reason in (
        (b"\xc1", "undecodable"),
        (msgpack.packb({**head, "schema": 9, "command": "command"}), "schema"),
        (msgpack.packb({**head, "kind": "stats", "command": "command"}), "kind"),
        (msgpack.packb({**head, "command": "command"}), "header"),
        (msgpack.packb({**head, "command": "command", "agent": -1}), "header"),
        (msgpack.packb({**head, "command": "command", "agent": 0, "sender": "a/b"}), "sender"),
    ):
        with pytest.raises(WireError) as err:
            decode_control(payload)
        assert err.value.reason == reason
