"""Every encode and decode of the gpp wire: msgpack maps with packed numpy buffers.

Every message is a msgpack map with ``schema`` (``SCHEMA_VERSION``) and ``kind``; streams
that can lose or repeat messages also carry ``seq``. Arrays travel as ``[dtype, raw
bytes]`` pairs (little-endian numpy buffers), never as lists of Python objects, so a batch
of 1024 transitions is ten memcpys on each side. The message types are the dataclasses
of ``fleet_wire.messages``; nothing outside this module packs or unpacks a payload.

Decoding validates everything a sender could get wrong (schema version, kind, field set,
dtypes, buffer lengths, finite rewards, state and action ranges against the receiver's
table) and raises ``WireError`` whose ``reason`` is one word from ``REJECT_REASONS`` (what
the receivers count) and whose message is one line.
"""

from __future__ import annotations

import math
import re
import time
from typing import Any

import msgpack
import numpy as np

from fleet_wire.keys import ACTOR_ID_LIMIT, ROLE_NAME
from fleet_wire.messages import (
    CONTROL_TYPES,
    MAX_ADVICE_STATES,
    MAX_INDEX,
    MAX_WINDOW,
    NAMED_FEATURES,
    STATS_FIELDS,
    Advice,
    Autonomy,
    Control,
    Explore,
    Feedback,
    OperatorCommand,
    PairFeedback,
    SnapshotMessage,
    Stats,
    Stop,
    TransitionBatch,
)
from gpp.transitions import SCHEMA, Transitions

__all__ = [
    "ADVICE_STATE_DTYPE",
    "LENGTH_DTYPE",
    "Q_DTYPE",
    "REJECT_REASONS",
    "RETURN_DTYPE",
    "SCHEMA_VERSION",
    "WireError",
    "decode_advice",
    "decode_control",
    "decode_feedback",
    "decode_human",
    "decode_pair_feedback",
    "decode_snapshot",
    "decode_stats",
    "decode_transitions",
    "encode_advice",
    "encode_control",
    "encode_feedback",
    "encode_pair_feedback",
    "encode_snapshot",
    "encode_stats",
    "encode_transitions",
    "finite_or_none",
    "index_dtype",
]

SCHEMA_VERSION = 2  # 2: transition field k (duration) is float64, real in continuous time

# Why a message was rejected; the learner's stats count these.
REJECT_REASONS = (
    "undecodable",  # not msgpack, or not a map
    "schema",  # missing or different schema version
    "kind",  # wrong message kind for the key
    "header",  # a header field is missing or has the wrong type or range
    "key_mismatch",  # the actor id (or control command) in the key differs from the payload
    "fields",  # the transition field set differs from gpp.transitions.SCHEMA
    "dtype",  # an array has a different dtype than the schema says
    "length",  # a buffer is truncated or its row count differs from n
    "nonfinite",  # NaN or inf in rewards (or in snapshot values)
    "state_range",  # s or s2 outside [0, n_states)
    "action_range",  # a outside [0, n_actions)
    "value_range",  # another field outside its range (k < 0, step < 0, ...)
    "finished",  # the finished-episode summary disagrees with the batch
    "apply_error",  # the learner raised while applying a valid-looking batch
    # operator (human/control) messages, re-validated by the learner:
    "sender",  # missing or malformed sender id
    "bad_weight",  # w (or a probability such as greedy_prob, eta) not in [0, 1]
    "out_of_bounds",  # a human value or potential outside the learner's configured bound
    "unknown_actor",  # feedback for an actor the learner has no transitions from
    "unknown_state",  # advice for state ids outside [0, n_states)
    "unknown_feature",  # a named advice feature that does not exist for this problem
    "bad_window",  # credit window, seconds or decay out of range
    "no_history",  # the actor has no recent decisions to credit
    "rate_limited",  # the sender (or all senders together) is over the learner's rate
    "not_applicable",  # a valid command this run cannot carry out (explore with lookahead)
)


class WireError(ValueError):
    """A message that does not satisfy the protocol; ``reason`` is in ``REJECT_REASONS``."""

    def __init__(self, reason: str, detail: str):
        assert reason in REJECT_REASONS, reason
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


