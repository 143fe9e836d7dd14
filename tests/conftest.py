"""Shared fixtures: ``procs`` starts `gpp` subcommands as real processes (tests/procs.py)
and stops every one of them by its pid when the test ends."""

import pytest
from procs import Procs


@pytest.fixture
def procs(tmp_path):
    ps = Procs(tmp_path)
    try:
        yield ps
    finally:
        ps.stop_all()
