"""Problems declare what they can do; no code outside the registry recognises one by name."""

import ast
import pathlib

import pytest

from gpp.problems import capabilities, make, names

ROOT = pathlib.Path(__file__).resolve().parents[1]
# Where a problem name is data rather than a test of identity: the registry itself, the
# problems' own modules, and the config module's per-problem defaults.
OWNERS = ("gpp/problems/", "gpp/config.py")


def docstrings(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                yield body[0].value


def test_the_core_recognises_no_problem_by_name():
    problems = set(names())
    found = []
    for path in sorted((ROOT / "gpp").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith(OWNERS):
            continue
        tree = ast.parse(path.read_text())
        skip = {id(d) for d in docstrings(tree)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and id(node) not in skip and node.value in problems:
                found.append(f"{rel}:{node.lineno}: {node.value!r}")
    assert found == []


@pytest.mark.parametrize("name", names())
def test_capabilities_match_what_the_problem_does(name):
    caps = capabilities(name)
    problem = make(name)
    assert caps.value_iteration == hasattr(problem, "value_iteration")
    assert caps.world in ("grid", "plane", None)
    if caps.deterministic(problem.params) and caps.exact_optimum:
        from gpp import evaluation as ev

        start = ev.start_states(make(name, m=1) if "m" in vars(problem.params) else problem, 2, 0)
        assert ev.optimal_test(make(name, m=1), start).completed.all()


def test_unknown_problem_has_no_capabilities():
    from gpp.params import ParamError

    with pytest.raises(ParamError, match="unknown problem"):
        capabilities("nosuch")
