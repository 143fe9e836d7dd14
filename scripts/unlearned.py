"""How many of a vrp-agent table's unstored-state decisions had a choice to make.

    PYTHONPATH=. python scripts/unlearned.py CKPT [n=3 m=3 interrupt=true features=order]

The policy test's "unlearned" share counts every decision in a state the table never
stored, including those where only one slot is valid (the last open task, say), which need
no row. This runs the table on the policy test's 500 start states (seed 12345) and prints
both counts (``table_policy.fallbacks`` and ``fallbacks_with_choice``).
"""

import sys

from gpp import evaluation as ev
from gpp.problems import make
from gpp.train import load_checkpoint

params = {"n": 3, "m": 3, "interrupt": True, "features": "order"}
params.update(a.split("=", 1) for a in sys.argv[2:])
p = make("vrp-agent", **params)
pol = ev.table_policy(load_checkpoint(sys.argv[1]).snapshot.q)
res = ev.run_policy(p, pol, ev.start_states(p, 500, 12345), name="learned", seed=12345)
print(
    f"decisions {pol.decisions}, in unstored states {pol.fallbacks} "
    f"({pol.fallbacks / pol.decisions:.1%}), of which with a choice "
    f"{pol.fallbacks_with_choice} ({pol.fallbacks_with_choice / pol.decisions:.1%} of all); "
    f"mean length {res.length.mean():.4f}"
)