# -- helpers -----------------------------------------------------------------------------------
def _pack(msg: dict[str, Any]) -> bytes:
    return msgpack.packb(msg, use_bin_type=True)


def _unpack(payload: bytes, kind: str) -> dict[str, Any]:
    try:
        msg = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types; all mean "not a message"
        raise WireError("undecodable", f"not msgpack ({type(exc).__name__})") from None
    if not isinstance(msg, dict):
        raise WireError("undecodable", f"payload is a {type(msg).__name__}, not a map")
    if msg.get("schema") != SCHEMA_VERSION:
        raise WireError(
            "schema", f"schema {msg.get('schema')!r}, this build speaks {SCHEMA_VERSION}"
        )
    if msg.get("kind") != kind:
        raise WireError("kind", f"kind {msg.get('kind')!r}, expected {kind!r}")
    return msg


def _int(msg: dict, name: str, lo: int = 0, hi: int = 1 << 63) -> int:
    v = msg.get(name)
    if not isinstance(v, int) or isinstance(v, bool) or not lo <= v < hi:
        raise WireError("header", f"'{name}' = {v!r} must be an integer in [{lo}, {hi})")
    return v


def _array(name: str, item: Any, dtype: np.dtype, n: int | None = None) -> np.ndarray:
    """Decode one ``[dtype, bytes]`` pair, checking dtype and length."""
    if (
        not isinstance(item, list | tuple)
        or len(item) != 2
        or not isinstance(item[0], str)
        or not isinstance(item[1], bytes)
    ):
        raise WireError("header", f"array '{name}' must be [dtype, bytes]")
    if item[0] != dtype.str:
        raise WireError("dtype", f"'{name}' has dtype {item[0]!r}, expected {dtype.str!r}")
    raw = item[1]
    if len(raw) % dtype.itemsize:
        raise WireError("length", f"'{name}' buffer of {len(raw)} bytes is truncated")
    rows = len(raw) // dtype.itemsize
    if n is not None and rows != n:
        raise WireError("length", f"'{name}' has {rows} rows, expected {n}")
    return np.frombuffer(raw, dtype=dtype)


def _wire(arr: np.ndarray, dtype: np.dtype) -> list:
    a = np.ascontiguousarray(arr, dtype=dtype)
    return [dtype.str, a.tobytes()]


# -- transitions -------------------------------------------------------------------------------
LENGTH_DTYPE = np.dtype("<f8")  # time in dt units, real in continuous time
RETURN_DTYPE = np.dtype("<f8")


def encode_transitions(msg: TransitionBatch) -> bytes:
    b = msg.batch
    return _pack(
        {
            "schema": SCHEMA_VERSION,
            "kind": "transitions",
            "actor": int(msg.actor),
            "epoch": int(msg.epoch),
            "seq": int(msg.seq),
            "n": len(b),
            "version": int(msg.version),
            "newest": int(msg.newest),
            "sync": bool(msg.sync),
            "sent": float(msg.sent or time.time()),
            "floor": int(msg.floor),
            "pressure": float(msg.pressure),
            "fields": {name: _wire(getattr(b, name), dt) for name, dt in SCHEMA.items()},
            "finished": {
                "length": _wire(msg.lengths, LENGTH_DTYPE),
                "ret": _wire(msg.returns, RETURN_DTYPE),
            },
        }
    )


