"""Measure the symmetry reduction of the agent-centric view on the greedy policy's states.

For every decision the greedy policy meets on seeded episodes it counts distinct
(a) canonical states (what vrp-agent stores), (b) the same view keyed also by which agent
decides and which real tasks its candidates are (what a table without the permutation
symmetry would store), and (c) where it can be built, the thesis's joint SMDP state at
cost resolution c (one decision per option, not per agent).

    python scripts/symmetry.py --n 3 --m 5 --episodes 2000
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gpp import evaluation as ev  # noqa: E402
from gpp.params import ParamError  # noqa: E402
from gpp.problems import make  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, required=True)
    ap.add_argument("--m", type=int, required=True)
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--c", type=int, default=3)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    p = make("vrp-agent", n=args.n, m=args.m)
    try:
        joint = make("vrp", n=args.n, m=args.m, c=args.c, r_nloiter=0.0, r_ndualalloc=0.0)
    except ParamError:
        joint = None
    state = ev.start_states(p, args.episodes, args.seed)
    rng = np.random.default_rng(0)
    canon, raw, joint_s = set(), set(), set()
    while not p.done(state).all():
        live = ~p.done(state)
        agent = p.decider(state)
        s, cand = p.agent_view(state, agent)
        for i in np.flatnonzero(live & (agent >= 0)).tolist():
            canon.add(int(s[i]))
            raw.add((int(s[i]), int(agent[i]), *cand[i].tolist()))
        if joint is not None:
            # A joint decision happens where the first free agent decides.
            first = live & (state["decided"].sum(axis=1) == 0)
            if first.any():
                joint_s.update(joint.observe(state.take(np.flatnonzero(first))).tolist())
        p.decide(state, p.greedy(state), rng)
    out = {
        "size": f"{args.n}x{args.m}",
        "command": "python scripts/symmetry.py " + " ".join(sys.argv[1:]),
        "episodes": args.episodes,
        "canonical_states": len(canon),
        "labelled_states": len(raw),
        "reduction_factor": len(raw) / max(len(canon), 1),
        "joint_states_c": len(joint_s) if joint is not None else None,
        "c": args.c,
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
