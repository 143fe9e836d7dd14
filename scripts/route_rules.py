"""Compare the insertion rules of the route base (gpp/learning/route_base.py) on one vrp
size, interruptible agent view, without training: greedy_interrupt, the route base alone
under each rule, and the lookahead over greedy, over each rule and over all three.

    PYTHONPATH=. python scripts/route_rules.py 4 6 100     # n, m, test episodes (seed 12345)
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gpp import evaluation as ev  # noqa: E402
from gpp.learning.lookahead import LookaheadPolicy  # noqa: E402
from gpp.learning.route_base import RouteBase  # noqa: E402
from gpp.problems import make  # noqa: E402


def main() -> int:
    n, m, episodes = (int(a) for a in sys.argv[1:4])
    p = make("vrp-agent", n=n, m=m, interrupt=True)
    start = ev.start_states(p, episodes, 12345)

    def run(name, policy):
        t = time.perf_counter()
        r = ev.run_policy(p, policy, start, seed=12345)
        wall = time.perf_counter() - t
        print(f"{name:24s} {r.length.mean():.4f} timeouts {r.timeouts} {wall:.1f}s", flush=True)

    run("greedy_interrupt", ev.greedy_policy)
    for rule in ("cheapest", "regret"):
        base = RouteBase(rule)
        run("route_" + rule, base)
        print("  share of decisions whose route head is no candidate", base.missed / base.calls)
    run("greedy_rollout", LookaheadPolicy([ev.greedy_policy]))
    run("route_rollout_cheapest", LookaheadPolicy([RouteBase("cheapest")]))
    run("route_rollout_regret", LookaheadPolicy([RouteBase("regret")]))
    run(
        "route+greedy_rollout",
        LookaheadPolicy([RouteBase("cheapest"), RouteBase("regret"), ev.greedy_policy]),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