def decode_transitions(
    payload: bytes, n_states: int, n_actions: int, *, max_rows: int = 1 << 22
) -> TransitionBatch:
    """Decode and validate a transitions message against a (n_states, n_actions) table."""
    msg = _unpack(payload, "transitions")
    actor = _int(msg, "actor", 0, ACTOR_ID_LIMIT)
    epoch = _int(msg, "epoch")
    seq = _int(msg, "seq")
    n = _int(msg, "n", 0, max_rows + 1)
    version = _int(msg, "version", -1)
    newest = _int(msg, "newest", -1)
    sync = msg.get("sync", False)
    sent = msg.get("sent", 0.0)
    if not isinstance(sync, bool) or not isinstance(sent, float | int):
        raise WireError("header", "'sync' must be a bool and 'sent' a number")
    floor = _int(msg, "floor", 0, seq + 1) if "floor" in msg else 0
    pressure = msg.get("pressure", 0.0)  # absent before the learner checkpointed on it
    if isinstance(pressure, bool) or not isinstance(pressure, float | int):
        raise WireError("header", "'pressure' must be a number")
    if not 0.0 <= pressure <= 1.0:  # NaN fails too
        raise WireError("header", f"'pressure' {pressure!r} is outside [0, 1]")
    fields_ = msg.get("fields")
    if not isinstance(fields_, dict):
        raise WireError("fields", "'fields' must be a map of arrays")
    if set(fields_) != set(SCHEMA):
        missing = sorted(set(SCHEMA) - set(fields_))
        extra = sorted(set(fields_) - set(SCHEMA))
        raise WireError("fields", f"field set differs (missing {missing}, unknown {extra})")
    arrays = {name: _array(name, fields_[name], dt, n) for name, dt in SCHEMA.items()}
    if n:
        if not np.isfinite(arrays["r"]).all():
            raise WireError("nonfinite", "reward 'r' has NaN or inf")
        for name in ("s", "s2"):
            lo, hi = int(arrays[name].min()), int(arrays[name].max())
            if lo < 0 or hi >= n_states:
                raise WireError(
                    "state_range", f"'{name}' spans [{lo}, {hi}], table has {n_states} states"
                )
        lo, hi = int(arrays["a"].min()), int(arrays["a"].max())
        if lo < 0 or hi >= n_actions:
            raise WireError(
                "action_range", f"'a' spans [{lo}, {hi}], table has {n_actions} actions"
            )
        # k = 0 is what Problem.decide reports for an episode that is already done. A float
        # comparison, not int(): int(NaN) raised out of the decoder and int(-0.5) is 0.
        k = arrays["k"]
        if not (np.isfinite(k).all() and k.min() >= 0):
            raise WireError("value_range", "duration 'k' must be finite and >= 0")
        if int(arrays["step"].min()) < 0 or int(arrays["episode"].min()) < 0:
            raise WireError("value_range", "'episode' and 'step' must be >= 0")
        # A bool buffer byte other than 0 or 1 is no bool: numpy keeps the byte, and masks
        # and sums built from it disagree with each other.
        flags = ("terminated", "truncated", "greedy")
        # One pass over the bytes of all three (a byte above 1 survives the OR), then the
        # field is named only when one is bad.
        t, tr, g = (arrays[f].view(np.uint8) for f in flags)
        if int((t | tr | g).max()) > 1:
            for name in flags:
                if int(arrays[name].view(np.uint8).max()) > 1:
                    raise WireError("value_range", f"'{name}' has a byte that is not 0 or 1")
    fin = msg.get("finished")
    if not isinstance(fin, dict) or set(fin) != {"length", "ret"}:
        raise WireError("finished", "'finished' must map 'length' and 'ret' to arrays")
    lengths = _array("finished.length", fin["length"], LENGTH_DTYPE)
    returns = _array("finished.ret", fin["ret"], RETURN_DTYPE, len(lengths))
    # Every finished episode has an ended row; not every ended row ends an episode
    # (learner rollout_pi's advantage rows are terminated one-step targets).
    ended = int((arrays["terminated"] | arrays["truncated"]).sum()) if n else 0
    if len(lengths) > ended:
        raise WireError("finished", f"{len(lengths)} finished episodes but {ended} ended rows")
    if len(lengths) and not (
        np.isfinite(lengths).all() and lengths.min() >= 0 and np.isfinite(returns).all()
    ):  # NaN passed `lengths.min() < 0`
        raise WireError("finished", "episode lengths must be finite and >= 0, returns finite")
    return TransitionBatch(
        actor=actor,
        epoch=epoch,
        seq=seq,
        batch=Transitions(**arrays),
        version=version,
        newest=newest,
        lengths=lengths,
        returns=returns,
        sync=sync,
        sent=float(sent),
        floor=floor,
        pressure=float(pressure),
    )


