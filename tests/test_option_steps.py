"""The compiled step-by-step option loop (gpp.kernels.option_steps) against the numpy loop
it runs instead of (FleetProblem._step_loop, kept for taxi's traffic-bound cabs and nyc
speeds): the same floats from the same start states, actions and generator seed, for
line, grid and uav agents, vrp and taxi, deterministic and noisy (wind, action failure,
wandering tasks), on a generator (the same numbers drawn in the same order) and on keyed
batches (gpp/keyed_noise.py). The seeded digests of tests/test_fast_paths.py, recorded
with the numpy loop, hold for it bit for bit."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gpp.keyed_noise import row_keys, set_keys
from gpp.problems import make

try:
    from numpy._core._multiarray_umath import __cpu_features__ as _FOUND
except ImportError:  # a numpy without it
    _FOUND = {}
# uav agents steer by arctan2, where numpy's AVX-512 (X86_V4) kernel rounds otherwise than
# libm's in the last bit (12.8% of angles here), and their paths amplify that. On such a
# CPU their cases run in a process with X86_V4 off (test_uav_cases_on_numpys_libm_path),
# as tests/test_fast_paths.py runs its digests.
LIBM_PATH = not _FOUND.get("X86_V4")
UAV = pytest.mark.skipif(not LIBM_PATH, reason="numpy's AVX-512 arctan2: run in a subprocess")


def uav(overrides: dict):
    return pytest.param(overrides, marks=UAV)


FIELDS = ("pos", "heading", "task", "done", "dist", "t", "hour", "alloc")
FARES = ("dest", "status", "carrier", "load")


def pair(overrides: dict, name: str = "vrp"):
    """The same problem twice: the compiled loop, and the numpy loop."""
    fast = make(name, **overrides)
    slow = make(name, **overrides)
    slow.compiled = False
    assert not fast.can_jump() and fast.kernel_models()
    return fast, slow


def run_both(overrides: dict, batch: int, decisions: int, seed: int, keyed: bool, name="vrp"):
    """Drive both loops with the same actions from the same start states; return every
    decision's outcome and the final states of each."""
    fast, slow = pair(overrides, name)
    a = fast.reset(np.random.default_rng(seed), batch)
    if keyed:
        set_keys(a, row_keys(seed, rows=batch))
    b = a.copy()
    actions = np.random.default_rng(seed + 1)
    outcomes = []
    for _ in range(decisions):
        # Half the rows act greedily (options that finish tasks), half at random (idle
        # agents, dual allocations, options cut short by the timeout).
        act = np.where(
            actions.random(batch) < 0.5,
            fast.greedy(a),
            actions.integers(0, fast.n_actions, batch),
        )
        budget = np.minimum(actions.integers(1, 40, batch), fast.t_max - a["t"]).clip(0)
        da = fast.decide(a, act, np.random.default_rng(seed + 2), 0.97, budget)
        db = slow.decide(b, act, np.random.default_rng(seed + 2), 0.97, budget)
        outcomes.append((da, db))
    return fast, a, b, outcomes


