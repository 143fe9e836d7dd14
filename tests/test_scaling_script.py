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
    assert rows["exact"]["vs_exact"] == 0.0
    # standard error of the paired gap: differences (0, 2) against the planner's mean 0.75
    assert learned["vs_planner_se"] == pytest.approx(np.std([0.0, 2.0], ddof=1) / np.sqrt(2) / 0.75)
    assert planner["vs_planner_se"] == 0.0
