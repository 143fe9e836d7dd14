"""Does intra-option learning speed up SMDP-Q on the vrp's joint view? Learning curves
with TrainConfig.intra_option off and on, same seeds.

Trains the vrp preset's learner (SMDP-Q seeded by pi_3 from greedy, relative cost bins,
time-only reward, continuous time) at one size, and every --every episodes runs the
policy test of the table learned so far (greedy on Q, greedy where a state was never
updated) on --test-episodes start states from the test seed, against greedy on the same
states. Appends one JSON row per run (size, flag, seed) to --out with the curve, the
first recorded episode count at which the learned policy is at least as short as greedy
("parity"), the final gap and the load average.

    python scripts/intra_option_compare.py --n 2 --m 3 --c 5 --episodes 100000 [--on|--off]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import gpp.train as gtrain  # noqa: E402
from gpp import evaluation as ev  # noqa: E402
from gpp.config import PRESETS, make_config  # noqa: E402
from gpp.problems import make  # noqa: E402


def one_run(args, intra: bool, seed: int) -> dict:
    overrides = {**PRESETS["vrp"].problem, "n": args.n, "m": args.m, "c": args.c}
    cfg = make_config(
        {
            **PRESETS["vrp"].train,
            "problem": "vrp",
            "overrides": overrides,
            "episodes": args.episodes,
            "batch": args.batch,
            "record_every": args.every,
            "seed": seed,
            "table": "sparse",
            "intra_option": intra,
        }
    )
    problem = make("vrp", **overrides)
    start = ev.start_states(problem, args.test_episodes, args.test_seed)
    greedy = ev.run_policy(problem, ev.greedy_policy, start, seed=args.test_seed)
    held = {}
    real_build = gtrain.build_learner

    def build(*a, **kw):  # keep a handle on the learner to test its table mid-run
        held["learner"] = real_build(*a, **kw)
        return held["learner"]

    curve = []
    t0 = time.perf_counter()

    def progress(record):
        q = held["learner"].table.view()
        t = ev.run_policy(problem, ev.table_policy(q), start, seed=args.test_seed)
        ok = t.completed & greedy.completed
        gap = float(t.length[ok].mean() / greedy.length[ok].mean() - 1) if ok.any() else None
        curve.append(
            {
                "episode": int(record["charts/episode"]),
                "vs_greedy": gap,
                "timeouts": t.timeouts,
                "wall_s": time.perf_counter() - t0,
            }
        )
        print(
            f"  intra={intra} seed={seed} ep {curve[-1]['episode']}: {gap:+.2%} "
            f"({t.timeouts} timeouts)",
            flush=True,
        )

    gtrain.build_learner = build
    try:
        res = gtrain.train(cfg, progress=progress)
    finally:
        gtrain.build_learner = real_build
    parity = next(
        (
            c["episode"]
            for c in curve
            if c["vs_greedy"] is not None and c["vs_greedy"] <= 0 and c["timeouts"] == 0
        ),
        None,
    )
    return {
        "size": f"{args.n}x{args.m}",
        "c": args.c,
        "intra_option": intra,
        "seed": seed,
        "episodes": args.episodes,
        "batch": args.batch,
        "train_s": res.wall_time,
        "intra_option_updates": res.extra.get("intra_option_updates", 0.0),
        "updates_per_second": res.updates_per_second,
        "greedy_length": float(greedy.length.mean()),
        "curve": curve,
        "parity_episode": parity,
        "final_vs_greedy": curve[-1]["vs_greedy"] if curve else None,
        "test_episodes": args.test_episodes,
        "test_seed": args.test_seed,
        "load1": os.getloadavg()[0],
        "measured_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
        "command": "python scripts/intra_option_compare.py " + " ".join(sys.argv[1:]),
    }


def overlap(args) -> int:
    """Where the extra updates land: follow the pi_3-seeding greedy policy for --episodes
    episodes on the wrapped problem and count how many intra-option rows update a state
    that is also a decision state (one in which some option is chosen)."""
    from gpp.learning.intra_option import IntraOption

    overrides = {**PRESETS["vrp"].problem, "n": args.n, "m": args.m, "c": args.c}
    problem = IntraOption(make("vrp", **overrides))
    rng = np.random.default_rng([args.test_seed, 3])
    state = problem.reset(rng, args.episodes)
    decision, extra = [], []
    while not problem.done(state).all():
        s = problem.observe(state)
        live = ~problem.done(state)
        decision.append(s[live])
        problem.decide(state, problem.greedy(state), rng, PRESETS["vrp"].train["gamma"])
        got = problem.pop()
        if got is not None:
            extra.append(got.s)
    d, e = np.concatenate(decision), np.concatenate(extra)
    seen = np.isin(e, d)
    row = {
        "size": f"{args.n}x{args.m}",
        "c": args.c,
        "episodes": args.episodes,
        "decisions": int(d.size),
        "decision_states": int(np.unique(d).size),
        "intra_rows": int(e.size),
        "intra_states": int(np.unique(e).size),
        "intra_rows_on_decision_states": float(seen.mean()),
        "intra_states_that_are_decision_states": float(np.isin(np.unique(e), d).mean()),
        "load1": os.getloadavg()[0],
        "command": "python scripts/intra_option_compare.py " + " ".join(sys.argv[1:]),
    }
    print(json.dumps(row))
    with open(Path(args.out).with_name("overlap.jsonl"), "a") as f:
        f.write(json.dumps(row) + "\n")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2)
    ap.add_argument("--m", type=int, default=3)
    ap.add_argument("--c", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=100_000)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--every", type=int, default=5000, help="episodes between policy tests")
    ap.add_argument("--seeds", default="0", help="comma-separated training seeds")
    ap.add_argument("--test-episodes", type=int, default=500)
    ap.add_argument("--test-seed", type=int, default=12345)
    ap.add_argument("--only", choices=("on", "off"), default=None)
    ap.add_argument("--overlap", action="store_true", help="count where extra updates land")
    ap.add_argument("--out", default=str(ROOT / "docs/results/intra_option/results.jsonl"))
    args = ap.parse_args()
    if args.overlap:
        return overlap(args)
    flags = {"on": [True], "off": [False], None: [False, True]}[args.only]
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    for seed in (int(s) for s in args.seeds.split(",")):
        for intra in flags:
            row = one_run(args, intra, seed)
            with open(path, "a") as f:
                f.write(json.dumps(row) + "\n")
            print(
                f"intra={intra} seed={seed}: parity at {row['parity_episode']}, final "
                f"{row['final_vs_greedy']:+.2%}, {row['train_s']:.0f} s",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
