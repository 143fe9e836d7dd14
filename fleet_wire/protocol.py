"""The gpp wire protocol: key expressions and versioned msgpack messages (docs/protocol.md).

Every message is a msgpack map with ``schema`` (this module's ``SCHEMA_VERSION``) and
``kind``; streams that can lose or repeat messages also carry ``seq``. Arrays travel as
``[dtype, raw bytes]`` pairs (little-endian numpy buffers), never as lists of Python
objects, so a batch of 1024 transitions is ten memcpys on each side.

Decoding validates everything a sender could get wrong (schema version, kind, field set,
dtypes, buffer lengths, finite rewards, state and action ranges against the receiver's
table) and raises ``WireError`` whose ``reason`` is one word from ``REJECT_REASONS`` (what
the learner counts) and whose message is one line.
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from gpp.params import ParamError
from gpp.transitions import SCHEMA, Transitions

SCHEMA_VERSION = 2  # 2: transition field k (duration) is float64, real in continuous time
ROOT = "gpp"
ACTOR_ID_LIMIT = 1 << 32  # actor ids are uint32 on the wire (deploy/ derives them by CRC)

# Why a message was rejected; the learner's stats count these.
REJECT_REASONS = (
    "undecodable",  # not msgpack, or not a map
    "schema",  # missing or different schema version
    "kind",  # wrong message kind for the key
    "header",  # a header field is missing or has the wrong type or range
    "key_mismatch",  # the actor id in the key differs from the one in the payload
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
)

_RUN_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_ROLE_NAME = re.compile(r"^[a-z][a-z0-9_]{0,31}$")


class WireError(ValueError):
    """A message that does not satisfy the protocol; ``reason`` is in ``REJECT_REASONS``."""

    def __init__(self, reason: str, detail: str):
        assert reason in REJECT_REASONS, reason
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


# -- key expressions ---------------------------------------------------------------------------
def check_run(run: str) -> str:
    """A run name is one key chunk: letters, digits, '_', '.', '-' (no '/', '*', '$')."""
    if not isinstance(run, str) or not _RUN_NAME.match(run):
        raise ParamError(
            f"parameter 'run' = {run!r} is not allowed: must be 1-64 letters, digits, "
            "'_', '.' or '-', starting with a letter or digit"
        )
    return run


def check_actor_id(actor: int) -> int:
    if not 0 <= int(actor) < ACTOR_ID_LIMIT:
        raise ParamError(f"parameter 'id' = {actor} is out of range: must be in [0, 2**32)")
    return int(actor)


class Keys:
    """Every key expression of one run (the only place that spells them)."""

    def __init__(self, run: str):
        self.run = check_run(run)
        self.prefix = f"{ROOT}/{run}"

    def transitions(self, actor: int) -> str:
        return f"{self.prefix}/transitions/{int(actor)}"

    @property
    def transitions_all(self) -> str:
        return f"{self.prefix}/transitions/*"

    @property
    def policy(self) -> str:
        """Broadcast snapshots (full or delta)."""
        return f"{self.prefix}/policy"

    @property
    def policy_latest(self) -> str:
        """Queryable: the newest full snapshot plus the run config."""
        return f"{self.prefix}/policy/latest"

    def stats(self, role: str, ident: int | str) -> str:
        if not _ROLE_NAME.match(role):
            raise ValueError(f"role {role!r} is not a key chunk")
        return f"{self.prefix}/stats/{role}/{ident}"

    @property
    def stats_all(self) -> str:
        return f"{self.prefix}/stats/**"

    def alive(self, role: str, ident: int | str) -> str:
        """Liveliness token of one process."""
        if not _ROLE_NAME.match(role):
            raise ValueError(f"role {role!r} is not a key chunk")
        return f"{self.prefix}/alive/{role}/{ident}"

    @property
    def alive_all(self) -> str:
        return f"{self.prefix}/alive/**"

    def control(self, command: str) -> str:
        """Operator commands (CONTROL_COMMANDS); learner and actors both listen."""
        return f"{self.prefix}/control/{command}"

    @property
    def control_all(self) -> str:
        return f"{self.prefix}/control/**"

    def human(self, kind: str) -> str:
        """Operator input to the learner: ``feedback`` or ``potential`` (HUMAN_KINDS)."""
        if kind not in HUMAN_KINDS:
            raise ValueError(f"unknown human message kind {kind!r}")
        return f"{self.prefix}/human/{kind}"

    @property
    def human_all(self) -> str:
        """The operator console's human feedback and advice."""
        return f"{self.prefix}/human/**"

    def actor_of(self, key: str) -> int | None:
        """The actor id of a transitions key, or None if it is not one."""
        head = f"{self.prefix}/transitions/"
        if not key.startswith(head):
            return None
        tail = key[len(head) :]
        return int(tail) if tail.isdigit() else None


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


