"""A uav (constant speed, bounded turn rate) reaches every point target it is sent to.

On main at 493bb4e the turning-circle test used the continuous circle with a 10% margin
while the vehicle flew the discrete one: 2-3% of approaches settled into an orbit about
their target 500-650 m out and never arrived. In taxi noloiter without action failures
129 of 300 greedy episodes timed out; with p_fail = 0.05 only the random headings of
failures broke the orbits.
"""

from __future__ import annotations

import numpy as np
import pytest

from gpp import dynamics
from gpp import evaluation as ev
from gpp.problems import make


def _segment_gap(a, b, t):
    """Distance from t to the segment a-b, per row: (B, 2) arrays."""
    ab = b - a
    u = np.clip(((t - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-300), 0.0, 1.0)
    return np.hypot(*(a + u[:, None] * ab - t).T)


# (speed, turn rate, dt): taxi noloiter's defaults, vrp's uav defaults, finer steps.
@pytest.mark.parametrize(
    "speed, turn_rate, dt",
    [(15.0, 0.05, 10.0), (30.0, 0.2, 10.0), (15.0, 0.05, 1.0), (30.0, 0.2, 1.0)],
)
def test_every_approach_arrives(speed, turn_rate, dt):
    rng = np.random.default_rng(0)
    B, radius = 3000, 100.0
    pos = rng.random((B, 1, 2)) * 5000
    target = rng.random((B, 1, 2)) * 5000
    heading = rng.random((B, 1)) * (2 * np.pi)
    has = np.ones((B, 1), bool)
    reached = np.zeros(B, bool)
    # Far more than the slowest approach needs: the world's diagonal plus a full circle
    # at each end, at the cruise speed.
    steps = int((5000 * np.sqrt(2) + 4 * np.pi * speed / turn_rate) / (speed * dt)) + 2
    for _ in range(steps):
        p0 = pos
        pos, heading = dynamics.move_agents(
            "uav", pos, heading, target, has, speed, speed, dt, 0.0, turn_rate, rng
        )
        reached |= _segment_gap(p0[:, 0], pos[:, 0], target[:, 0]) <= radius
    assert reached.all(), f"{(~reached).sum()} of {B} approaches never arrived"


def test_noloiter_without_failures_never_times_out():
    """The compiled option loop (continuous time) follows the same steering law."""
    problem = make("taxi", variant="noloiter", p_fail=0.0)
    start = ev.start_states(problem, 100, 777)
    result = ev.run_policy(problem, ev.greedy_policy, start, name="greedy", seed=777)
    assert result.timeouts == 0
    assert result.completed.all()
