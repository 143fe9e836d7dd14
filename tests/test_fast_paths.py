"""The actor loop's shortcuts give the same floats as the plain computations they replace
(seeded runs must not change when the loop gets faster)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gpp import dynamics
from gpp.costs import discretise
from gpp.problems import make
from gpp.rollout import EpisodeRecord, FinishedEpisodes


def discretise_plain(cost, done, levels, scale, reference=1.0):
    """The absolute/relative levels as first written (masks for non-finite costs always)."""
    top = levels - 1
    open_ = ~done[:, None, :]
    if scale == "relative":
        finite = np.where(open_ & np.isfinite(cost), cost, 0.0)
        reference = finite.max(axis=(1, 2), keepdims=True)
    ref = np.maximum(np.asarray(reference, dtype=np.float64), 1e-12)
    with np.errstate(invalid="ignore", over="ignore"):
        b = np.floor(np.where(np.isfinite(cost), cost, np.inf) / ref * top)
    lv = 1 + np.clip(np.nan_to_num(b, nan=top - 1, posinf=top - 1), 0, top - 1)
    return np.where(open_, lv, 0).astype(np.int64)


@pytest.mark.parametrize("scale", ["absolute", "relative"])
@pytest.mark.parametrize("levels", [1, 2, 5])
@pytest.mark.parametrize("special", [False, True])
def test_discretise_matches_the_plain_formula(scale, levels, special):
    rng = np.random.default_rng(levels)
    cost = rng.random((500, 2, 3)) * 3.0
    if special:  # infeasible pairs, huge costs, an exact bin edge
        cost[rng.random(cost.shape) < 0.1] = np.inf
        cost[rng.random(cost.shape) < 0.05] = 1e300
        cost[0, 0, 0] = 0.75
    done = rng.random((500, 3)) < 0.3
    np.testing.assert_array_equal(
        discretise(cost, done, levels, scale, 3.0), discretise_plain(cost, done, levels, scale, 3.0)
    )


def test_point_distance_is_the_zero_length_segment_distance():
    rng = np.random.default_rng(0)
    p, q = rng.random((300, 2, 2)) * 100, rng.random((300, 3, 2)) * 100
    a, b = dynamics.point_distance(p, q), dynamics.segment_point_distance(p, p, q)
    assert a.tobytes() == b.tobytes()


PROBLEMS = [
    ("vrp", {}),
    ("vrp", {"view": "mdp"}),
    ("vrp", {"cost_scale": "rank"}),
    ("vrp", {"agent": "grid"}),
    ("taxi", {}),
    ("maze", {}),
    ("chain", {}),
]


@pytest.mark.parametrize("name,params", PROBLEMS)
def test_observe_and_greedy_are_row_by_row(name, params):
    """The rollout re-observes only restarted rows and pi3 asks the heuristic only for the
    rows it seeds: both rely on a row's answer not depending on the other rows."""
    p = make(name, **params)
    rng = np.random.default_rng(4)
    state = p.reset(rng, 64)
    for _ in range(3):  # states in mid-episode, not only starts
        p.decide(state, rng.integers(0, p.n_actions, 64), rng, 0.99)
    rows = np.array([0, 5, 6, 40, 63])
    np.testing.assert_array_equal(p.observe(state.take(rows)), p.observe(state)[rows])
    np.testing.assert_array_equal(p.greedy(state.take(rows)), p.greedy(state)[rows])


def test_finished_episodes_iterate_as_records():
    fin = FinishedEpisodes([3, 9], [2.5, 7.0], [1, 4], [0.5, -1.0], [True, False], {"x": [1, 2]})
    assert list(fin) == [
        EpisodeRecord(3, 2.5, 1, 0.5, True, {"x": 1.0}),
        EpisodeRecord(9, 7.0, 4, -1.0, False, {"x": 2.0}),
    ]
    both = FinishedEpisodes.concat([fin, fin])
    assert len(both) == 4 and both[3].episode == 9 and both[1:2][0].ret == -1.0
    assert len(FinishedEpisodes.concat([])) == 0 and not FinishedEpisodes.empty()


