"""Problem registry: ``make(name, **overrides)`` builds a validated problem, and
``capabilities(name)`` says what it can do, so no caller has to recognise it by name."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from gpp.params import ParamError, build
from gpp.problems.base import Batch, Decision, Problem


def _never(params: Any) -> bool:
    return False


@dataclass(frozen=True)
class Capabilities:
    """What a registered problem offers beyond the ``Problem`` interface."""

    # True for the parameter values whose episodes depend on the start state only.
    deterministic: Callable[[Any], bool] = _never
    # gpp.baselines.optimal solves its deterministic SMDP instances exactly (policy-test,
    # experiments' "optimal" column).
    exact_optimum: bool = False
    # problem.value_iteration() gives the exact Q* (ground truth for learning curves).
    value_iteration: bool = False
    # How a viewer draws its world: "grid" (maze cells) or "plane" (agents and tasks at
    # coordinates); None: no world view.
    world: str | None = None


_REGISTRY: dict[str, tuple[Callable[[], type], Callable[[], type], Capabilities]] = {}


def register(
    name: str,
    params: Callable[[], type],
    problem: Callable[[], type],
    capabilities: Capabilities | None = None,
) -> None:
    """Register a problem; classes are given lazily so importing gpp stays cheap."""
    _REGISTRY[name] = (params, problem, capabilities or Capabilities())


def names() -> list[str]:
    return sorted(_REGISTRY)


def params_class(name: str) -> type:
    if name not in _REGISTRY:
        raise ParamError(f"unknown problem '{name}': choose one of {', '.join(names())}")
    return _REGISTRY[name][0]()


def capabilities(name: str) -> Capabilities:
    params_class(name)  # the one "unknown problem" message
    return _REGISTRY[name][2]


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
    from gpp.learning.greedy_first import GreedyFirst
    from gpp.learning.taxi_route import TaxiRouteBase
    from gpp.problems.taxi import Taxi

    def build(params):
        # greedy_first changes what action 0 means, so the table, its policy test and
        # every reader of it agree on it by building the problem the same way.
        if not params.greedy_first:
            return Taxi(params)
        reference = TaxiRouteBase() if params.reference == "route" else None
        return GreedyFirst(Taxi(params), reference=reference)

    return build


def _agent_params():
    from gpp.problems.agent_view import AgentVrpParams

    return AgentVrpParams


def _agent():
    from gpp.problems.agent_view import AgentView

    return AgentView


def _chain_params():
    from gpp.problems.chain import ChainParams

    return ChainParams


def _chain():
    from gpp.problems.chain import Chain

    return Chain


def _static_fleet(p) -> bool:
    return p.p_fail == 0 and p.env == "static" and p.task == "static"


def _p_fail_0(p) -> bool:
    return p.p_fail == 0


register(
    "vrp",
    _vrp_params,
    _vrp,
    Capabilities(deterministic=_static_fleet, exact_optimum=True, world="plane"),
)
register(
    "vrp-agent",
    _agent_params,
    _agent,
    Capabilities(deterministic=_static_fleet, world="plane"),
)
register(
    "maze",
    _maze_params,
    _maze,
    Capabilities(deterministic=_p_fail_0, value_iteration=True, world="grid"),
)
register("taxi", _taxi_params, _taxi, Capabilities(deterministic=_static_fleet, world="plane"))
register(
    "chain", _chain_params, _chain, Capabilities(deterministic=_p_fail_0, value_iteration=True)
)

__all__ = [
    "Batch",
    "Capabilities",
    "Decision",
    "Problem",
    "capabilities",
    "make",
    "names",
    "params_class",
    "register",
]