Q_DTYPE = np.dtype("<f8")


def index_dtype(size: int) -> np.dtype:
    return np.dtype("<i4") if size < (1 << 31) else np.dtype("<i8")


def encode_snapshot(msg: SnapshotMessage) -> bytes:
    S, A = msg.shape
    idt = index_dtype(S * A)
    out: dict[str, Any] = {
        "schema": SCHEMA_VERSION,
        "kind": "snapshot",
        "seq": int(msg.seq),
        "version": int(msg.version),
        "base": int(msg.base),
        "prev": int(msg.base if msg.prev is None else msg.prev),
        "shape": [int(S), int(A)],
        "episodes": int(msg.episodes),
        "updates": int(msg.updates),
        "acks": [[int(a), int(e), int(s)] for a, e, s in msg.acks],
        "durable": [[int(a), int(e), int(s)] for a, e, s in msg.durable],
        "final": bool(msg.final),
        "sent": float(msg.sent or time.time()),
        "learner_id": int(msg.learner_id),
    }
    if msg.q is not None:
        out["q"] = _wire(msg.q.reshape(-1), Q_DTYPE)
    elif msg.q_keys is not None:
        out["q_keys"] = _wire(msg.q_keys, idt)
        out["q_values"] = _wire(msg.q_values, Q_DTYPE)
        out["init"] = float(msg.init)
    index = msg.index if msg.index is not None else np.empty(0, np.int64)
    values = msg.values if msg.values is not None else np.empty(0)
    out["index"] = _wire(index, idt)
    out["values"] = _wire(values, Q_DTYPE)
    if msg.config is not None:
        out["config"] = msg.config
    if msg.operator is not None:
        out["operator"] = dict(msg.operator)
    return _pack(out)


def _keys(name: str, keys: np.ndarray, size: int) -> None:
    """Flat keys must be strictly increasing and inside the table (a sparse table inserts
    them as given, and one bad key would index outside a dense one)."""
    # Bounds of every key, not of the first and last, and differences in int64: int32
    # keys [709824227, -1634055527] have an int32 difference that wraps to +1951087542,
    # so the pair passed as increasing and inside the table (found by the fuzzer).
    if len(keys) and (int(keys.min()) < 0 or int(keys.max()) >= size):
        raise WireError("value_range", f"{name} outside the table")
    if len(keys) > 1 and not (np.diff(keys.astype(np.int64)) > 0).all():
        raise WireError("value_range", f"{name} not strictly increasing")


