"""Every message of the gpp wire, as typed dataclasses (docs/protocol.md, "Messages").

No encoding here: ``fleet_wire.codec`` turns these into bytes and back (and is the only
module that does). Control messages are a tagged union: one class per command, all
subclasses of ``Control``, the tag being the class's ``command``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from gpp.transitions import Transitions

__all__ = [
    "Advice",
    "Autonomy",
    "CONTROL_COMMANDS",
    "CONTROL_TYPES",
    "Control",
    "DEFAULT_HUMAN_BOUND",
    "Explore",
    "Feedback",
    "MAX_ADVICE_STATES",
    "MAX_INDEX",
    "MAX_WINDOW",
    "MESSAGE_TYPES",
    "NAMED_FEATURES",
    "OperatorCommand",
    "PairFeedback",
    "Pause",
    "PolicyTest",
    "Resume",
    "STATS_FIELDS",
    "SnapshotMessage",
    "Stats",
    "Stop",
    "TransitionBatch",
]


# -- actor -> learner --------------------------------------------------------------------------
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
    # Oldest seq the actor can still re-send: seqs below it that the learner lacks were
    # dropped on purpose (its unacknowledged buffer overflowed) and will never come.
    floor: int = 0
    # How full that buffer was (0..1 of its bound): the learner checkpoints early when one
    # is half full, since only a checkpoint lets the actor forget what it keeps.
    pressure: float = 0.0

    kind: ClassVar[str] = "transitions"

    @property
    def episodes(self) -> int:
        return len(self.lengths)


# -- learner -> actors, consoles ---------------------------------------------------------------
@dataclass
class SnapshotMessage:
    """A policy snapshot on the wire: a keyframe or a link of the learner's chain.

    A keyframe holds the full table at version ``base`` (== ``version`` from this
    learner), dense (``q``) or sparse (``q_keys``: sorted flat keys s * A + a of the
    entries that differ from ``init``, ``q_values`` their values). A link has no table:
    ``index``/``values`` are the flat entries that changed from version ``prev`` (the
    previous broadcast) to ``version``, and ``base`` names the chain's keyframe. A
    receiver holding the table of exactly ``prev`` rebuilds version ``version`` exactly
    (fleet_wire/snapshots.py). Older senders' deltas went against the keyframe: without
    ``prev`` on the wire it is ``base``.
    """

    version: int
    base: int
    shape: tuple[int, int]
    q: np.ndarray | None = None  # (S, A) float64 at version `base`
    index: np.ndarray | None = None  # flat indices into q.ravel(), strictly increasing
    values: np.ndarray | None = None
    episodes: int = 0  # episodes the learner has applied (for the actors' schedules)
    updates: int = 0  # Q updates applied
    acks: list[tuple[int, int, int]] = field(default_factory=list)  # (actor, epoch, last seq)
    # The same, as held by the newest checkpoint written: what survives a learner crash.
    # Actors keep (and re-send to a restarted learner) every batch above it.
    durable: list[tuple[int, int, int]] = field(default_factory=list)
    final: bool = False  # the learner has finished: actors should stop
    config: dict[str, Any] | None = None  # the run's TrainConfig (query replies only)
    # The learner's operator state (w, paused, greedy_prob, eta; query replies only), so a
    # process that joins late starts with the fleet's settings.
    operator: dict[str, Any] | None = None
    sent: float = 0.0
    seq: int = 0  # broadcast counter (query replies use the last broadcast's)
    # Random id of the learner process that sent it, new at every start (0: not given).
    # Actors adopt snapshots, and honour ``final``, only from the learner they set up with.
    learner_id: int = 0
    prev: int | None = None  # a link applies to the table of this version (None: base)
    q_keys: np.ndarray | None = None  # sparse keyframe: sorted flat keys ...
    q_values: np.ndarray | None = None  # ... and their values
    init: float = 0.0  # the value of every entry a sparse keyframe does not list

    kind: ClassVar[str] = "snapshot"

    def __post_init__(self):
        if self.prev is None:
            self.prev = self.base

    @property
    def is_delta(self) -> bool:
        """A link (no table in the message)."""
        return self.q is None and self.q_keys is None


@dataclass
class Stats:
    """Counters of one process (``role`` learner or actor, ``ident`` its id).

    ``values`` holds the counters; the codec checks the fields every reader relies on
    (``STATS_FIELDS``) so a reader can index them without guarding each one.
    """

    role: str
    ident: int | str
    seq: int
    values: dict[str, Any]
    t: float = 0.0

    kind: ClassVar[str] = "stats"

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    def get(self, name: str, default: Any = None) -> Any:
        return self.values.get(name, default)


# Fields a stats message of each role must carry, with their types (None allowed where
# the tuple lists type(None)). Readers index these; anything else they read with .get.
_NUM = (int, float)
STATS_FIELDS: dict[str, dict[str, tuple[type, ...]]] = {
    "learner": {
        "run": (str,),
        "done": (bool,),
        "reason": (str,),
        "version": (int,),
        "episodes": (int,),
        "episodes_target": (int,),
        "transitions": (int,),
        "batches": (int,),
        "updates": (int,),
        "transitions_per_s": _NUM,
        "worst_lag": (int,),
        "live_actors": (list,),
        "actors": (dict,),
        "rejected": (dict,),
        "duplicates": (int,),
        "gaps": (int,),
        "test_gap_to_greedy": (*_NUM, type(None)),
        "operator": (dict,),
    },
    "actor": {
        "epoch": (int,),
        "sent_batches": (int,),
        "sent_transitions": (int,),
        "acked": (int,),
        "episodes": (int,),
        "version": (int,),
        "newest": (int,),
        "lag": (int,),
        "paused": (bool,),
    },
}


# -- operator -> learner, actors, `gpp run`: control (a tagged union) --------------------------
@dataclass
class Control:
    """Envelope of every control message: ``seq`` per ``sender`` (so a receiver can order,
    count and acknowledge it) and the sender's wall clock."""

    seq: int = 0
    sender: str = "console"
    sent: float = 0.0

    kind: ClassVar[str] = "control"
    command: ClassVar[str] = ""


