"""Problem registry: ``make(name, **overrides)`` builds a validated problem."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from gpp.params import ParamError, build
from gpp.problems.base import Batch, Decision, Problem

_REGISTRY: dict[str, tuple[Callable[[], type], Callable[[], type]]] = {}


def register(name: str, params: Callable[[], type], problem: Callable[[], type]) -> None:
    """Register a problem; classes are given lazily so importing gpp stays cheap."""
    _REGISTRY[name] = (params, problem)


def names() -> list[str]:
    return sorted(_REGISTRY)


def params_class(name: str) -> type:
    if name not in _REGISTRY:
        raise ParamError(f"unknown problem '{name}': choose one of {', '.join(names())}")
    return _REGISTRY[name][0]()


def make(name: str, **overrides: Any) -> Problem:
    """Build problem ``name`` with its defaults plus validated ``overrides``."""
    params = build(params_class(name), overrides, where=f" for problem '{name}'")
    return _REGISTRY[name][1]()(params)


def _vrp_params():
    from gpp.problems.vrp import VrpParams

    return VrpParams


def _vrp():
    from gpp.problems.vrp import Vrp

    return Vrp


def _maze_params():
    from gpp.problems.maze import MazeParams

    return MazeParams


def _maze():
    from gpp.problems.maze import Maze

    return Maze


def _taxi_params():
    from gpp.problems.taxi import TaxiParams

    return TaxiParams


def _taxi():
    from gpp.problems.taxi import Taxi

    return Taxi


def _agent_params():
    from gpp.problems.agent_view import AgentVrpParams

    return AgentVrpParams


def _agent():
    from gpp.problems.agent_view import AgentView

    return AgentView


register("vrp", _vrp_params, _vrp)
register("vrp-agent", _agent_params, _agent)
register("maze", _maze_params, _maze)
register("taxi", _taxi_params, _taxi)

__all__ = ["Batch", "Decision", "Problem", "make", "names", "params_class", "register"]
