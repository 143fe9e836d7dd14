"""Problems declare what they can do; no code outside the registry recognises one by name."""

import ast
import pathlib

import pytest

from gpp.problems import capabilities, make, names, params_class

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("gpp", "fleet_wire", "actors", "learner_service", "operator_console", "fleet", "cli")
# Where a problem name is data rather than a test of identity: the registry itself, the
# problems' own modules, the config module's per-problem defaults, and the baseline solvers,
# each written for particular problems whose state it reads (callers ask the capabilities
# whether a solver applies, the solver checks its own input).
OWNERS = ("gpp/problems/", "gpp/config.py", "gpp/baselines/")
# Code another change owns, to be moved onto capabilities there; delete the entry with it.
PENDING: dict[str, str] = {}


def recognitions(tree, problems):
    """Problem names compared with a problem's name (``problem.name == "maze"``) or listed
    together (``("vrp", "maze", "taxi")``); a word that happens to be a problem's name, such
    as the "taxi" agent dynamics model in ``kind == "taxi"``, is not a recognition."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare):
            operands = [node.left, *node.comparators]
            names_ = " ".join(ast.unparse(o) for o in operands if not isinstance(o, ast.Constant))
            hits = [o for o in operands if isinstance(o, ast.Constant) and o.value in problems]
            hits = hits if "name" in names_ or "problem" in names_ else []
        elif isinstance(node, ast.Tuple | ast.List | ast.Set):
            hits = [e for e in node.elts if isinstance(e, ast.Constant) and e.value in problems]
            hits = hits if len(hits) > 1 else []
        else:
            continue
        yield from hits


def found():
    problems = set(names())
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if not rel.startswith(OWNERS):
                for node in recognitions(ast.parse(path.read_text()), problems):
                    yield rel, f"{rel}:{node.lineno}: {node.value!r}"


def test_no_code_recognises_a_problem_by_name():
    assert [where for rel, where in found() if rel not in PENDING] == []


@pytest.mark.parametrize("name", names())
def test_capabilities_match_what_the_problem_does(name):
    from gpp import evaluation as ev
    from gpp.params import ParamError

    caps = capabilities(name)
    problem = make(name)
    assert caps.value_iteration == callable(getattr(problem, "value_iteration", None))
    assert caps.world in ("grid", "plane", None)
    small = make(name, m=1) if "m" in vars(problem.params) else problem
    start = ev.start_states(small, 2, 0)
    if caps.exact_optimum and caps.deterministic(small.params):
        assert ev.optimal_test(small, start).completed.all()
    elif not caps.exact_optimum:
        with pytest.raises(ParamError):
            ev.optimal_test(small, start)


def test_unknown_problem_has_no_capabilities():
    from gpp.params import ParamError

    with pytest.raises(ParamError, match="unknown problem"):
        capabilities("nosuch")


def test_the_fleet_problems_share_one_parameter_block():
    """A parameter both fleet problems have is defined once, in their shared base (a
    problem may redeclare it to change its default or wording, never its meaning)."""
    import dataclasses

    from gpp.problems.fleet_params import FleetParams

    shared = {f.name for f in dataclasses.fields(FleetParams)}
    fields = [{f.name for f in dataclasses.fields(params_class(n))} for n in ("vrp", "taxi")]
    assert fields[0] & fields[1] == shared
    for name in ("vrp", "taxi"):
        assert issubclass(params_class(name), FleetParams)