def assert_same(a, b, outcomes, exact_k: bool):
    for da, db in outcomes:
        np.testing.assert_array_equal(da.terminated, db.terminated)
        np.testing.assert_array_equal(da.truncated, db.truncated)
        if exact_k:
            np.testing.assert_array_equal(da.duration, db.duration)
        else:
            np.testing.assert_allclose(da.duration, db.duration, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(da.reward, db.reward, rtol=1e-12, atol=1e-12)
    for name in FIELDS + tuple(f for f in FARES if f in a.arrays):
        if a[name].dtype.kind in "bi":
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
        else:
            np.testing.assert_allclose(a[name], b[name], rtol=1e-12, atol=1e-9, err_msg=name)


DETERMINISTIC = [
    {"jump": False},
    {"jump": False, "time": "stepped"},
    {"agent": "grid"},
    {"agent": "grid", "time": "stepped"},
    {"jump": False, "r_nloiter": -1.0, "r_ndualalloc": -0.5, "layout": "depot"},
    {"jump": False, "time": "stepped", "r_nloiter": -1.0, "r_ndualalloc": -0.5},
    {"jump": False, "n": 3, "m": 5, "option_timeout": 7},
    uav({"agent": "uav"}),
    uav({"agent": "uav", "time": "stepped", "r_nloiter": -1.0}),
]


@pytest.mark.parametrize("overrides", DETERMINISTIC, ids=str)
def test_deterministic_options_give_the_numpy_loops_floats(overrides):
    fast, a, b, outcomes = run_both({"n": 2, "m": 3, **overrides}, 256, 12, 4, keyed=False)
    stepped = fast.params.time == "stepped"
    assert_same(a, b, outcomes, exact_k=stepped)
    # The comparison covered every way an option ends.
    ks = np.concatenate([da.duration for da, _ in outcomes])
    assert (ks > 1).mean() > 0.2 and fast.done(a).mean() > 0.2


NOISY = [
    {"env": "windy"},
    {"p_fail": 0.2},
    {"task": "wandering"},
    {"env": "windy", "p_fail": 0.1, "task": "wandering"},
    {"env": "windy", "p_fail": 0.1, "task": "wandering", "time": "stepped"},
    {"agent": "grid", "env": "windy", "p_fail": 0.2, "task": "wandering"},
    uav({"agent": "uav", "env": "windy", "p_fail": 0.1}),
    uav({"agent": "uav", "task": "wandering", "time": "stepped"}),
]


@pytest.mark.parametrize("overrides", NOISY, ids=str)
def test_keyed_noisy_options_give_the_numpy_loops_floats(overrides):
    _, a, b, outcomes = run_both({"n": 2, "m": 3, **overrides}, 256, 12, 5, keyed=True)
    assert_same(a, b, outcomes, exact_k=overrides.get("time") == "stepped")
    # The keys' counters advanced alike: later draws stay in step.
    for name in ("noise_step", "noise_sub"):
        np.testing.assert_array_equal(a[name], b[name])


@pytest.mark.parametrize("overrides", NOISY, ids=str)
def test_noisy_options_on_a_generator_give_the_numpy_loops_floats(overrides):
    _, a, b, outcomes = run_both({"n": 2, "m": 3, **overrides}, 256, 12, 6, keyed=False)
    assert_same(a, b, outcomes, exact_k=overrides.get("time") == "stepped")


def test_both_loops_leave_the_generator_in_the_same_state():
    # What the rollout draws next (exploration, resets) depends on it.
    fast, slow = pair({"n": 2, "m": 3, "p_fail": 0.1, "task": "wandering", "env": "windy"})
    start = fast.reset(np.random.default_rng(0), 64)
    ends = []
    for p in (fast, slow):
        state, rng = start.copy(), np.random.default_rng(9)
        p.decide(state, p.greedy(state), rng, 0.99)
        ends.append(rng.bit_generator.state)
    assert ends[0] == ends[1]


TAXI = [
    {"p_fail": 0.0},
    {"p_fail": 0.0, "time": "stepped", "r_nloiter": -0.5, "r_ndualalloc": -0.25},
    {},
    {"time": "stepped"},
    {"agent": "grid", "env": "windy", "task": "wandering"},
    {"n": 3, "m": 4, "capacity": "2,1,1", "weight": "1,2,1,1", "r_ndualalloc": -1.0},
    uav({"variant": "noloiter"}),
    uav({"variant": "noloiter", "time": "stepped", "env": "windy"}),
]


@pytest.mark.parametrize("keyed", [False, True], ids=["generator", "keyed"])
@pytest.mark.parametrize("overrides", TAXI, ids=str)
def test_taxi_options_give_the_numpy_loops_floats(overrides, keyed):
    fast, a, b, outcomes = run_both(overrides, 256, 14, 7, keyed=keyed, name="taxi")
    assert_same(a, b, outcomes, exact_k=fast.params.time == "stepped")
    # Pickups and deliveries happened: the fare rules were compared, not only the moves.
    assert (a["status"] == 1).any() or (a["status"] == 2).mean() > 0.2
    assert (a["status"] == 2).any()


def test_nyc_and_traffic_cabs_stay_on_the_numpy_loop():
    rng = np.random.default_rng(0)
    for kw in ({"cost_model": "nyc"}, {"agent": "taxi"}):
        p = make("taxi", **kw)
        assert not p.compiled_steps(p.reset(rng, 2), rng), kw
    for name, kw in (
        ("vrp", {"env": "windy"}),
        ("vrp", {"agent": "uav"}),
        ("taxi", {}),
        ("taxi", {"agent": "grid"}),
        ("taxi", {"variant": "noloiter"}),
    ):
        p = make(name, **kw)
        assert p.compiled_steps(p.reset(rng, 2), rng), (name, kw)


@pytest.mark.skipif(LIBM_PATH, reason="numpy takes libm's path here: the cases ran above")
def test_uav_cases_on_numpys_libm_path():
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_fast_paths import recorded_path_env

    here = Path(__file__).resolve()
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider", str(here),
         "-k", "(uav or noloiter) and not libm_path"],
        env=recorded_path_env(), cwd=here.parents[1], capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert " passed" in out.stdout and "skipped" not in out.stdout, out.stdout[-2000:]
