"""scripts/generalisation.py: the report separates a condition's room (the exact bound's
gain over greedy) from what the policy reaches of it, and a real run over two conditions
with the route base writes rows the report reads."""

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gpp.evaluation import PolicyTest

ROOT = Path(__file__).resolve().parents[1]


def _load(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / f"scripts/{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _test(name, length, **extra):
    length = np.asarray(length, np.float64)
    done = np.ones(len(length), bool)
    return PolicyTest(name, length * 10, length, 2 * length, done, 1000, extra)


def _row(condition, greedy, exact, learned):
    policies = _load("scaling").compare_rows(
        {
            "greedy": _test("greedy", greedy),
            "exact": _test("exact", exact, lower_length=exact),
            "learned": _test("learned", learned),
        }
    )
    return {
        "command": "python scripts/generalisation.py --n 2 --m 3",
        "train_condition": "uniform",
        "condition": condition,
        "policies": policies,
        "fallback_share": 0.0,
        "load1": 1.0,
        "train_episodes": 1,
        "train_decisions": 1,
        "train_s": 0.0,
        "stored_entries": 1,
    }


def test_gain_drops_while_the_share_of_the_exact_gain_stays(tmp_path, capsys):
    gen = _load("generalisation")
    home = _row("uniform", [1.0, 1.0], [0.5, 0.5], [0.75, 0.75])
    # depot: less room (exact gains 20%, not 50%), the same half of it reached
    depot = _row("depot", [2.0, 2.0], [1.6, 1.6], [1.8, 1.8])
    assert gen.gain(home, "learned")[0] == pytest.approx(0.25)
    assert gen.gain(depot, "learned")[0] == pytest.approx(0.10)
    assert gen.share(home, "learned")[0] == pytest.approx(0.5)
    assert gen.share(depot, "learned")[0] == pytest.approx(0.5)
    path = tmp_path / "rows.jsonl"
    path.write_text(json.dumps(home) + "\n" + json.dumps(depot) + "\n")
    assert gen.report(str(path)) == 0
    out = capsys.readouterr().out
    # gain 25.0% -> 10.0%: a 15-point drop; share 50% -> 50%: no drop
    assert "| depot | 10.0% ± 0.0 | +15.0 |" in out
    # the exact bound's own gain drops by 30 points: the room, not the policy
    assert "| depot | 20.0% ± 0.0 | +30.0 | - | 50.0% | +0.0 |" in out
    assert "| uniform | 50.0% ± 0.0 | - | - | 50.0% | - |" in out


def test_share_and_paired_drop_errors_from_the_episodes():
    gen = _load("generalisation")
    home = {
        "greedy": _test("greedy", [1.0, 2.0, 3.0]),
        "learned": _test("learned", [0.8, 1.8, 2.2]),
        "exact": _test("exact", [0.5, 1.5, 2.0]),
    }
    share, infl = gen.episode_terms(home, "learned")["share"]
    assert share == pytest.approx((0.2 + 0.2 + 0.8) / (0.5 + 0.5 + 1.0))
    # delta method: residuals a - r b over mean(b)
    a, b = np.array([0.2, 0.2, 0.8]), np.array([0.5, 0.5, 1.0])
    assert gen._se(infl) == pytest.approx(np.std(a - share * b, ddof=1) / np.sqrt(3) / b.mean())
    # the same episodes scaled (a larger world in the same units): no drop, and no noise in it
    scaled = {k: _test(k, 2 * t.length) for k, t in home.items()}
    for stat in ("gain", "share"):
        here = gen.episode_terms(scaled, "learned")[stat]
        there = gen.episode_terms(home, "learned")[stat]
        assert here[0] == pytest.approx(there[0])
        assert gen._se(there[1] - here[1]) == pytest.approx(0.0, abs=1e-12)


def test_a_run_over_two_conditions_with_the_route_base(tmp_path):
    pytest.importorskip("ortools")
    out = tmp_path / "rows.jsonl"
    cmd = [sys.executable, "scripts/generalisation.py", "--n", "2", "--m", "3"]
    cmd += ["--episodes", "200", "--interrupt", "--test-episodes", "12", "--route", "regret"]
    cmd += ["--planner-episodes", "2", "--planner-time", "0.1"]
    cmd += ["--conditions", "uniform,depot", "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    subprocess.run(cmd, cwd=ROOT, env=env, check=True, capture_output=True, timeout=300)
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["condition"] for r in rows] == ["uniform", "depot"]
    for r in rows:
        p = r["policies"]
        assert {"route", "route_rollout", "learned_route_lookahead", "exact"} <= set(p)
        # on a static world the rollout over the route base never loses to it
        assert p["route_rollout"]["length"] <= p["route"]["length"] + 1e-9
        assert p["exact"]["length"] <= p["greedy"]["length"]
        assert p["planner"]["episodes"] == 2
        # the exact upper bound is the better of two plans, which a lookahead can beat a little
        assert 0 < p["learned_route_lookahead"]["share_of_exact"] < 1.01
    report = subprocess.run(
        [sys.executable, "scripts/generalisation.py", "--report", str(out)],
        cwd=ROOT,
        env=env,
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    assert "+ route lookahead share" in report and "| depot |" in report
    assert "(2 ep.; " in report
    assert "gain_drop_se" in rows[1]["policies"]["learned"]


def _script(name, *args):
    """Run scripts/NAME.py from the repository root; the finished process."""
    return subprocess.run(
        [sys.executable, f"scripts/{name}.py", *args],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_an_unknown_condition_is_refused_in_one_line():
    res = _script("generalisation", "--conditions", "uniform,moon")
    assert res.returncode == 2
    assert "unknown condition 'moon'" in res.stderr.splitlines()[-1]


@pytest.mark.parametrize("script", ["scaling", "generalisation"])
def test_exact_routes_too_large_are_refused_before_training(script):
    """--route exact at 10x30 is refused in one line, before any training starts."""
    res = _script(script, "--n", "10", "--m", "30", "--route", "exact")
    assert res.returncode == 2
    last = res.stderr.splitlines()[-1]
    assert "exact routes for 10 agents x 30 tasks" in last and "regret" in last
    assert "Traceback" not in res.stderr
