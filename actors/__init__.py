"""Rollout actor processes (``gpp actor``): ``gpp.rollout`` with a Zenoh sink and source."""
