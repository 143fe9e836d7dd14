"""`gpp learner` whose value table starts with N stored entries (a benchmark helper).

    python bench/prefilled_learner.py --prefill N [--prefill-seed S] learner ARGS...

Snapshot cost grows with the table, not with the problem's simulator: to measure
publish-to-adoption latency on a table of N stored entries without training for hours,
the learner's table is filled with N random entries (distinct flat keys s * A + a spread
over the table, values in [-1, 0)) before the service starts; everything else is the real
`gpp learner`. Use with ``--table sparse`` for tables too large to make dense.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def prefill(table, n: int, seed: int) -> None:
    size = table.n_states * table.n_actions
    rng = np.random.default_rng(seed)
    n = min(int(n), size)
    # One key per stride of the key space, at a random place in it: distinct and sorted
    # in O(n) (np.unique of 10M random keys took a minute on the loaded machine).
    step = size // n
    keys = np.arange(n, dtype=np.int64) * step + rng.integers(0, step, n)
    values = -rng.random(len(keys))
    if hasattr(table, "load_items"):
        table.load_items(keys, values)
    else:
        q = table.snapshot()
        q.reshape(-1)[keys] = values
        table.load(q)


def main() -> int:
    argv = sys.argv[1:]
    n, seed = 0, 0
    while argv and argv[0].startswith("--prefill"):
        flag, value = argv[0], argv[1]
        argv = argv[2:]
        if flag == "--prefill":
            n = int(float(value))
        else:
            seed = int(value)
    import gpp.train

    build = gpp.train.build_learner  # cmd_learner imports it from gpp.train when it runs

    def build_prefilled(*args, **kwargs):
        learner = build(*args, **kwargs)
        prefill(learner.table, n, seed)
        print(f"bench: learner table prefilled with {n:,} entries", flush=True)
        return learner

    gpp.train.build_learner = build_prefilled
    from cli.main import main as gpp_main

    return gpp_main(argv)


if __name__ == "__main__":
    sys.exit(main())
