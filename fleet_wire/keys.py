"""Every key expression of the gpp wire (docs/protocol.md, "Key expressions").

``Keys(run)`` is the only place that spells a key; ``Keys.TEMPLATES`` lists them all in
the form the documentation uses, which tests/test_protocol_doc.py checks against
docs/protocol.md.
"""

from __future__ import annotations

import re

from gpp.params import ParamError

__all__ = [
    "ACTOR_ID_LIMIT",
    "HUMAN_KINDS",
    "Keys",
    "ROLE_NAME",
    "ROOT",
    "check_actor_id",
    "check_run",
]


ROOT = "gpp"
ACTOR_ID_LIMIT = 1 << 32  # actor ids are uint32 on the wire (deploy/ derives them by CRC)
# Operator input to the learner on human/<kind>: feedback credited to an actor's recent
# decisions, pair_feedback to one explicit (s, a) (as `gpp run` sends for each operator
# command), potential: advice over abstract states.
HUMAN_KINDS = ("feedback", "potential", "pair_feedback")

_RUN_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
ROLE_NAME = re.compile(r"^[a-z][a-z0-9_]{0,31}$")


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

    # Each key (and wildcard) below, as docs/protocol.md writes it.
    TEMPLATES = (
        "gpp/<run>/transitions/<actor>",
        "gpp/<run>/policy",
        "gpp/<run>/policy/latest",
        "gpp/<run>/stats/<role>/<id>",
        "gpp/<run>/alive/<role>/<id>",
        "gpp/<run>/control/<command>",
        *(f"gpp/<run>/human/{kind}" for kind in HUMAN_KINDS),
    )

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

    def _of(self, topic: str, role: str, ident: int | str) -> str:
        if not ROLE_NAME.match(role):
            raise ValueError(f"role {role!r} is not a key chunk")
        return f"{self.prefix}/{topic}/{role}/{ident}"

    def stats(self, role: str, ident: int | str) -> str:
        return self._of("stats", role, ident)

    @property
    def stats_all(self) -> str:
        return f"{self.prefix}/stats/**"

    def alive(self, role: str, ident: int | str) -> str:
        """Liveliness token of one process."""
        return self._of("alive", role, ident)

    @property
    def alive_all(self) -> str:
        return f"{self.prefix}/alive/**"

    def control(self, command: str) -> str:
        """Operator commands (fleet_wire.messages.CONTROL_COMMANDS); learner and actors
        both listen."""
        if not ROLE_NAME.match(command):
            raise ValueError(f"control command {command!r} is not a key chunk")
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
        # ASCII digits only, and at most as many as a uint32 has: str.isdigit() is true for
        # '\u00b2', which int() refuses, and int() refuses 5,000 digits (both raised out of
        # the learner's loop on a forged key).
        if not (0 < len(tail) <= 10 and tail.isascii() and tail.isdigit()):
            return None
        return int(tail)