@pytest.mark.parametrize("ufunc", [np.minimum, np.maximum, np.logical_or, np.logical_and])
@pytest.mark.parametrize("axis", [1, 2, (1, 2)])
def test_fold_is_the_reduction(ufunc, axis):
    from gpp.rows import fold

    rng = np.random.default_rng(3)
    for shape in [(200, 2, 3), (200, 1, 4), (0, 2, 3)]:
        a = rng.random(shape)
        a[rng.random(shape) < 0.05] = np.nan  # min/max propagate NaN the same way
        a[rng.random(shape) < 0.05] = np.inf
        if ufunc in (np.logical_or, np.logical_and):
            a = a < 0.5
        np.testing.assert_array_equal(fold(ufunc, a, axis), ufunc.reduce(a, axis=axis))


def test_stable_order_and_distinct_check_match_the_sorts():
    from gpp.learning.learners import _distinct_small, stable_order

    rng = np.random.default_rng(4)
    for n, hi in [(1024, 50), (1024, 10**7), (1, 5), (300, 2**40)]:
        key = rng.integers(0, hi, n)
        order, ks = stable_order(key, hi)
        ref = np.argsort(key, kind="stable")
        np.testing.assert_array_equal(order, ref)
        np.testing.assert_array_equal(ks, key[ref])
        assert _distinct_small(key) == (len(np.unique(key)) == n)
        perm = rng.permutation(n) + hi  # distinct, in a narrow range
        assert _distinct_small(perm)


