"""Summarise py-spy's collapsed stacks (``--format raw``) as text tables.

    py-spy record -r 250 --format raw -o stacks.txt -- python bench/profile_actor.py --steps 1500
    python bench/stack_summary.py stacks.txt [--under Rollout.step] [--top 25]

Two tables of sample shares: by the first frame below ``--under`` (where a step's time
goes, inclusive), and by the innermost line of this repository's code (the line a numpy
call was made from: py-spy sees numpy's C work as time on that line).
"""

from __future__ import annotations

import argparse
import re
from collections import Counter

FRAME = re.compile(r"^(?P<func>.*) \((?P<file>[^:]+):(?P<line>\d+)\)$")
OWN = ("gpp/", "actors/", "fleet_wire/", "learner_service/")


def parse(path: str):
    for raw in open(path):
        raw = raw.rstrip("\n")
        if not raw:
            continue
        stack, _, n = raw.rpartition(" ")
        frames = []
        for f in stack.split(";"):
            m = FRAME.match(f)
            frames.append((m["func"], m["file"], int(m["line"])) if m else (f, "", 0))
        yield frames, int(n)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("stacks")
    ap.add_argument("--under", default="Rollout.step")
    ap.add_argument("--top", type=int, default=25)
    args = ap.parse_args()
    below: Counter[str] = Counter()
    lines: Counter[str] = Counter()
    total = under = 0
    for frames, n in parse(args.stacks):
        total += n
        names = [f[0] for f in frames]
        if args.under in names:
            under += n
            i = names.index(args.under)
            child = frames[i + 1] if i + 1 < len(frames) else (args.under + " (own)", "", 0)
            # The profiler's timing wrappers are not the code: look through them.
            j = i + 1
            while j < len(frames) and "wrapper" in frames[j][0]:
                j += 1
            child = frames[j] if j < len(frames) else child
            below[f"{child[0]} ({child[1]})" if child[1] else child[0]] += n
        own = [f for f in frames if any(f[1].startswith(p) for p in OWN)]
        if own:
            f = own[-1]
            lines[f"{f[1]}:{f[2]} {f[0]}"] += n
    print(f"{total} samples; {under} ({under / max(total, 1):.0%}) inside {args.under}\n")
    print(f"| inside {args.under}, by callee (inclusive) | share of {args.under} |")
    print("|---|---:|")
    for k, v in below.most_common(args.top):
        print(f"| `{k}` | {v / max(under, 1):.1%} |")
    print("\n| innermost line of this repository (self, numpy calls included) | share |")
    print("|---|---:|")
    for k, v in lines.most_common(args.top):
        print(f"| `{k}` | {v / max(total, 1):.1%} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
