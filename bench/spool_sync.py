"""What ``--spool-sync`` costs an actor per batch: ``Spool.add`` with and without fsync.

An actor with ``--spool`` writes every batch to its spool before publishing it; with
``--spool-sync`` it also fsyncs the file and the folder, so the batch survives a host
crash. This times ``add`` (and the matching ``remove``, as the actor does once a
checkpoint holds the batch) side by side in one process, in a folder on the disk the
runs use (``--dir``, default runs/), for payloads the size of real batches: the wire
encoding of 64 and 1,024 vrp 2x3 transitions. Medians of ``--repeats`` runs of
``--batches`` batches.

    python bench/spool_sync.py [--dir runs]   # writes docs/benchmarks/spool.md
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from actors.spool import Spool  # noqa: E402
from bench.machine import load_note, loadavg  # noqa: E402
from fleet_wire import codec  # noqa: E402
from fleet_wire import messages as m  # noqa: E402
from gpp.transitions import SCHEMA, Transitions  # noqa: E402

RATE = 390  # batches/s per actor: 0.8M transitions/s over 2 actors at B = 1,024 (speed.md)


def payload(n: int) -> bytes:
    rng = np.random.default_rng(0)
    t = Transitions(**{k: np.zeros(n, dt) for k, dt in SCHEMA.items()})
    t.s[:] = rng.integers(0, 250_000, n)
    t.a[:] = rng.integers(0, 16, n)
    none = np.zeros(0)
    return codec.encode_transitions(m.TransitionBatch(0, 0, 0, t, 0, 0, none, none))


def per_batch_ms(where: Path, sync: bool, blob: bytes, batches: int) -> float:
    folder = Path(tempfile.mkdtemp(dir=where))
    try:
        spool = Spool(folder, 0, sync=sync)
        t0 = time.perf_counter()
        for seq in range(batches):
            spool.add(0, seq, blob)
        took = time.perf_counter() - t0
        for seq in range(batches):
            spool.remove(0, seq)
        assert spool.counts["failed"] == 0, spool.counts
        return 1000 * took / batches
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", default=str(ROOT / "runs"))
    ap.add_argument("--batches", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=str(ROOT / "docs/benchmarks/spool.md"))
    args = ap.parse_args()
    where = Path(args.dir)
    where.mkdir(parents=True, exist_ok=True)
    load0 = loadavg()
    rows = []
    for n in (64, 1024):
        blob = payload(n)
        times = {False: [], True: []}
        for _ in range(args.repeats):  # alternated, so both meet the same load
            for sync in (False, True):
                times[sync].append(per_batch_ms(where, sync, blob, args.batches))
        plain, synced = (statistics.median(times[x]) for x in (False, True))
        rows.append((n, len(blob), plain, synced))
        print(f"{n:5d} transitions ({len(blob):,} B): {plain:.3f} ms, synced {synced:.3f} ms")
    load1 = loadavg()
    mount = os.statvfs(where)
    shown = where.relative_to(ROOT) if where.is_relative_to(ROOT) else where
    lines = [
        "# The actor's spool: what `--spool-sync` costs per batch",
        "",
        f"Measured {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} with "
        f"`python bench/spool_sync.py` (folder {shown}, "
        f"block size {mount.f_bsize}): `Spool.add` of one batch, without and with fsync of "
        f"the file and its folder, medians of {args.repeats} runs of {args.batches} batches "
        "(the two alternated).",
        "",
        load_note(load0, load1),
        "",
        "| batch | payload | add, ms | add with --spool-sync, ms | extra per batch, ms |",
        "|---|---:|---:|---:|---:|",
    ]
    lines += [
        f"| {n:,} transitions | {size:,} B | {p:.3f} | {s:.3f} | {s - p:.3f} |"
        for n, size, p, s in rows
    ]
    extra = rows[-1][3] - rows[-1][2]  # ms per batch of 1,024 transitions
    lines += [
        "",
        "The extra time is paid once per batch, before the batch is published, so it "
        "matters in proportion to the actor's batch rate. The fastest fleet rows here (2 "
        "actors at B = 1,024, 0.70-0.85M transitions/s: docs/benchmarks/speed.md) are "
        f"about {RATE} batches/s per actor: at this run's {extra:.2f} ms per batch the "
        f"fsyncs alone would take {extra * RATE / 10:.0f}% of each second, so "
        "`--spool-sync` is off by default and meant for fleets whose actors must survive "
        "the host, not for throughput runs.",
    ]
    Path(args.out).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
