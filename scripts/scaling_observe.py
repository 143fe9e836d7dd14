"""Time building the agent view's observation (the canonical state a table is indexed by),
which the policy test does outside the timed policy call: ms per decision, batched.

    PYTHONPATH=. python scripts/scaling_observe.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gpp import evaluation as ev  # noqa: E402
from gpp.problems import make  # noqa: E402


def main() -> int:
    batch, reps = 500, 20
    for n, m in ((2, 3), (3, 5), (4, 6), (10, 30)):
        p = make("vrp-agent", n=n, m=m, interrupt=True)
        st = ev.start_states(p, batch, 12345)
        p.observe(st)
        t = time.perf_counter()
        for _ in range(reps):
            p.observe(st)
        per = 1000 * (time.perf_counter() - t) / reps / batch
        print(f"{n}x{m}: {per:.4f} ms per decision (first decision of {batch} test episodes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
