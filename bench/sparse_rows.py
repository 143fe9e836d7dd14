"""Row reads and bulk loads of a 10M-entry sparse table (the large-table benchmark's size).

    python bench/sparse_rows.py [--root DIR] [--rounds 30]

A ``SparseTable`` of 9,765,625 states x 25 actions (vrp 2x4's) loaded with 10M random
entries (``load_items``, first touch of its memory included), then the median over
``--rounds`` of ``max`` (a bootstrap: every action of 1,024 random states) and ``get``
(1,024 single entries). ``--root DIR`` measures another checkout's code (``git archive
REV | tar -x -C DIR``); run the two alternately for a before/after.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[1])
ap.add_argument("--rounds", type=int, default=30)
args = ap.parse_args()
sys.path.insert(0, str(args.root.resolve()))

import numpy as np  # noqa: E402

from gpp import kernels  # noqa: E402
from gpp.learning.sparse import SparseTable  # noqa: E402

kernels.warm()
rng = np.random.default_rng(0)
S, A = 9_765_625, 25
table = SparseTable(S, A)
keys = np.unique(rng.integers(0, S * A, 10_500_000))[:10_000_000]
rng.shuffle(keys)
t0 = time.perf_counter()
table.load_items(keys, rng.random(keys.size))
load_s = time.perf_counter() - t0
rows, gets = [], []
for _ in range(args.rounds):
    s, a = rng.integers(0, S, 1024), rng.integers(0, A, 1024)
    t0 = time.perf_counter()
    table.max(s)
    rows.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    table.get(s, a)
    gets.append(time.perf_counter() - t0)
print(
    f"{args.root}: load_items of 10M {load_s:.2f} s, max over 1,024 rows "
    f"{np.median(rows) * 1e6:,.0f} us, get of 1,024 entries {np.median(gets) * 1e6:,.0f} us"
)
