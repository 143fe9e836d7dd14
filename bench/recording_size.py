"""Recording size and recorder memory against run length (real `gpp up` on 127.0.0.1).

    PYTHONPATH=. python bench/recording_size.py --seconds 20 180 [--repo DIR] [--json OUT]

For each duration: `gpp up` (vrp at its defaults, 2 actors, an episode budget it cannot
reach) in a fresh folder, stopped with SIGINT after that many seconds. Every second the
recorder's resident memory (VmRSS of the `gpp record` child) and the size of run*.rrd are
sampled; printed: episodes recorded, file size at the end, RSS at 25/50/75/100% of the run
and its peak. ``--repo`` runs another checkout's code (e.g. the commit before a change)
with this script, so before and after are measured the same way.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import loadavg  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def children(pid: int) -> list[int]:
    try:
        return [int(x) for x in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def rss(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def recorder_pid(launcher: int) -> int | None:
    for c in children(launcher):
        try:
            argv = Path(f"/proc/{c}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"record" in argv:
            return c
    return None


def one_run(seconds: float, repo: Path, extra: list[str], keep: Path | None = None) -> dict:
    env = {**os.environ, "PYTHONPATH": str(repo)}
    with tempfile.TemporaryDirectory(prefix="gpp-rec-") as tmp:
        argv = [sys.executable, "-m", "cli", "up", "--episodes", "1000000000", "--no-progress",
                "--port", str(free_port()), "--grpc-port", str(free_port()), "--run", "bench",
                *extra]  # fmt: skip
        log = open(Path(tmp) / "up.log", "w")
        up = subprocess.Popen(argv, cwd=tmp, env=env, stdout=log, stderr=subprocess.STDOUT)
        folder = Path(tmp) / "runs" / "bench"
        samples = []  # (t, rss, file bytes)
        t0 = time.monotonic()
        rec = None
        while time.monotonic() - t0 < seconds and up.poll() is None:
            rec = rec or recorder_pid(up.pid)
            size = sum(p.stat().st_size for p in folder.glob("run*.rrd")) if folder.is_dir() else 0
            samples.append((time.monotonic() - t0, rss(rec) if rec else 0, size))
            time.sleep(1.0)
        up.send_signal(signal.SIGINT)
        try:
            up.wait(timeout=120)
        except subprocess.TimeoutExpired:
            up.kill()
            up.wait()
        log.close()
        text = (Path(tmp) / "up.log").read_text()
        files = sorted(folder.glob("run*.rrd"))
        size = sum(p.stat().st_size for p in files)
        if keep is not None:
            import shutil

            keep.mkdir(parents=True, exist_ok=True)
            for f in files:
                shutil.copy(f, keep / f"{seconds:.0f}s-{f.name}")
        episodes, dropped, learned = _recorded_episodes(files)
        live = [s for s in samples if s[1] > 0]
        quart = [live[min(len(live) - 1, int(len(live) * f))][1] for f in (0.25, 0.5, 0.75, 1.0)]
        return {
            "seconds": seconds,
            "episodes_recorded": episodes,
            "batches_dropped_by_recorder": dropped,
            "learner_episodes": learned,
            "rrd_bytes": size,
            "segments": [p.name for p in files],
            "rss_quartiles": quart,
            "rss_peak": max(s[1] for s in live) if live else 0,
            "size_quartiles": [
                samples[min(len(samples) - 1, int(len(samples) * f))][2]
                for f in (0.25, 0.5, 0.75, 1.0)
            ],
            "budget_line": next((ln for ln in text.splitlines() if "budget" in ln), None),
            "log_tail": text.splitlines()[-8:] if not episodes else [],
        }


def _recorded_episodes(files: list[Path]) -> tuple[int | None, int, int]:
    """The highest episode index of the learning curve (None if absent), the batches the
    recorder said it dropped (recorder/dropped_batches) and the learner's last episode
    count (fleet/episodes)."""
    try:
        from rerun.chunk import RrdReader
    except ImportError:
        return None, 0, 0
    top, dropped, learned = None, 0, 0
    for f in files:
        try:
            for c in RrdReader(str(f)).stream().to_chunks():
                rb = c.to_record_batch()
                path = str(c.entity_path)
                if path in ("/recorder/dropped_batches", "/fleet/episodes") and rb.num_rows:
                    vals = [int(v[0]) for v in rb.column("Scalars:scalars").to_pylist() if v]
                    if path == "/fleet/episodes":
                        learned = max([learned, *vals])
                    else:
                        dropped = max([dropped, *vals])
                if str(c.entity_path) != "/metrics/episode_length":
                    continue
                if "episode" in rb.schema.names and rb.num_rows:
                    v = max(rb.column("episode").cast("int64").to_pylist())
                    top = v if top is None else max(top, v)
        except Exception as exc:  # a file cut short by SIGKILL: say so, keep the others
            print(f"{f}: {exc}", file=sys.stderr)
    return (None if top is None else top + 1), dropped, learned


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, nargs="+", default=[20.0, 180.0])
    ap.add_argument("--repo", default=str(Path(__file__).resolve().parents[1]))
    ap.add_argument("--json", default=None, help="also write the results here")
    ap.add_argument("--keep", default=None, help="copy the recordings into this folder")
    ap.add_argument(
        "extra", nargs="*", default=["vrp"],
        help="problem and more `gpp up` arguments (after --; default vrp, which the docs' "
        "rows measured: since 2026-12-19 `gpp up` alone runs vrp-agent)",
    )  # fmt: skip
    args = ap.parse_args()
    results = []
    for s in args.seconds:
        before = loadavg()
        r = one_run(s, Path(args.repo), args.extra, Path(args.keep) if args.keep else None)
        r["load_start"], r["load_end"] = before, loadavg()
        results.append(r)
        mb = 1 / 2**20
        print(
            f"{s:5.0f} s: {r['episodes_recorded'] or 0:>10,} episodes recorded of the "
            f"learner's {r['learner_episodes']:,} ({r['batches_dropped_by_recorder']:,} "
            "batches dropped), run.rrd "
            f"{r['rrd_bytes'] * mb:7.1f} MB ({', '.join(r['segments'])}), recorder RSS at "
            f"25/50/75/100%: {' / '.join(f'{x * mb:.0f}' for x in r['rss_quartiles'])} MB "
            f"(peak {r['rss_peak'] * mb:.0f}); file at 25/50/75/100%: "
            f"{' / '.join(f'{x * mb:.1f}' for x in r['size_quartiles'])} MB; "
            f"load {r['load_start']} -> {r['load_end']}",
            flush=True,
        )
        for line in r["log_tail"]:  # nothing recorded: what `gpp up` said
            print(f"       | {line}", flush=True)
        if r["budget_line"]:
            print(f"       {r['budget_line']}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
