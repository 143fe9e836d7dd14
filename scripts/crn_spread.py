"""How much common random numbers narrow the lookahead's slot comparison, and at what cost.

For each dynamic 2x3 variant (interruptible agent view, 200 start states of test seed
12345): the lookahead over greedy scores every slot on one future, for 12 seeds, once with
independent futures and once with common seeds across the slots of a row; printed is the
spread (standard deviation over the 12 seeds) of slot 1's completion minus slot 0's, in
steps, averaged over rows, and the wall time of the 12 scorings.

    PYTHONPATH=. python scripts/crn_spread.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gpp import evaluation as ev  # noqa: E402
from gpp.learning.lookahead import LookaheadPolicy  # noqa: E402
from gpp.problems import make  # noqa: E402


def main() -> int:
    for world in (dict(p_fail=0.1), dict(env="windy"), dict(task="wandering")):
        p = make("vrp-agent", n=2, m=3, interrupt=True, **world)
        start = ev.start_states(p, 200, 12345)
        s = p.observe(start)
        out = {}
        for crn in (False, True):
            t = time.perf_counter()
            diffs = []
            for seed in range(12):
                look = LookaheadPolicy([ev.greedy_policy], seed=seed, samples=1, crn=crn)
                sc = look.scores(p, start, s)
                diffs.append(sc[:, 1] - sc[:, 0])
            d = np.array(diffs)
            ok = np.isfinite(d).all(axis=0)
            out[crn] = (d[:, ok].std(axis=0, ddof=1).mean(), time.perf_counter() - t, ok.sum())
        print(
            f"{world}: rows {out[False][2]}, spread independent {out[False][0]:.3f} steps "
            f"({out[False][1]:.1f} s), common {out[True][0]:.3f} steps ({out[True][1]:.1f} s)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
