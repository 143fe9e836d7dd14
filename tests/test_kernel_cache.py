"""``kernels.cached()``: actors warm every kernel up front only when numba's cache holds
them all, so a fresh machine's first actor compiles what it uses, not everything.

An empty NUMBA_CACHE_DIR (a real process of its own) answers False and compiles nothing;
the cache this suite warmed before its tests (conftest) answers True. (Filling a cache of
its own would cost this test the 26 s of a cold compile.)
"""

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _cached(cache_dir: Path) -> str:
    code = "import gpp.kernels as k; print(k.cached())"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir), "PYTHONPATH": str(REPO)}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=REPO, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.strip().splitlines()[-1]


def test_an_empty_cache_is_not_cached(tmp_path):
    assert _cached(tmp_path / "empty") == "False"
    # Asking compiles nothing: no kernel's index was written.
    assert not list((tmp_path / "empty").rglob("*.nbi"))


def test_the_suites_warmed_cache_is_cached():
    """conftest warms every kernel in numba's default cache before the tests run."""
    import gpp.kernels as k

    assert k.cached() is True
