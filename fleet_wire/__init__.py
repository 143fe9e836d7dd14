"""The wire between the gpp processes: key expressions, message encoding, Zenoh sessions.

``fleet_wire.protocol`` is the one module that owns key expressions and message
encoding/decoding (msgpack with packed numpy buffers, a schema version in every message);
``fleet_wire.snapshots`` keeps the keyframe state for full/delta policy snapshots;
``fleet_wire.zsession`` turns --mode/--connect/--listen flags into a ``zenoh.Config``;
``fleet_wire.signals`` gives every service the same clean-shutdown flag. The core package
``gpp`` never imports any of this (tests/test_core_isolation.py enforces that).
"""