@dataclass
class TransitionBatch:
    """One actor message: a batch plus its tag and what the actor knew when it acted."""

    actor: int
    epoch: int  # incarnation of the actor id (a restarted actor gets a new one)
    seq: int  # 0, 1, 2, ... per (actor, epoch)
    batch: Transitions
    version: int  # snapshot version the actor acted on
    newest: int  # newest snapshot version the actor had seen
    lengths: np.ndarray  # durations (dt units) of the episodes that finished in this batch
    returns: np.ndarray  # their returns
    sync: bool = False  # the actor waits for the snapshot that includes this batch
    sent: float = 0.0  # sender's wall clock (time.time())

    @property
    def episodes(self) -> int:
        return len(self.lengths)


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
        # k = 0 is what Problem.decide reports for an episode that is already done.
        if int(arrays["k"].min()) < 0:
            raise WireError("value_range", "duration 'k' must be >= 0")
        if int(arrays["step"].min()) < 0 or int(arrays["episode"].min()) < 0:
            raise WireError("value_range", "'episode' and 'step' must be >= 0")
    fin = msg.get("finished")
    if not isinstance(fin, dict) or set(fin) != {"length", "ret"}:
        raise WireError("finished", "'finished' must map 'length' and 'ret' to arrays")
    lengths = _array("finished.length", fin["length"], LENGTH_DTYPE)
    returns = _array("finished.ret", fin["ret"], RETURN_DTYPE, len(lengths))
    ended = int((arrays["terminated"] | arrays["truncated"]).sum()) if n else 0
    if len(lengths) != ended:
        raise WireError("finished", f"{len(lengths)} finished episodes but {ended} ended rows")
    if len(lengths) and (lengths.min() < 0 or not np.isfinite(returns).all()):
        raise WireError("finished", "episode lengths must be >= 0 and returns finite")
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
    )


# -- policy snapshots --------------------------------------------------------------------------
Q_DTYPE = np.dtype("<f8")


def index_dtype(size: int) -> np.dtype:
    return np.dtype("<i4") if size < (1 << 31) else np.dtype("<i8")


@dataclass
class SnapshotMessage:
    """A policy snapshot on the wire.

    ``q`` is the full table at version ``base`` (present in full broadcasts and in query
    replies); ``index``/``values`` are the flat entries that changed from ``base`` to
    ``version`` (empty for a full snapshot, where ``base == version``). A receiver holding
    the table of version ``base`` (its keyframe) can rebuild version ``version`` exactly.
    """

    version: int
    base: int
    shape: tuple[int, int]
    q: np.ndarray | None = None  # (S, A) float64 at version `base`
    index: np.ndarray | None = None  # flat indices into q.ravel()
    values: np.ndarray | None = None
    episodes: int = 0  # episodes the learner has applied (for the actors' schedules)
    updates: int = 0  # Q updates applied
    acks: list[tuple[int, int, int]] = field(default_factory=list)  # (actor, epoch, last seq)
    final: bool = False  # the learner has finished: actors should stop
    config: dict[str, Any] | None = None  # the run's TrainConfig (query replies only)
    sent: float = 0.0
    seq: int = 0  # broadcast counter (query replies use the last broadcast's)
    # Random id of the learner process that sent it, new at every start (0: not given).
    # Actors adopt snapshots, and honour ``final``, only from the learner they set up with.
    learner_id: int = 0

    @property
    def is_delta(self) -> bool:
        return self.q is None


def encode_snapshot(msg: SnapshotMessage) -> bytes:
    S, A = msg.shape
    idt = index_dtype(S * A)
    out: dict[str, Any] = {
        "schema": SCHEMA_VERSION,
        "kind": "snapshot",
        "seq": int(msg.seq),
        "version": int(msg.version),
        "base": int(msg.base),
        "shape": [int(S), int(A)],
        "episodes": int(msg.episodes),
        "updates": int(msg.updates),
        "acks": [[int(a), int(e), int(s)] for a, e, s in msg.acks],
        "final": bool(msg.final),
        "sent": float(msg.sent or time.time()),
        "learner_id": int(msg.learner_id),
    }
    if msg.q is not None:
        out["q"] = _wire(msg.q.reshape(-1), Q_DTYPE)
    index = msg.index if msg.index is not None else np.empty(0, np.int64)
    values = msg.values if msg.values is not None else np.empty(0)
    out["index"] = _wire(index, idt)
    out["values"] = _wire(values, Q_DTYPE)
    if msg.config is not None:
        out["config"] = msg.config
    return _pack(out)


