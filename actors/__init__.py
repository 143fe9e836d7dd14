"""Rollout actor processes (``gpp actor``): ``gpp.rollout`` with a Zenoh sink and source."""

# Sent batches an actor keeps until a learner checkpoint holds them (``gpp actor
# --unacked-mb``). 128 MB: about 2,200 batches of B=1024 (57 KB each), 10 s of one actor
# at 220 batches/s on the default problem; `gpp up` checkpoints every 10 s.
DEFAULT_UNACKED_MB = 128.0
