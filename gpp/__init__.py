"""gpp: the Generalized Planning Problem core (problems, simulators, baselines, learning).

This package holds no transport or UI code; actors/, learner_service/ and
operator_console/ build the distributed system on top of it.

The notebook API (``gpp.learn``, ``gpp.load``, ``gpp.policy_test``, ``gpp.recording``;
see ``gpp.api``) is imported on first use, so ``import gpp`` stays cheap (no numpy).
"""

VERSION = "0.1.0"  # pyproject.toml says the same (tests/test_packaging.py checks)
__version__ = VERSION

_API = ("learn", "load", "policy_test", "recording", "Policy", "Run")


def __getattr__(name: str):
    if name in _API:
        from gpp import api

        return getattr(api, name)
    raise AttributeError(f"module 'gpp' has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_API])
