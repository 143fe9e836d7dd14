"""How many of a vrp-agent table's unstored-state decisions had a choice to make.

    PYTHONPATH=. python scripts/unlearned.py CKPT [n=3 m=3 interrupt=true features=order]

The policy test's "unlearned" share counts every decision in a state the table never
stored, including those where only one slot is valid (the last open task, say), which need
no row. This runs the table on the policy test's 500 start states (seed 12345) and prints
both counts.
"""

import sys

import numpy as np

from gpp import evaluation as ev
from gpp.problems import make
from gpp.train import load_checkpoint


class CountingTable(ev.table_policy):
    """table_policy that also counts unstored states with two or more valid slots."""

    def __init__(self, q):
        super().__init__(q)
        self.with_choice = 0

    def __call__(self, problem, state, s):
        rows = np.asarray(self.q[s])
        unknown = ~(rows != 0).any(axis=1) & ~problem.done(state)
        choice = problem.valid_actions(s).sum(axis=1) > 1
        self.with_choice += int((unknown & choice).sum())
        return super().__call__(problem, state, s)


params = {"n": 3, "m": 3, "interrupt": True, "features": "order"}
params.update(a.split("=", 1) for a in sys.argv[2:])
p = make("vrp-agent", **params)
pol = CountingTable(load_checkpoint(sys.argv[1]).snapshot.q)
res = ev.run_policy(p, pol, ev.start_states(p, 500, 12345), name="learned", seed=12345)
print(
    f"decisions {pol.decisions}, in unstored states {pol.fallbacks} "
    f"({pol.fallbacks / pol.decisions:.1%}), of which with a choice {pol.with_choice} "
    f"({pol.with_choice / pol.decisions:.1%} of all); mean length {res.length.mean():.4f}"
)