@dataclass
class Stop(Control):
    """End the run (learner and actors), like SIGTERM."""

    command: ClassVar[str] = "stop"


@dataclass
class Pause(Control):
    """Actors publish what they hold and idle until resume."""

    command: ClassVar[str] = "pause"


@dataclass
class Resume(Control):
    command: ClassVar[str] = "resume"


@dataclass
class Autonomy(Control):
    """The human weight w of Eq. 5.3 (0 autonomous ... 1 manual)."""

    w: float = 0.0

    command: ClassVar[str] = "autonomy"


@dataclass
class Explore(Control):
    """The actors' greedy probability (the thesis's epsilon) and/or pi_3's eta; None
    leaves that one unchanged (at least one is given)."""

    greedy_prob: float | None = None
    eta: float | None = None

    command: ClassVar[str] = "explore"


@dataclass
class PolicyTest(Control):
    """The learner runs its policy test now and publishes the result in its stats."""

    command: ClassVar[str] = "policy_test"


@dataclass
class OperatorCommand(Control):
    """Allocate ``agent`` to ``task`` (None: no task) for ``decisions`` decisions (None:
    until the task is done); executed by `gpp run`, acknowledged by learner and actors."""

    agent: int = 0
    task: int | None = None
    decisions: int | None = None

    command: ClassVar[str] = "command"


CONTROL_TYPES: dict[str, type[Control]] = {
    c.command: c for c in (Stop, Pause, Resume, Autonomy, Explore, PolicyTest, OperatorCommand)
}
CONTROL_COMMANDS = tuple(CONTROL_TYPES)


# -- operator -> learner: human input ----------------------------------------------------------
# Limits every sender and receiver of operator messages shares.
DEFAULT_HUMAN_BOUND = 10.0  # largest |value| of feedback a learner accepts unless told
MAX_WINDOW = 1 << 16  # credit window of feedback, in decisions
MAX_ADVICE_STATES = 1 << 24  # states in one sparse potential
MAX_INDEX = 1 << 16  # agent and task indices in a named advice feature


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

    kind: ClassVar[str] = "feedback"


@dataclass
class PairFeedback:
    """Human reward for one explicit (s, a): Q(s, a) gains alpha_h * w * value, with the
    learner's w (the sender has none of its own). ``agent``/``task`` name the operator
    command it came from, for the record."""

    s: int
    a: int
    value: float
    seq: int = 0
    sender: str = "run"
    agent: int | None = None
    task: int | None = None

    kind: ClassVar[str] = "pair_feedback"


NAMED_FEATURES = ("near", "frobenius")  # see codec.decode_advice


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

    kind: ClassVar[str] = "potential"


# Every message class by its wire ``kind`` (control's commands are in CONTROL_TYPES).
MESSAGE_TYPES: dict[str, type] = {
    c.kind: c
    for c in (TransitionBatch, SnapshotMessage, Stats, Control, Feedback, PairFeedback, Advice)
}
