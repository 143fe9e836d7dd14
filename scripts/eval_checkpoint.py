"""The table of a vrp-agent 10x30 checkpoint alone against greedy, with the paired error.

    FEATURES=coarse PYTHONPATH=. python scripts/eval_checkpoint.py CKPT...

FEATURES names the view the table was trained on (the preset's since 2026-12-24: order;
default coarse, the view of the rows measured before); INTERRUPT=true for a table trained
with interruption. Dense and sparse checkpoints both load.

For each checkpoint, on the first 100 and on 500 test episodes (seed 12345, the start states
of the policy test): mean lengths, the gap, one standard error of the paired gap, the
episodes the table makes longer or shorter than greedy, and the share of decisions with no
learned preference. `gpp up` prints the 100-episode row without the error.
"""

import os
import sys

import numpy as np

from gpp import evaluation as ev
from gpp.learning.sparse import SparseQ
from gpp.problems import make
from gpp.train import load_checkpoint

p = make(
    "vrp-agent",
    n=10,
    m=30,
    features=os.environ.get("FEATURES", "coarse"),
    interrupt=os.environ.get("INTERRUPT", "false") == "true",
)
for path in sys.argv[1:]:
    q = load_checkpoint(path).snapshot.q
    if isinstance(q, SparseQ):
        keys, vals = q.items()
        stored = len(np.unique(keys[vals != 0] // q.shape[1]))
    else:
        q = np.asarray(q)
        stored = int((q != 0).any(axis=1).sum())
    for n in (100, 500):
        start = ev.start_states(p, n, 12345)
        g = ev.run_policy(p, ev.greedy_policy, start, name="greedy", seed=12345)
        pol = ev.table_policy(q)
        t = ev.run_policy(p, pol, start, name="learned", seed=12345)
        d = t.length - g.length
        gap = t.length.mean() / g.length.mean() - 1
        se = d.std(ddof=1) / np.sqrt(n) / g.length.mean()
        print(
            f"{path} {n} learned {t.length.mean():.4f} greedy {g.length.mean():.4f} "
            f"gap {gap:+.2%} se {se:.2%} worse-episodes {(d > 1e-9).sum()} "
            f"better {(d < -1e-9).sum()} unlearned {pol.fallbacks / pol.decisions:.1%} "
            f"nonzero-states {stored}"
        )
