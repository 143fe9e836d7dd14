"""The taxi preset's table alone against greedy, for one change of the preset at a time.

Trains the `taxi` preset in-process (``gpp.train.train``, what `gpp train taxi` runs) with
the given episodes, seed and problem parameters, then runs the table alone and greedy on
the same test episodes and prints one JSON line: the gaps of mean length and distance to
greedy with one standard error of the paired difference (docs/results/taxi.md, last
section). No lookahead row: that is what `gpp train taxi` prints.

    PYTHONPATH=. python scripts/taxi_preset_sweep.py --episodes 1000 --seed 1
    PYTHONPATH=. python scripts/taxi_preset_sweep.py cost_scale=relative c=4
    PYTHONPATH=. python scripts/taxi_preset_sweep.py --set alpha_d=0.5
    PYTHONPATH=. python scripts/taxi_preset_sweep.py --objective sum
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gpp import evaluation as ev  # noqa: E402
from gpp.config import TEST_SEED, make_config, run_defaults  # noqa: E402
from gpp.learning.observed_lookahead import OBJECTIVES  # noqa: E402
from gpp.params import parse_assignments  # noqa: E402
from gpp.train import make_problem, train  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("overrides", nargs="*", metavar="name=value", help="taxi parameters")
    ap.add_argument("--episodes", type=int, default=None, help="default: the preset's")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--test-episodes", type=int, default=500)
    ap.add_argument("--test-seed", type=int, default=TEST_SEED)
    ap.add_argument(
        "--set", action="append", default=[], metavar="field=value", help="a learning field"
    )
    ap.add_argument(
        "--objective",
        choices=OBJECTIVES,
        default=None,
        help="what the actors' lookahead scores (lookahead_objective; default: the preset's)",
    )
    args = ap.parse_args(argv)
    base = run_defaults("taxi")
    base["seed"] = args.seed
    if args.episodes is not None:
        base["episodes"] = args.episodes
    base["overrides"].update(parse_assignments(args.overrides))
    base.update(parse_assignments(args.set))
    if args.objective is not None:
        base["lookahead_objective"] = args.objective
    config = make_config(base)
    problem = make_problem(config.problem, config.overrides)
    t0 = time.perf_counter()
    result = train(config, problem=problem)
    train_s = time.perf_counter() - t0
    start = ev.start_states(problem, args.test_episodes, args.test_seed)
    table = ev.table_policy(result.snapshot.q)
    learned = ev.run_policy(problem, table, start, name="learned", seed=args.test_seed)
    # On the problem itself: on the preset's wrapper action 0 is its reference, not greedy.
    plain = getattr(problem, "base", problem)
    greedy = ev.run_policy(plain, ev.greedy_policy, start, name="greedy", seed=args.test_seed)
    both = learned.completed & greedy.completed
    length, length_se = ev.paired_gap(learned, greedy)
    dist, dist_se = ev.paired_gap(learned, greedy, "distance")
    row = {
        "overrides": dict(config.overrides),
        "set": parse_assignments(args.set),
        "objective": config.lookahead_objective,
        "episodes": config.episodes,
        "seed": args.seed,
        "train_s": round(train_s, 1),
        "test_episodes": int(both.sum()),
        "length_vs_greedy": round(length, 4),
        "length_se": round(length_se, 4),
        "distance_vs_greedy": round(dist, 4),
        "distance_se": round(dist_se, 4),
        "unlearned": round(table.fallbacks / max(table.decisions, 1), 4),
    }
    print(json.dumps(row))
    return 0


if __name__ == "__main__":
    sys.exit(main())