def decode_snapshot(payload: bytes, shape: tuple[int, int] | None = None) -> SnapshotMessage:
    """Decode and validate a snapshot (against ``shape`` when the receiver knows it)."""
    msg = _unpack(payload, "snapshot")
    version = _int(msg, "version")
    base = _int(msg, "base")
    prev = _int(msg, "prev") if "prev" in msg else base
    if not base <= prev <= version:
        raise WireError("header", f"base {base} <= prev {prev} <= version {version} fails")
    sh = msg.get("shape")
    if (
        not isinstance(sh, list)
        or len(sh) != 2
        or not all(isinstance(x, int) and x > 0 for x in sh)
    ):
        raise WireError("header", "'shape' must be [n_states, n_actions]")
    S, A = sh
    if shape is not None and (S, A) != tuple(shape):
        raise WireError("length", f"snapshot shape {S}x{A}, expected {shape[0]}x{shape[1]}")
    idt = index_dtype(S * A)
    q = q_keys = q_values = None
    init = 0.0
    if "q" in msg:
        q = _array("q", msg["q"], Q_DTYPE, S * A).reshape(S, A)
        if not np.isfinite(q).all():
            raise WireError("nonfinite", "snapshot values have NaN or inf")
    elif "q_keys" in msg:
        q_keys = _array("q_keys", msg["q_keys"], idt)
        _keys("sparse keyframe keys", q_keys, S * A)
        q_values = _array("q_values", msg.get("q_values"), Q_DTYPE, len(q_keys))
        init = msg.get("init", 0.0)
        if not isinstance(init, float | int) or isinstance(init, bool):
            raise WireError("header", "'init' must be a number")
        init = float(init)
        if not (np.isfinite(q_values).all() and math.isfinite(init)):
            raise WireError("nonfinite", "snapshot values have NaN or inf")
    index = _array("index", msg.get("index"), idt)
    values = _array("values", msg.get("values"), Q_DTYPE, len(index))
    if q is None and q_keys is None and prev == version and len(index):
        raise WireError("header", "a link with entries must have prev < version")
    _keys("delta index", index, S * A)
    if not np.isfinite(values).all():
        raise WireError("nonfinite", "delta values have NaN or inf")
    acks, durable = _acks(msg, "acks"), _acks(msg, "durable")
    config = msg.get("config")
    if config is not None and not isinstance(config, dict):
        raise WireError("header", "'config' must be a map")
    operator = msg.get("operator")
    if operator is not None:
        operator = _operator_state(operator)
    final = msg.get("final", False)
    if not isinstance(final, bool):  # "no" would have been truthy
        raise WireError("header", f"'final' = {final!r} must be a bool")
    # A number or nothing: float("") raised ValueError out of the decoder.
    sent = _number(msg, "sent", optional=True)
    return SnapshotMessage(
        version=version,
        base=base,
        shape=(S, A),
        q=q,
        index=index,
        values=values,
        episodes=_int(msg, "episodes"),
        updates=_int(msg, "updates"),
        acks=acks,
        durable=durable,
        final=final,
        config=config,
        operator=operator,
        sent=0.0 if sent is None else sent,
        seq=_int(msg, "seq"),
        learner_id=_int(msg, "learner_id") if "learner_id" in msg else 0,
        prev=prev,
        q_keys=q_keys,
        q_values=q_values,
        init=init,
    )


def _acks(msg: dict[str, Any], name: str) -> list[tuple[int, int, int]]:
    acks = msg.get(name, [])
    if not isinstance(acks, list) or not all(
        isinstance(t, list)
        and len(t) == 3
        and all(isinstance(x, int) and not isinstance(x, bool) for x in t)
        for t in acks
    ):
        raise WireError("header", f"'{name}' must be a list of [actor, epoch, seq]")
    return [tuple(t) for t in acks]


def _operator_state(op: Any) -> dict[str, Any]:
    """The learner's operator state in a snapshot: w, paused, greedy_prob, eta."""
    if not isinstance(op, dict) or not isinstance(op.get("paused"), bool):
        raise WireError("header", "'operator' must be a map with a bool 'paused'")
    return {
        "w": _unit(op, "w"),
        "paused": op["paused"],
        "greedy_prob": _unit(op, "greedy_prob", optional=True),
        "eta": _unit(op, "eta", optional=True),
    }


# -- stats -------------------------------------------------------------------------------------
_ENVELOPE = ("schema", "kind", "role", "id", "seq", "t")


def encode_stats(msg: Stats) -> bytes:
    """Stats of one process; ``values`` is a JSON-like map of numbers, strings, maps."""
    return _pack(
        {
            "schema": SCHEMA_VERSION,
            "kind": "stats",
            "role": msg.role,
            "id": msg.ident,
            "seq": int(msg.seq),
            "t": msg.t or time.time(),
            **{k: v for k, v in msg.values.items() if k not in _ENVELOPE},
        }
    )


def decode_stats(payload: bytes) -> Stats:
    """Decode stats, checking the fields its role must carry (``STATS_FIELDS``)."""
    msg = _unpack(payload, "stats")
    role = msg.get("role")
    if not isinstance(role, str) or not ROLE_NAME.match(role):
        raise WireError("header", f"stats 'role' = {role!r} must be a role name")
    ident = msg.get("id")
    if isinstance(ident, bool) or not isinstance(ident, int | str):
        raise WireError("header", f"stats 'id' = {ident!r} must be an integer or a name")
    seq = _int(msg, "seq")
    t = msg.get("t", 0.0)
    if isinstance(t, bool) or not isinstance(t, int | float):
        raise WireError("header", f"stats 't' = {t!r} must be a number")
    for name, types in STATS_FIELDS.get(role, {}).items():
        v = msg.get(name)
        if (
            name not in msg
            or (isinstance(v, bool) and bool not in types)
            or not isinstance(v, types)
            # msgpack carries uint64; readers hand these to numpy and Rerun (int64): a
            # version of 2**64 - 1 raised OverflowError in the recorder.
            or (isinstance(v, int) and not -(1 << 63) <= v < 1 << 63)
        ):
            raise WireError("header", f"{role} stats field '{name}' = {v!r} is missing or mistyped")
    values = {k: v for k, v in msg.items() if k not in _ENVELOPE}
    return Stats(role, ident, seq, values, float(t))


