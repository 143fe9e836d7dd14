"""Snapshot cost per broadcast as the table fills: learner (diff + encode) and actor (decode
+ apply), for this checkout and another one, side by side.

    python bench/snapshot_chain.py [--broadcasts 600] [--writes 4096] [--against DIR]

A vrp 2x3-sized table (250,000 x 16, dense) behind the learner's ``GuardedTable``; before
each broadcast ``--writes`` random entries are updated, drawn from a visited set that
grows through the run (as a learner's does), then the broadcast is encoded, decoded and
applied by an in-place assembler. Printed: microseconds per broadcast for each side and
the mean message size, over the first and the last tenth of the broadcasts. With
``--against DIR`` (an export of another commit: ``git archive REV | tar -x -C DIR``) both
checkouts run as separate processes, alternating, ``--repeats`` times; medians are shown.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def measure(broadcasts: int, writes: int) -> dict:
    from fleet_wire.protocol import decode_snapshot, encode_snapshot
    from fleet_wire.snapshots import SnapshotAssembler, SnapshotDiffer
    from gpp.learning.tables import DenseTable
    from learner_service.guards import GuardedTable

    S, A = 250_000, 16
    rng = np.random.default_rng(0)
    table = GuardedTable(DenseTable(S, A))
    differ, asm = SnapshotDiffer((S, A)), SnapshotAssembler(in_place=True)
    asm.apply(decode_snapshot(encode_snapshot(differ.broadcast(table.view(), 0, table.touched()))))
    visited = S * A // (2 * broadcasts)  # grows to half the table by the end
    rows = []
    for v in range(1, broadcasts + 1):
        keys = rng.integers(0, min(S * A, visited * v), writes)
        table.add(keys // A, keys % A, rng.normal(size=writes))
        t0 = time.perf_counter()
        payload = encode_snapshot(differ.broadcast(table.view(), v, table.touched()))
        t1 = time.perf_counter()
        q = asm.apply(decode_snapshot(payload, (S, A)))
        t2 = time.perf_counter()
        if q is None:
            raise SystemExit(f"broadcast {v} was not adopted")
        rows.append((t1 - t0, t2 - t1, len(payload)))
    assert np.array_equal(np.asarray(q), table.view())
    tenth = max(1, broadcasts // 10)
    out = {}
    for name, part in (("first", rows[:tenth]), ("last", rows[-tenth:])):
        arr = np.asarray(part)
        out[f"learner_us_{name}"] = float(arr[:, 0].mean() * 1e6)
        out[f"actor_us_{name}"] = float(arr[:, 1].mean() * 1e6)
        out[f"kib_{name}"] = float(arr[:, 2].mean() / 1024)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--broadcasts", type=int, default=600)
    ap.add_argument("--writes", type=int, default=4096)
    ap.add_argument("--against", default=None)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--root", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.root or not args.against:
        sys.path.insert(0, str(Path(args.root or ROOT).resolve()))
        print(json.dumps(measure(args.broadcasts, args.writes)))
        return 0
    from bench.machine import loadavg

    load0 = loadavg()
    runs: dict[str, list[dict]] = {"before": [], "after": []}
    for _ in range(args.repeats):
        for name, root in (("before", args.against), ("after", str(ROOT))):
            out = subprocess.run(
                [sys.executable, __file__, "--root", root, "--broadcasts", str(args.broadcasts)]
                + ["--writes", str(args.writes)],
                capture_output=True, text=True, check=True,
            )  # fmt: skip
            runs[name].append(json.loads(out.stdout.strip().splitlines()[-1]))
    print(f"load {load0} -> {loadavg()}; {args.broadcasts} broadcasts of {args.writes} writes")
    print("| | before | after | after / before |")
    print("|---|---:|---:|---:|")
    for key in runs["before"][0]:
        b = statistics.median(r[key] for r in runs["before"])
        a = statistics.median(r[key] for r in runs["after"])
        print(f"| {key} | {b:,.0f} | {a:,.0f} | {a / b:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