def decode_snapshot(payload: bytes, shape: tuple[int, int] | None = None) -> SnapshotMessage:
    """Decode and validate a snapshot (against ``shape`` when the receiver knows it)."""
    msg = _unpack(payload, "snapshot")
    version = _int(msg, "version")
    base = _int(msg, "base")
    if base > version:
        raise WireError("header", f"base {base} is newer than version {version}")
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
    q = None
    if "q" in msg:
        q = _array("q", msg["q"], Q_DTYPE, S * A).reshape(S, A)
        if not np.isfinite(q).all():
            raise WireError("nonfinite", "snapshot values have NaN or inf")
    elif base == version:
        raise WireError("header", "a snapshot without 'q' must be a delta (base < version)")
    index = _array("index", msg.get("index"), index_dtype(S * A))
    values = _array("values", msg.get("values"), Q_DTYPE, len(index))
    if len(index) and (int(index.min()) < 0 or int(index.max()) >= S * A):
        raise WireError("value_range", "delta index outside the table")
    if not np.isfinite(values).all():
        raise WireError("nonfinite", "delta values have NaN or inf")
    acks = msg.get("acks", [])
    if not isinstance(acks, list) or not all(
        isinstance(t, list) and len(t) == 3 and all(isinstance(x, int) for x in t) for t in acks
    ):
        raise WireError("header", "'acks' must be a list of [actor, epoch, seq]")
    config = msg.get("config")
    if config is not None and not isinstance(config, dict):
        raise WireError("header", "'config' must be a map")
    return SnapshotMessage(
        version=version,
        base=base,
        shape=(S, A),
        q=q,
        index=index,
        values=values,
        episodes=_int(msg, "episodes"),
        updates=_int(msg, "updates"),
        acks=[tuple(t) for t in acks],
        final=bool(msg.get("final", False)),
        config=config,
        sent=float(msg.get("sent", 0.0)),
        seq=_int(msg, "seq"),
        learner_id=_int(msg, "learner_id") if "learner_id" in msg else 0,
    )


# -- stats and control -------------------------------------------------------------------------
def encode_stats(role: str, ident: int | str, seq: int, values: dict[str, Any]) -> bytes:
    """Stats of one process; ``values`` is a JSON-like map of numbers, strings, maps."""
    return _pack(
        {
            "schema": SCHEMA_VERSION,
            "kind": "stats",
            "role": role,
            "id": ident,
            "seq": int(seq),
            "t": time.time(),
            **{k: v for k, v in values.items() if k not in ("schema", "kind", "role", "id")},
        }
    )


def decode_stats(payload: bytes) -> dict[str, Any]:
    msg = _unpack(payload, "stats")
    if not isinstance(msg.get("role"), str):
        raise WireError("header", "stats need a 'role'")
    _int(msg, "seq")
    return msg


# -- operator messages: control and human input -----------------------------------------------
# Every operator message carries schema, kind, seq (per sender, 0, 1, 2, ...) and sender (a
# short id of the console that sent it), so a receiver can order, count and acknowledge it.
# "command" (an operator's allocation for one agent) is for `gpp run`; the learner and
# actors validate and acknowledge it but do not act on it.
CONTROL_COMMANDS = ("stop", "pause", "resume", "autonomy", "explore", "policy_test", "command")
# feedback: credited to an actor's recent decisions; pair_feedback: to one explicit (s, a),
# as `gpp run` sends for each operator command; potential: advice over abstract states.
HUMAN_KINDS = ("feedback", "potential", "pair_feedback")
NAMED_FEATURES = ("near", "frobenius")  # see decode_potential
_SENDER = re.compile(r"^[A-Za-z0-9_.:-]{1,64}$")
MAX_WINDOW = 1 << 16
MAX_ADVICE_STATES = 1 << 24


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


def _unit(msg: dict, name: str, *, optional: bool = False) -> float | None:
    v = _number(msg, name, optional=optional)
    if v is not None and not 0.0 <= v <= 1.0:
        raise WireError("bad_weight", f"'{name}' = {v!r} must be in [0, 1]")
    return v


def encode_control(command: str, seq: int = 0, sender: str = "learner", **args: Any) -> bytes:
    """A control command: stop, pause, resume, autonomy (w), explore (greedy_prob, eta),
    policy_test."""
    if command not in CONTROL_COMMANDS:
        raise ValueError(f"unknown control command {command!r}")
    return _pack(
        {
            "schema": SCHEMA_VERSION,
            "kind": "control",
            "command": command,
            "seq": int(seq),
            "sender": sender,
            "sent": time.time(),
            **args,
        }
    )