# -- operator messages: control and human input -----------------------------------------------
# Every operator message carries schema, kind, seq (per sender, 0, 1, 2, ...) and sender (a
# short id of the console that sent it), so a receiver can order, count and acknowledge it.
_SENDER = re.compile(r"^[A-Za-z0-9_.:-]{1,64}$")


def _header(msg: dict[str, Any]) -> tuple[int, str]:
    seq = _int(msg, "seq")
    sender = msg.get("sender")
    if not isinstance(sender, str) or not _SENDER.match(sender):
        raise WireError("sender", f"'sender' = {sender!r} must be 1-64 letters, digits, _.:-")
    return seq, sender


def _number(msg: dict, name: str, *, optional: bool = False) -> float | None:
    """A finite float field (ints accepted, bools not)."""
    v = msg.get(name)
    if v is None and optional:
        return None
    if not isinstance(v, int | float) or isinstance(v, bool):
        raise WireError("header", f"'{name}' = {v!r} must be a number")
    if not math.isfinite(v):
        raise WireError("nonfinite", f"'{name}' = {v!r} is not finite")
    return float(v)


def _bounded(msg: dict, name: str, bound: float) -> float:
    """A finite number within ±``bound`` (the receiver's configured bound)."""
    v = _number(msg, name)
    if abs(v) > bound:
        raise WireError("out_of_bounds", f"{name} {v:g} is outside ±{bound:g}")
    return v


def _unit(msg: dict, name: str, *, optional: bool = False) -> float | None:
    v = _number(msg, name, optional=optional)
    if v is not None and not 0.0 <= v <= 1.0:
        raise WireError("bad_weight", f"'{name}' = {v!r} must be in [0, 1]")
    return v


def _opt_int(msg: dict, name: str, lo: int) -> int | None:
    v = msg.get(name)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise WireError("header", f"'{name}' = {v!r} must be an integer >= {lo} or nil")
    return v


def _envelope(kind: str, seq: int, sender: str) -> dict[str, Any]:
    return {
        "schema": SCHEMA_VERSION,
        "kind": kind,
        "seq": int(seq),
        "sender": sender,
        "sent": time.time(),
    }


def encode_control(msg: Control) -> bytes:
    """A control command (any ``Control`` subclass; its ``command`` is the tag)."""
    if type(msg) not in CONTROL_TYPES.values():
        raise ValueError(f"{type(msg).__name__} is not a control command")
    out = {**_envelope("control", msg.seq, msg.sender), "command": msg.command}
    if isinstance(msg, Autonomy):
        out["w"] = float(msg.w)
    elif isinstance(msg, Explore):
        out["greedy_prob"] = None if msg.greedy_prob is None else float(msg.greedy_prob)
        out["eta"] = None if msg.eta is None else float(msg.eta)
    elif isinstance(msg, OperatorCommand):
        out["agent"] = int(msg.agent)
        out["task"] = None if msg.task is None else int(msg.task)
        out["decisions"] = None if msg.decisions is None else int(msg.decisions)
    return _pack(out)


