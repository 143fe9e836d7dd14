"""scripts/scaling.py's comparison: every gap is paired on the episodes both policies ran
(the planner runs only the first N) and both completed."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from gpp.evaluation import PolicyTest

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("scaling_script", ROOT / "scripts/scaling.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _test(name, length, completed=None, **extra):
    length = np.asarray(length, np.float64)
    completed = np.ones(len(length), bool) if completed is None else np.asarray(completed)
    return PolicyTest(name, length * 10, length, 2 * length, completed, 1000, dict(extra))


def test_gaps_are_paired_on_the_planners_episodes_and_completed_ones():
    rows = _script().compare_rows(
        {
            "greedy": _test("greedy", [1.0, 2.0, 4.0, 8.0]),
            "learned": _test("learned", [0.5, 3.0, 2.0, 100.0], [True, True, True, False]),
            "planner": _test("planner", [0.5, 1.0], latency_ms_median=3.0),
            "exact": _test("exact", [0.5, 1.0, 2.0, 4.0], lower_length=[0.25, 1.0, 2.0, 4.0]),
        }
    )
    learned, planner = rows["learned"], rows["planner"]
    # learned timed out on episode 4: compared on the first three only
    assert learned["vs_greedy"] == pytest.approx(5.5 / 7.0 - 1)
    assert learned["timeouts"] == 1
    assert learned["per_episode_worse_than_greedy"] == 1
    # against the planner: only its two episodes
    assert learned["vs_planner"] == pytest.approx(3.5 / 1.5 - 1)
    assert learned["length_on_planner_episodes"] == pytest.approx(1.75)
    assert planner["vs_greedy"] == pytest.approx(1.5 / 3.0 - 1)
    assert planner["episodes"] == 2 and planner["latency_ms_median"] == 3.0
    # exact: the upper bound, and the lower bound from extra
    assert learned["vs_exact"] == pytest.approx(5.5 / 3.5 - 1)
    assert learned["vs_exact_lower"] == pytest.approx(5.5 / 3.25 - 1)
    # its paired s.e. on the three completed episodes: differences (0, 2, 0) over 3.5 / 3
    se = np.std([0.0, 2.0, 0.0], ddof=1) / np.sqrt(3) / (3.5 / 3)
    assert learned["vs_exact_se"] == pytest.approx(se)
    assert rows["exact"]["vs_exact"] == 0.0
    # standard error of the paired gap: differences (0, 2) against the planner's mean 0.75
    assert learned["vs_planner_se"] == pytest.approx(np.std([0.0, 2.0], ddof=1) / np.sqrt(2) / 0.75)
    assert planner["vs_planner_se"] == 0.0


def test_report_lists_every_lookahead_variant_with_its_bases_and_futures(capsys):
    spec = importlib.util.spec_from_file_location(
        "scaling_report", ROOT / "scripts/scaling_report.py"
    )
    report = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(report)
    policies = _script().compare_rows(
        {
            "greedy": _test("greedy", [1.0, 2.0]),
            "learned_lookahead": _test("learned_lookahead", [0.9, 1.8]),
            "learned_lookahead_k8_crn": _test("k8", [0.8, 1.6]),
            "route": _test("route", [0.95, 1.9]),
            "planner": _test("planner", [0.8, 1.6]),
        }
    )
    row = {
        "size": "2x3",
        "world": {"p_fail": 0.1},
        "interrupt": True,
        "train_episodes": 10,
        "policies": policies,
        "lookahead_variants": {
            "learned_lookahead_k8_crn": {"samples": 8, "crn": True, "bases": ["learned", "greedy"]}
        },
    }
    report.variants([row])
    lines = capsys.readouterr().out.splitlines()[2:]
    assert [line.split(" | ")[1] for line in lines] == [
        "learned_lookahead",
        "learned_lookahead_k8_crn",
        "route",
    ]
    # Paired gap to greedy with its standard error: differences (-0.2, -0.4) over 1.5.
    assert "| 8 (common) | 1.2000 | -20.0% ± 6.7 | - | +0.0% |" in lines[1]
    assert "| route | (route base alone) | - | 1.4250 |" in lines[2]
