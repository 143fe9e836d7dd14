"""Rollout actor processes (``gpp actor``): ``gpp.rollout`` with a Zenoh sink and source."""

# Sent batches an actor keeps until a learner checkpoint holds them (``gpp actor
# --unacked-mb``). 128 MB: about 2,200 batches of B=1024 (57 KB each), 10 s of one actor
# at 220 batches/s on the default problem; `gpp up` checkpoints every 10 s.
DEFAULT_UNACKED_MB = 128.0

# Batches an actor has sent and the learner not yet applied before it waits (``gpp actor
# --max-inflight``; actors/actor.py, ``_window_full``). 64 batches of B = 1,024 are about
# 0.1 s of one actor on vrp 2x3, many learner turns and broadcasts (32 made the actors
# wait 0.7-1.1 s per run there, 64 0.2-0.4 s); four actors' windows fill the learner's
# queue (FIFO_DEPTH, 256 batches). docs/benchmarks/inflight_window.md.
DEFAULT_MAX_INFLIGHT = 64