def decode_control(payload: bytes, key: str | None = None) -> Control:
    """Decode and validate a control command (arguments included) received on ``key``
    (``.../control/<command>``, checked when given); raises ``WireError``."""
    msg = _unpack(payload, "control")
    command = msg.get("command")
    if not isinstance(command, str) or command not in CONTROL_TYPES:  # a list is unhashable
        raise WireError("header", f"unknown control command {command!r}")
    # Receivers subscribe per key (control/** or single commands): a message on another
    # command's key would be obeyed by some of them and not seen by others.
    if key is not None and key.rsplit("/", 1)[-1] != command:
        raise WireError("key_mismatch", f"a '{command}' message on {key}")
    # Older senders (schema 1 before the console existed) sent stop without a sender.
    if command == Stop.command and "sender" not in msg:
        msg["sender"] = "unknown"
    seq, sender = _header(msg)
    sent = _number(msg, "sent", optional=True) or 0.0
    env = {"seq": seq, "sender": sender, "sent": sent}
    if command == Autonomy.command:
        return Autonomy(**env, w=_unit(msg, "w"))
    if command == Explore.command:
        greedy_prob = _unit(msg, "greedy_prob", optional=True)
        eta = _unit(msg, "eta", optional=True)
        if greedy_prob is None and eta is None:
            raise WireError("header", "explore needs 'greedy_prob' and/or 'eta'")
        return Explore(**env, greedy_prob=greedy_prob, eta=eta)
    if command == OperatorCommand.command:
        agent = _opt_int(msg, "agent", 0)
        if agent is None:
            raise WireError("header", "a command needs 'agent'")
        return OperatorCommand(
            **env,
            agent=agent,
            task=_opt_int(msg, "task", 0),
            decisions=_opt_int(msg, "decisions", 1),
        )
    return CONTROL_TYPES[command](**env)


def encode_feedback(fb: Feedback) -> bytes:
    return _pack(
        {
            **_envelope("feedback", fb.seq, fb.sender),
            "actor": int(fb.actor),
            "value": float(fb.value),
            "window": int(fb.window),
            "seconds": None if fb.seconds is None else float(fb.seconds),
            "decay": float(fb.decay),
        }
    )


def decode_feedback(payload: bytes, value_bound: float) -> Feedback:
    """Decode and validate feedback (|value| <= ``value_bound``); raises ``WireError``."""
    msg = _unpack(payload, "feedback")
    seq, sender = _header(msg)
    actor = _int(msg, "actor", 0, ACTOR_ID_LIMIT)
    value = _bounded(msg, "value", value_bound)
    window = msg.get("window", 1)
    if not isinstance(window, int) or isinstance(window, bool) or not 1 <= window <= MAX_WINDOW:
        raise WireError(
            "bad_window", f"'window' = {window!r} must be an integer in [1, {MAX_WINDOW}]"
        )
    seconds = _number(msg, "seconds", optional=True)
    if seconds is not None and seconds <= 0:
        raise WireError("bad_window", f"'seconds' = {seconds:g} must be > 0")
    decay = _number(msg, "decay", optional=True)
    decay = 1.0 if decay is None else decay
    if not 0.0 < decay <= 1.0:
        raise WireError("bad_window", f"'decay' = {decay:g} must be in (0, 1]")
    return Feedback(actor, value, window, seconds, decay, seq, sender)


def encode_pair_feedback(fb: PairFeedback) -> bytes:
    """Pair feedback; no w: the learner credits it with its own (the one w of the run)."""
    return _pack(
        {
            **_envelope("pair_feedback", fb.seq, fb.sender),
            "s": int(fb.s),
            "a": int(fb.a),
            "value": float(fb.value),
            "agent": None if fb.agent is None else int(fb.agent),
            "task": None if fb.task is None else int(fb.task),
        }
    )


def decode_pair_feedback(
    payload: bytes, n_states: int, n_actions: int, value_bound: float
) -> PairFeedback:
    """Decode and validate pair feedback against the table's shape; raises ``WireError``."""
    msg = _unpack(payload, "pair_feedback")
    seq, sender = _header(msg)
    s = msg.get("s")
    a = msg.get("a")
    if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < n_states:
        raise WireError("unknown_state", f"'s' = {s!r} is not a state in [0, {n_states})")
    if isinstance(a, bool) or not isinstance(a, int) or not 0 <= a < n_actions:
        raise WireError("action_range", f"'a' = {a!r} is not an action in [0, {n_actions})")
    value = _bounded(msg, "value", value_bound)
    agent, task = _opt_int(msg, "agent", 0), _opt_int(msg, "task", 0)
    return PairFeedback(s, a, value, seq, sender, agent, task)


