"""docs/protocol.md against the code: keys, message kinds, control commands, the fields
each encoder puts on the wire, the stats schema and the rejection reasons."""

import re
from pathlib import Path

import msgpack
import numpy as np
import pytest

from fleet_wire import codec, messages
from fleet_wire.keys import Keys
from gpp.transitions import SCHEMA, Transitions

DOC = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text()


def section(title: str) -> str:
    """The text of the ``### `title` `` section (up to the next heading)."""
    m = re.search(rf"^###? `?{re.escape(title)}`?\s*$(.*?)(?=^##)", DOC, re.M | re.S)
    assert m, f"docs/protocol.md has no section {title!r}"
    return m.group(1)


def ticked(text: str) -> set[str]:
    return set(re.findall(r"`([^`]+)`", text))


def table_column(text: str) -> list[str]:
    """The backticked first cells of a markdown table's rows."""
    return re.findall(r"^\| `([^`]+)` \|", text, re.M)


def test_every_key_is_documented_and_every_documented_key_exists():
    documented = {k for k in table_column(DOC) if k.startswith("gpp/")}
    assert documented == set(Keys.TEMPLATES)
    # The templates are what Keys spells (placeholders filled in).
    k = Keys("r")
    spelled = {
        k.transitions(3), k.policy, k.policy_latest, k.stats("actor", 3), k.alive("actor", 3),
        k.control("pause"), *(k.human(kind) for kind in ("feedback", "potential", "pair_feedback")),
    }  # fmt: skip
    filled = {
        t.replace("<run>", "r").replace("<actor>", "3").replace("<role>", "actor")
        .replace("<id>", "3").replace("<command>", "pause")
        for t in Keys.TEMPLATES
    }  # fmt: skip
    assert filled == spelled


def test_every_message_kind_has_a_section_and_every_section_is_a_kind():
    headed = set(re.findall(r"^### `(\w+)`\s*$", DOC, re.M))
    assert headed == set(messages.MESSAGE_TYPES)


def test_control_commands_table_matches_the_tagged_union():
    rows = table_column(section("control"))
    assert rows == list(messages.CONTROL_COMMANDS)
    text = section("control")
    for command, cls in messages.CONTROL_TYPES.items():
        assert f"`{cls.__name__}`" in text, command


OPERATOR = {"w": 0.0, "paused": False, "greedy_prob": None, "eta": None}


def sample_payloads() -> dict[str, list[bytes]]:
    """One encoded message of each kind (every optional field present)."""
    n = 2
    b = Transitions(**{name: np.zeros(n, dt) for name, dt in SCHEMA.items()})
    none = np.zeros(0, np.int64)
    return {
        "transitions": [
            codec.encode_transitions(messages.TransitionBatch(0, 0, 0, b, 0, 0, none, none * 1.0))
        ],
        "snapshot": [
            codec.encode_snapshot(
                messages.SnapshotMessage(
                    1, 1, (2, 2), q=np.zeros((2, 2)), config={"a": 1}, operator=OPERATOR
                )
            )
        ],
        "stats": [codec.encode_stats(messages.Stats("actor", 0, 0, {}))],
        "control": [codec.encode_control(cls()) for cls in messages.CONTROL_TYPES.values()],
        "feedback": [codec.encode_feedback(messages.Feedback(0, 1.0))],
        "pair_feedback": [codec.encode_pair_feedback(messages.PairFeedback(0, 0, 1.0))],
        "potential": [
            codec.encode_advice(messages.Advice(states=np.zeros(1, np.int64), values=np.zeros(1))),
            codec.encode_advice(messages.Advice(feature={"name": "frobenius", "scale": 1.0})),
        ],
    }


ENVELOPE = {"schema", "kind", "seq", "sender", "sent"}  # documented once, in "Messages"


@pytest.mark.parametrize("kind", sorted(messages.MESSAGE_TYPES))
def test_every_wire_field_is_documented_in_its_section(kind):
    payloads = sample_payloads()[kind]
    text = section(kind) + (section("Operator messages") if kind != "transitions" else "")
    for payload in payloads:
        msg = msgpack.unpackb(payload)
        assert msg["kind"] == kind
        missing = set(msg) - ENVELOPE - ticked(text)
        assert not missing, f"{kind}: fields {sorted(missing)} are not in docs/protocol.md"


def test_stats_required_fields_are_documented_per_role():
    text = section("stats")
    for role, fields in messages.STATS_FIELDS.items():
        para = re.search(rf"^{role.capitalize()} \(required\):(.*?)(?:\n\n)", text, re.M | re.S)
        assert para, role
        listed = ticked(para.group(1).split(". Also")[0])
        assert listed == set(fields), role


def test_rejection_reasons_table_matches_the_code():
    rows = [r for r in table_column(section("Validation and rejection"))]
    assert rows == list(codec.REJECT_REASONS)
