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

SCHEMA_VERSION = 1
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
        """Reserved for the operator console; the learner listens to control/stop."""
        return f"{self.prefix}/control/{command}"

    @property
    def control_all(self) -> str:
        return f"{self.prefix}/control/**"

    @property
    def human_all(self) -> str:
        """Reserved for the operator console's human feedback and advice."""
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
LENGTH_DTYPE = np.dtype("<i8")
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
    lengths: np.ndarray  # primitive steps of the episodes that finished in this batch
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


CONTROL_COMMANDS = ("stop",)


def encode_control(command: str, seq: int = 0, **args: Any) -> bytes:
    if command not in CONTROL_COMMANDS:
        raise ValueError(f"unknown control command {command!r}")
    return _pack(
        {"schema": SCHEMA_VERSION, "kind": "control", "command": command, "seq": seq, **args}
    )


def decode_control(payload: bytes) -> dict[str, Any]:
    msg = _unpack(payload, "control")
    if msg.get("command") not in CONTROL_COMMANDS:
        raise WireError("header", f"unknown control command {msg.get('command')!r}")
    return msg


def finite_or_none(x: float) -> float | None:
    """Stats carry None for undefined numbers (msgpack has NaN, JSON consumers do not)."""
    return x if isinstance(x, int | float) and math.isfinite(x) else None
