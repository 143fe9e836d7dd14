"""The table of a vrp-agent checkpoint alone against greedy, with the paired error.

    FEATURES=coarse PYTHONPATH=. python scripts/eval_checkpoint.py CKPT...

N and M give the size (default 10 and 30). FEATURES names the view the table was trained
on (the preset's since 2026-12-24: order; default coarse, the view of the rows measured
before); INTERRUPT=true for a table trained with interruption, where "greedy" is the
interruptible view's slot 0, greedy_interrupt. Dense and sparse checkpoints both load.

For each checkpoint, on the first 100 and on 500 test episodes (SEEDS, default 12345: the
start states of the policy test; 999 is a held-out second set): mean lengths, the gap, one
standard error of the paired gap, the episodes the table makes longer or shorter than
greedy, and the share of decisions with no learned preference. `gpp up` prints the
100-episode row without the error. A second row per set ("factored") is the additive model
fitted to the table (gpp.learning.factored), the policy test's learned_factored.

PLANNER="T:E" also runs the OR-Tools planner (gpp.baselines.planner, T seconds per plan,
guided local search) on the first E episodes of the 500 and prints the paired gap to it of
the table, the factored fit, greedy and the lookahead over {table, greedy} (the policy
test's learned_lookahead; needs the ortools extra).

GATES="N:EPS,..." adds, per gate, the table trusted only where its chosen slot was
updated at least N times with a mean advantage above EPS, and greedy's choice elsewhere
(the visit counts are the checkpoint's; the preset's sample-mean step keeps them). It asks
whether the table's losses come from states seen too rarely to be trusted.
"""

import os
import sys

import numpy as np

from gpp import evaluation as ev
from gpp.learning.factored import FactoredQ
from gpp.learning.sparse import SparseQ, SparseTable
from gpp.problems import make
from gpp.train import load_checkpoint

p = make(
    "vrp-agent",
    n=int(os.environ.get("N", "10")),
    m=int(os.environ.get("M", "30")),
    features=os.environ.get("FEATURES", "coarse"),
    interrupt=os.environ.get("INTERRUPT", "false") == "true",
)
SEEDS = os.environ.get("SEEDS", "12345").split(",")
PLANNER = os.environ.get("PLANNER", "")
GATES = [
    (int(g.split(":")[0]), float(g.split(":")[1]))
    for g in os.environ.get("GATES", "").split(",")
    if g
]


class gated:  # noqa: N801 - a policy, like ev.table_policy
    """The table's choice where its slot has >= n_min updates and advantage > eps."""

    def __init__(self, q, counts, n_min: int, eps: float):
        self.q, self.counts, self.n_min, self.eps = q, counts, n_min, eps
        self.decisions = self.deviations = 0

    def __call__(self, problem, state, s):
        rows = np.where(problem.valid_actions(s), np.asarray(self.q[s]), -np.inf)
        a = rows.argmax(axis=1)
        if isinstance(self.counts, SparseTable):
            n = self.counts.get(s, a)
        else:
            n = np.asarray(self.counts)[s, a]
        trust = (n >= self.n_min) & (rows[np.arange(len(a)), a] > self.eps)
        greedy = problem.greedy(state)
        live = ~problem.done(state)
        self.decisions += int(live.sum())
        self.deviations += int((trust & live & (a != greedy)).sum())
        return np.where(trust, a, greedy)


def row(name, t, g, n, extra=""):
    d = t.length - g.length
    gap, se = ev.paired_gap(t, g)
    return (
        f"{name} {n} learned {t.length.mean():.4f} greedy {g.length.mean():.4f} "
        f"gap {gap:+.2%} se {se:.2%} worse-episodes {(d > 1e-9).sum()} "
        f"better {(d < -1e-9).sum()} {extra}"
    )


for path in sys.argv[1:]:
    result = load_checkpoint(path)
    q = result.snapshot.q
    if isinstance(q, SparseQ):
        keys, vals = q.items()
        stored = len(np.unique(keys[vals != 0] // q.shape[1]))
    else:
        q = np.asarray(q)
        stored = int((q != 0).any(axis=1).sum())
    fitted = FactoredQ.fit(p, q, result.learner.counts)
    for seed, n in [(int(x), n) for x in SEEDS for n in (100, 500)]:
        start = ev.start_states(p, n, seed)
        g = ev.run_policy(p, ev.greedy_policy, start, name="greedy", seed=seed)
        pol = ev.table_policy(q)
        t = ev.run_policy(p, pol, start, name="learned", seed=seed)
        extra = f"unlearned {pol.fallbacks / pol.decisions:.1%} nonzero-states {stored}"
        print(row(f"{path} seed {seed}", t, g, n, extra))
        t = ev.run_policy(p, ev.table_policy(fitted), start, name="factored", seed=seed)
        extra = f"fitted to {fitted.entries} entries, {fitted.n_params} numbers"
        print(row(f"{path} seed {seed} factored", t, g, n, extra))
        if PLANNER and n == 500:
            from gpp.baselines.planner import PlannerSpec

            limit, first = PLANNER.split(":")
            spec = PlannerSpec(time=float(limit), episodes=int(first))
            pl = ev.planner_test(p.base, start, spec, seed=seed)
            from gpp.learning.lookahead import LookaheadPolicy

            table_only = ev.run_policy(p, ev.table_policy(q), start, name="learned", seed=seed)
            look = LookaheadPolicy([ev.table_policy(q), ev.greedy_policy])
            looked = ev.run_policy(p, look, start, name="lookahead", seed=seed)
            rows = [("table", table_only), ("factored", t), ("greedy", g), ("lookahead", looked)]
            for name, test in rows:
                gap, se = ev.paired_gap(test, pl)
                print(
                    f"{path} seed {seed} {name} vs planner ({limit} s) on the first {first}: "
                    f"{test.length[: int(first)].mean():.4f} vs {pl.length.mean():.4f} "
                    f"gap {gap:+.2%} se {se:.2%}"
                )
        for n_min, eps in GATES:
            if result.learner.counts is None:
                sys.exit("GATES needs visit counts: the checkpoint's run had alpha_d = 0")
            gp = gated(q, result.learner.counts, n_min, eps)
            t = ev.run_policy(p, gp, start, name="gated", seed=seed)
            extra = f"deviates {gp.deviations / gp.decisions:.1%}"
            print(row(f"{path} gate n>={n_min} adv>{eps}", t, g, n, extra))
