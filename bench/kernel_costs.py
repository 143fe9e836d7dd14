"""CPU time of each hot method that gpp/kernels.py compiled, on the vrp preset's batch.

    python bench/kernel_costs.py [--batch 1024] [--root DIR]
    python bench/kernel_costs.py --startup 3 [--cold] [--root DIR]

Times the public method (not the kernel alone), so the same command run against an
export of an earlier commit (``--root DIR``: ``git archive REV | tar -x -C DIR``) gives the
numpy code it replaced, side by side. Mid-episode states (every agent allocated to a
random open task); the best and the median of 5 rounds of CPU time
(``time.process_time``) per call, in microseconds: on the shared machine the best is
the least disturbed figure, the median the typical one.

``--startup N`` runs N fresh processes that build the vrp preset's rollout and take one
step, and prints each one's CPU time (all of it, from interpreter start) and wall time:
the start-up cost of the kernels, with numba's cache, or with ``--cold`` after deleting
the cache files under ROOT/gpp first (a first start on a machine).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if "--root" in sys.argv:
    ROOT = Path(sys.argv[sys.argv.index("--root") + 1]).resolve()
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from gpp.config import run_defaults  # noqa: E402
from gpp.problems import make  # noqa: E402


def per_call(fn, calls: int) -> tuple[float, float]:
    fn()  # the first call compiles or loads the machine code
    rounds = []
    for _ in range(5):
        t0 = time.process_time()
        for _ in range(calls):
            fn()
        rounds.append((time.process_time() - t0) / calls * 1e6)
    return min(rounds), sorted(rounds)[2]


def first_step() -> None:
    """Build the vrp preset's rollout, take one step, print this process's CPU time."""
    from gpp.config import make_config
    from gpp.rollout import Rollout
    from gpp.train import build_policy, make_problem

    cfg = make_config(run_defaults("vrp"))
    problem = make_problem(cfg.problem, cfg.overrides)
    Rollout(problem, build_policy(cfg, problem), batch=cfg.batch, t_max=cfg.t_max).step()
    print(time.process_time())


def startup(runs: int, cold: bool) -> None:
    import subprocess

    for _ in range(runs):
        if cold:
            for f in [*ROOT.glob("gpp/**/*.nbi"), *ROOT.glob("gpp/**/*.nbc")]:
                f.unlink()
        cmd = [sys.executable, __file__, "--first-step", "--root", str(ROOT)]
        t0 = time.perf_counter()
        cpu = float(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
        wall = time.perf_counter() - t0
        print(f"{ROOT.name}{' (no cache)' if cold else ''}: CPU {cpu:.2f} s, wall {wall:.2f} s")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--startup", type=int, default=0, metavar="N")
    ap.add_argument("--cold", action="store_true", help="with --startup: no numba cache")
    ap.add_argument("--first-step", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--calls", type=int, default=300)
    ap.add_argument("--root", default=None, help="time the code of this checkout")
    args = ap.parse_args()
    if args.first_step:
        first_step()
        return 0
    if args.startup:
        startup(args.startup, args.cold)
        return 0
    p = make("vrp", **run_defaults("vrp")["overrides"])
    rng = np.random.default_rng(0)
    B = args.batch
    state = p.reset(rng, B)
    state["alloc"] = rng.integers(1, p.n_tasks + 1, (B, p.n_agents))
    limit = np.full(B, 100.0)
    action = rng.integers(0, p.n_actions, B)
    ended = rng.random(B) < 0.25
    cases = {
        "Vrp.jump_option (closed-form option)": lambda: p.jump_option(state.copy(), limit, 0.99),
        "FleetProblem.decide (whole option)": lambda: p.decide(state.copy(), action, rng, 0.99),
        "FleetProblem.greedy_allocation": lambda: p.greedy_allocation(state),
        "FleetProblem.observe (J)": lambda: p.observe(state),
        "FleetProblem.cost_matrix": lambda: p.cost_matrix(state),
        "FleetProblem._release": lambda: p._release(state.copy()),
        "Vrp.reset (fresh starts)": lambda: p.reset(rng, B),
        "Problem.reset_where (25% of rows)": lambda: p.reset_where(state.copy(), ended, rng),
        "Batch.copy (included above where copied)": lambda: state.copy(),
    }
    print(f"{ROOT.name}: vrp preset, B = {B}, us per call (best / median of 5 rounds)")
    for name, fn in cases.items():
        best, med = per_call(fn, args.calls)
        print(f"| {name} | {best:,.1f} | {med:,.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
