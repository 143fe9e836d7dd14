"""The gpp wire protocol in one import: keys, message types and their codec.

The pieces live in ``fleet_wire.keys`` (key expressions), ``fleet_wire.messages`` (typed
dataclasses) and ``fleet_wire.codec`` (every encode and decode); this module re-exports
their public names so that callers need one import. docs/protocol.md documents all of it
and tests/test_protocol_doc.py checks the two agree.
"""

from fleet_wire import codec, keys, messages
from fleet_wire.codec import *  # noqa: F403
from fleet_wire.keys import *  # noqa: F403
from fleet_wire.messages import *  # noqa: F403

__all__ = [*keys.__all__, *messages.__all__, *codec.__all__]