ADVICE_STATE_DTYPE = np.dtype("<i8")


def encode_advice(adv: Advice) -> bytes:
    out: dict[str, Any] = {
        **_envelope("potential", adv.seq, adv.sender),
        "clear": bool(adv.clear),
    }
    if adv.states is not None:
        out["states"] = _wire(adv.states, ADVICE_STATE_DTYPE)
        out["values"] = _wire(adv.values, Q_DTYPE)
    if adv.feature is not None:
        out["feature"] = dict(adv.feature)
    return _pack(out)


def decode_advice(payload: bytes, n_states: int, bound: float) -> Advice:
    """Decode and validate advice against the receiver's state count and value bound.

    Named features: ``near`` (agent i, task j, scale v: Phi(s) = -v * J_ij(s), so with
    v > 0 states where agent i is close to task j are worth more) and ``frobenius``
    (scale v: Phi(s) = -v * ||J(s)||_F, the potential form of the simulated human, Eq. 5.4).
    Agent and task indices are checked by the learner, which knows the problem.
    """
    msg = _unpack(payload, "potential")
    seq, sender = _header(msg)
    clear = msg.get("clear", False)
    if not isinstance(clear, bool):
        raise WireError("header", "'clear' must be a bool")
    adv = Advice(clear=clear, seq=seq, sender=sender)
    has_states, feature = "states" in msg, msg.get("feature")
    if clear:
        return adv
    if has_states == (feature is not None):
        raise WireError("header", "advice needs exactly one of 'states'/'values' or 'feature'")
    if has_states:
        states = _array("states", msg["states"], ADVICE_STATE_DTYPE)
        values = _array("values", msg.get("values"), Q_DTYPE, len(states))
        if len(states) > MAX_ADVICE_STATES:
            raise WireError("length", f"{len(states)} advice states is too many")
        if len(states) and (int(states.min()) < 0 or int(states.max()) >= n_states):
            raise WireError(
                "unknown_state",
                f"advice states span [{int(states.min())}, {int(states.max())}], "
                f"the table has {n_states}",
            )
        if not np.isfinite(values).all():
            raise WireError("nonfinite", "advice values have NaN or inf")
        if len(values) and float(np.abs(values).max()) > bound:
            raise WireError("out_of_bounds", f"advice values exceed ±{bound:g}")
        adv.states, adv.values = states, values
        return adv
    if not isinstance(feature, dict) or feature.get("name") not in NAMED_FEATURES:
        name = feature.get("name") if isinstance(feature, dict) else feature
        raise WireError(
            "unknown_feature", f"advice feature {name!r} is not one of {', '.join(NAMED_FEATURES)}"
        )
    scale = _bounded(feature, "scale", bound)
    out = {"name": feature["name"], "scale": scale}
    if feature["name"] == "near":
        out["agent"] = _int(feature, "agent", 0, MAX_INDEX)
        out["task"] = _int(feature, "task", 0, MAX_INDEX)
    adv.feature = out
    return adv


def finite_or_none(x: float) -> float | None:
    """Stats carry None for undefined numbers (msgpack has NaN, JSON consumers do not)."""
    return x if isinstance(x, int | float) and math.isfinite(x) else None


def decode_human(
    kind: str,
    payload: bytes,
    *,
    n_states: int,
    n_actions: int,
    value_bound: float,
    potential_bound: float,
) -> Feedback | PairFeedback | Advice:
    """Decode a message of ``human/<kind>`` against the receiver's table and bounds."""
    if kind == Feedback.kind:
        return decode_feedback(payload, value_bound)
    if kind == PairFeedback.kind:
        return decode_pair_feedback(payload, n_states, n_actions, value_bound)
    if kind == Advice.kind:
        return decode_advice(payload, n_states, potential_bound)
    raise WireError("kind", f"no human message kind {kind!r}")
