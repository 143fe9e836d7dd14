"""Shared fixtures: ``procs`` starts `gpp` subcommands as real processes (tests/procs.py)
and stops every one of them by its pid when the test ends."""

import pytest
from procs import Procs


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels():
    """Load, or on a fresh checkout compile (6-8 s), gpp/kernels.py once before any test,
    so the processes the tests start find numba's cache and no timed section pays it."""
    from gpp.kernels import warm

    warm()


@pytest.fixture
def procs(tmp_path):
    ps = Procs(tmp_path)
    try:
        yield ps
    finally:
        ps.stop_all()