def test_dense_max_and_guarded_unique_add_match_the_plain_ones():
    from collections import Counter

    from gpp.learning.tables import DenseTable
    from learner_service.guards import GuardedTable

    rng = np.random.default_rng(5)
    t = DenseTable(50, 7)
    t.q[:] = rng.standard_normal((50, 7))
    t.q[3, 4] = np.nan
    s = rng.integers(0, 50, 400)
    np.testing.assert_array_equal(t.max(s), t.q[s].max(axis=1))
    a, b = DenseTable(500, 7), DenseTable(500, 7)
    ga, gb = GuardedTable(a, 10.0, Counter()), GuardedTable(b, 10.0, Counter())
    key = rng.permutation(3500)[:200]
    delta = rng.standard_normal(200) * 8
    delta[0] = np.nan
    for _ in range(3):
        ga.add(key // 7, key % 7, delta)
        gb.add_unique(key, delta)
    np.testing.assert_array_equal(a.q, b.q)
    assert ga.counts == gb.counts and ga.counts["q_clipped"] > 0
    np.testing.assert_array_equal(np.sort(ga.touched()), np.sort(gb.touched()))


def test_compiled_smdp_update_is_the_numpy_update():
    """SMDPQ's compiled wave (dense table, dense counts) against its numpy path, on vrp 2x3
    rollout batches and on rows made to hit every branch: keys repeated within a batch,
    terminated rows, a NaN entry, real-valued option durations."""
    from gpp import kernels
    from gpp.config import run_defaults
    from gpp.learning.learners import PolicySnapshot
    from gpp.rollout import Rollout
    from gpp.train import build_learner, build_policy, make_config, make_problem
    from gpp.transitions import Transitions

    kernels.warm_update()
    cfg = make_config(run_defaults("vrp"))
    problem = make_problem(cfg.problem, cfg.overrides)
    S, A = problem.n_states, problem.n_actions
    fused, plain = (build_learner(cfg, problem, S, A) for _ in range(2))
    plain._fused_wave = lambda b, r: None  # the numpy path
    calls, compiled = [], fused._fused_wave
    fused._fused_wave = lambda b, r: calls.append(out := compiled(b, r)) or out
    assert fused.counts is not None and cfg.alpha_d > 0
    q0 = np.random.default_rng(1).standard_normal((S, A))
    ro = Rollout(problem, build_policy(cfg, problem), batch=256, seed=3, t_max=cfg.t_max,
                 gamma=cfg.gamma, snapshot=PolicySnapshot(0, q0, {}))  # fmt: skip
    batches = [ro.step() for _ in range(30)]
    rng = np.random.default_rng(2)
    for n in (1, 2, 700):
        s = rng.integers(0, 40, n)  # 40 states x A actions: most keys repeat
        batches.append(Transitions(
            episode=np.arange(n), step=np.zeros(n, np.int64), s=s,
            a=rng.integers(0, A, n).astype(np.int32), r=rng.standard_normal(n),
            k=rng.random(n) * 5, s2=rng.integers(0, 40, n), terminated=rng.random(n) < 0.3,
            truncated=np.zeros(n, bool), greedy=np.zeros(n, bool),
        ))  # fmt: skip
    for i, b in enumerate(batches):
        if i == 31:
            for L in (fused, plain):
                L.table.q[7, 2] = np.nan  # max and the TD error take NaN as numpy does
        got, want = fused.update(b), plain.update(b)
        np.testing.assert_equal(got, want)  # NaN equals NaN here
        np.testing.assert_array_equal(fused.table.q, plain.table.q)
        np.testing.assert_array_equal(fused.counts, plain.counts)
    assert len(calls) == len(batches) and all(c is not None for c in calls)  # compiled


# Seeded runs, bit for bit: the digest of 60 rollout steps (every transition field and the
# final state) and of a short training run (episode lengths; the table rounded to 8
# decimals, whose last bits depend on the CPU's summation paths, as in
# test_intra_option.py). Recorded on commit 770d6d9 (numpy 2.4.6, before the compiled
# closed-form option): a faster path must not change them. Floats of the rollout are
# hashed exactly: they come from elementwise IEEE operations (+ - * / sqrt, libm pow).
VRP = {"n": 2, "m": 3, "c": 5, "cost_scale": "relative", "r_nloiter": 0.0, "r_ndualalloc": 0.0}
SEEDED = {
    "vrp preset": ("vrp", VRP, "pi3"),
    "vrp stepped": ("vrp", {**VRP, "time": "stepped"}, "pi3"),
    "vrp stepped options": ("vrp", {**VRP, "jump": False}, "pi3"),
    "vrp stepped options, stepped time": ("vrp", {**VRP, "jump": False, "time": "stepped"}, "pi3"),
    "vrp mdp view": ("vrp", {**VRP, "view": "mdp"}, "pi3"),
    "vrp rank": ("vrp", {**VRP, "cost_scale": "rank"}, "pi3"),
    "vrp absolute": ("vrp", {**VRP, "cost_scale": "absolute"}, "pi3"),
    "vrp task costs": ("vrp", {**VRP, "task_costs": True, "c": 3}, "pi3"),
    "vrp depot penalties": (
        "vrp",
        {**VRP, "layout": "depot", "r_nloiter": -1.0, "r_ndualalloc": -1.0},
        "pi3",
    ),
    "vrp m=1": ("vrp", {**VRP, "m": 1}, "pi3"),
    "vrp 3 agents": ("vrp", {**VRP, "n": 3, "m": 2, "c": 3}, "pi3"),
    "vrp grid": ("vrp", {**VRP, "agent": "grid"}, "pi3"),
    "taxi pi3": ("taxi", {}, "pi3"),
    "taxi egreedy": ("taxi", {}, "egreedy"),
    "maze": ("maze", {}, "egreedy"),
    "chain": ("chain", {}, "egreedy"),
}


def seeded_digests(problem: str, overrides: dict, policy: str) -> tuple[str, str]:
    """(rollout digest, training digest) of one seeded configuration."""
    import hashlib

    from gpp.config import make_config
    from gpp.learning.learners import PolicySnapshot
    from gpp.rollout import Rollout
    from gpp.train import build_policy, make_problem, train

    learner = "smdp_q" if problem in ("vrp", "taxi") else "q_lambda"
    cfg = make_config(
        {
            "problem": problem,
            "overrides": overrides,
            "policy": policy,
            "learner": learner,
            "episodes": 300,
            "batch": 32,
            "seed": 7,
            "record_every": 100,
            "eta": 0.5,
            "epsilon_min": 0.2,
            "epsilon_max": 0.9,
        }
    )
    p = make_problem(problem, overrides)
    q = np.random.default_rng(1).standard_normal((p.n_states, p.n_actions))
    ro = Rollout(
        p,
        build_policy(cfg, p),
        batch=64,
        seed=3,
        t_max=cfg.t_max,
        gamma=0.99,
        snapshot=PolicySnapshot(0, q, {}),
    )
    h = hashlib.sha256()
    for _ in range(60):
        tr = ro.step()
        for name in ("episode", "step", "s", "a", "r", "k", "s2", "terminated", "truncated"):
            h.update(np.ascontiguousarray(getattr(tr, name)).tobytes())
        h.update(np.ascontiguousarray(tr.greedy).tobytes())
    for name in sorted(ro.state.arrays):
        h.update(np.ascontiguousarray(ro.state[name]).tobytes())
    res = train(cfg)
    t = hashlib.sha256(np.ascontiguousarray(res.lengths, np.float64).tobytes())
    t.update(np.ascontiguousarray(np.round(np.asarray(res.snapshot.q), 8), np.float64).tobytes())
    return h.hexdigest()[:16], t.hexdigest()[:16]


RECORDED = {
    "vrp preset": ("fa91c6a34eaa5d60", "299997700f8097fc"),
    "vrp stepped": ("54122ea3ffc23240", "6d2c218be4fdea4f"),
    "vrp stepped options": ("61c6b404f936d605", "1332d601e4764311"),
    "vrp stepped options, stepped time": ("b34e368721083ab4", "2725883a503dfaf1"),
    "vrp mdp view": ("9e2985828355caf4", "7eac6d7385f6313b"),
    "vrp rank": ("ea57493d4fc46766", "67a96502e6436a7a"),
    "vrp absolute": ("56ef370c53708c47", "624cca0aaec8ce19"),
    "vrp task costs": ("1d66531eef749d41", "06f08289def31e63"),
    "vrp depot penalties": ("4edca3edc2d203cb", "5b2968652e3ad774"),
    "vrp m=1": ("2a6e20f20d23368b", "0657c80320f6ffc5"),
    "vrp 3 agents": ("3e5ae9d7a2841e5e", "6311a92ea0ff349d"),
    "vrp grid": ("ac12113eba89da50", "c602de6ac8faeb20"),
    "taxi pi3": ("3344150d0ff3adea", "321a9c883d27ed04"),
    "taxi egreedy": ("35633739e85aa1d8", "59a2db3377cd14a0"),
    "maze": ("91aa7ae4757efe9a", "c8112947dd16bdc1"),
    "chain": ("9dff36406bd953a0", "cb9add9c1107c309"),
}


def recorded_path_env() -> dict[str, str]:
    """The environment for numpy's code path of the recording. On a CPU with AVX-512
    numpy dispatches some float64 math to its X86_V4 kernels, which round differently
    from the AVX2 ones in the last bits; the stepped simulators (vrp stepped options,
    grid, taxi) carry that into every state array. The digests were recorded without
    them: with NPY_DISABLE_CPU_FEATURES=X86_V4 an AVX-512 machine reproduces all 16
    (2026-12-24; without it, 4 differ in their rollout half, none in their training half)."""
    env = dict(os.environ)
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as found
    except ImportError:  # a numpy without it: nothing to switch off
        found = {}
    if found.get("X86_V4"):
        env["NPY_DISABLE_CPU_FEATURES"] = "X86_V4"
    return env


def test_seeded_runs_are_bit_for_bit_as_recorded():
    """All 16 configurations, in a process of their own (numpy reads the CPU features it
    may use once, at import)."""
    code = (
        "import json, sys; sys.path.insert(0, sys.argv[1]); "
        "from test_fast_paths import SEEDED, seeded_digests; "
        "print(json.dumps({n: seeded_digests(*SEEDED[n]) for n in sorted(SEEDED)}))"
    )
    here = Path(__file__).resolve().parent
    out = subprocess.run(
        [sys.executable, "-c", code, str(here)],
        env=recorded_path_env(), cwd=here.parent, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    got = {k: tuple(v) for k, v in json.loads(out.stdout.strip().splitlines()[-1]).items()}
    assert got == RECORDED
