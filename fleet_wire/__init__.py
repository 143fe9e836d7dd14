"""The wire between the gpp processes: key expressions, messages, their encoding, Zenoh.

``keys`` spells every key expression, ``messages`` holds every message as a typed
dataclass (control as a tagged union), ``codec`` is the one module that encodes and
decodes them (msgpack with packed numpy buffers, a schema version in every message), and
``protocol`` re-exports the three (docs/protocol.md; tests/test_protocol_doc.py keeps the
two in step). ``adapters`` has the Zenoh helpers every role shares (``fetch_latest``),
``snapshots`` the keyframe-and-link chain of policy snapshots, ``zsession`` turns
--mode/--connect/--listen flags into a ``zenoh.Config``, and ``signals`` gives every
service the same clean-shutdown flag. The core package ``gpp`` never imports any of this
(tests/test_core_isolation.py enforces that).
"""