def decode_control(payload: bytes) -> dict[str, Any]:
    """Decode and validate a control command (arguments included); raises ``WireError``."""
    msg = _unpack(payload, "control")
    command = msg.get("command")
    if command not in CONTROL_COMMANDS:
        raise WireError("header", f"unknown control command {command!r}")
    # Older senders (schema 1 before the console existed) sent stop without a sender.
    if command == "stop" and "sender" not in msg:
        msg["sender"] = "unknown"
    msg["seq"], msg["sender"] = _header(msg)
    if command == "autonomy":
        msg["w"] = _unit(msg, "w")
    elif command == "command":
        for name, lo in (("agent", 0), ("task", 0), ("decisions", 1)):
            v = msg.get(name)
            if v is None and name != "agent":
                continue
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise WireError("header", f"'{name}' = {v!r} must be an integer >= {lo}")
    elif command == "explore":
        msg["greedy_prob"] = _unit(msg, "greedy_prob", optional=True)
        msg["eta"] = _unit(msg, "eta", optional=True)
        if msg["greedy_prob"] is None and msg["eta"] is None:
            raise WireError("header", "explore needs 'greedy_prob' and/or 'eta'")
    return msg


@dataclass
class Feedback:
    """Transition feedback: ``value`` credited to ``actor``'s last ``window`` decisions
    (optionally only those of the last ``seconds``), the i-th newest weighted decay**i."""

    actor: int
    value: float
    window: int = 1
    seconds: float | None = None
    decay: float = 1.0
    seq: int = 0
    sender: str = "console"


def encode_feedback(fb: Feedback) -> bytes:
    return _pack(
        {
            "schema": SCHEMA_VERSION,
            "kind": "feedback",
            "seq": int(fb.seq),
            "sender": fb.sender,
            "sent": time.time(),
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
    value = _number(msg, "value")
    if abs(value) > value_bound:
        raise WireError("out_of_bounds", f"value {value:g} is outside ±{value_bound:g}")
    window = msg.get("window", 1)
    if not isinstance(window, int) or isinstance(window, bool) or not 1 <= window <= MAX_WINDOW:
        raise WireError("bad_window", f"'window' = {window!r} must be an integer in [1, 65536]")
    seconds = _number(msg, "seconds", optional=True)
    if seconds is not None and seconds <= 0:
        raise WireError("bad_window", f"'seconds' = {seconds:g} must be > 0")
    decay = _number(msg, "decay", optional=True)
    decay = 1.0 if decay is None else decay
    if not 0.0 < decay <= 1.0:
        raise WireError("bad_window", f"'decay' = {decay:g} must be in (0, 1]")
    return Feedback(actor, value, window, seconds, decay, seq, sender)


@dataclass
class PairFeedback:
    """Human reward for one explicit (s, a): Q(s, a) gains alpha_h * w * value."""

    s: int
    a: int
    value: float
    seq: int = 0
    sender: str = "run"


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
    value = _number(msg, "value")
    if abs(value) > value_bound:
        raise WireError("out_of_bounds", f"value {value:g} is outside ±{value_bound:g}")
    return PairFeedback(s, a, value, seq, sender)


@dataclass
class Advice:
    """Potential advice: a sparse potential over abstract states (``states``, ``values``;
    0 elsewhere), or a named feature the learner expands over all states; ``clear`` removes
    the advice."""

    states: np.ndarray | None = None
    values: np.ndarray | None = None
    feature: dict[str, Any] | None = None  # {"name": "near", "agent": i, "task": j, "scale": v}
    clear: bool = False
    seq: int = 0
    sender: str = "console"


ADVICE_STATE_DTYPE = np.dtype("<i8")


def encode_advice(adv: Advice) -> bytes:
    out: dict[str, Any] = {
        "schema": SCHEMA_VERSION,
        "kind": "potential",
        "seq": int(adv.seq),
        "sender": adv.sender,
        "sent": time.time(),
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
    scale = _number(feature, "scale")
    if abs(scale) > bound:
        raise WireError("out_of_bounds", f"advice scale {scale:g} exceeds ±{bound:g}")
    out = {"name": feature["name"], "scale": scale}
    if feature["name"] == "near":
        out["agent"] = _int(feature, "agent", 0, 1 << 16)
        out["task"] = _int(feature, "task", 0, 1 << 16)
    adv.feature = out
    return adv


def finite_or_none(x: float) -> float | None:
    """Stats carry None for undefined numbers (msgpack has NaN, JSON consumers do not)."""
    return x if isinstance(x, int | float) and math.isfinite(x) else None
