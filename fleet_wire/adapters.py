"""Zenoh adapters every role shares (the learner's queryable, seen from a client).

``fetch_latest`` asks ``policy/latest`` for the newest full snapshot and the run config:
actors start and resynchronise with it, the scripted human reads the run's problem from
it, tests use it to see the learner's table.
"""

from __future__ import annotations

import sys

import zenoh

from fleet_wire.codec import WireError, decode_snapshot
from fleet_wire.keys import Keys
from fleet_wire.messages import SnapshotMessage


def fetch_latest(
    session: zenoh.Session,
    keys: Keys,
    timeout: float = 1.0,
    learner_id: int | None = None,
    *,
    who: str = "gpp",
) -> SnapshotMessage | None:
    """The learner's newest snapshot and config, or None if no learner answered (a reply
    that does not decode is reported on stderr, as ``who``, and skipped).

    With ``learner_id``, only a reply from that learner counts (another queryable on the
    key cannot hand an actor its table)."""
    for reply in session.get(keys.policy_latest, timeout=timeout):
        if reply.ok is not None:
            try:
                msg = decode_snapshot(reply.ok.payload.to_bytes())
            except WireError as exc:
                print(f"{who}: bad reply from the learner: {exc}", file=sys.stderr)
                continue
            if learner_id is None or msg.learner_id == learner_id:
                return msg
    return None
