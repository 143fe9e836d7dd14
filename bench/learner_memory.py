"""Learner memory and checkpoint size at two run lengths (real processes on 127.0.0.1).

    PYTHONPATH=. python bench/learner_memory.py --episodes 200000 800000

For each run length: a `gpp learner` (vrp 2x2, SMDP-Q) and two actors; the learner's peak
resident memory (VmHWM from /proc) and its final checkpoint's size are printed. Flat
numbers across the run lengths mean the learner's state does not grow with episodes.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GPP = [sys.executable, "-m", "gpp.cli"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def vm(pid: int, field: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) * 1024
    return 0


def one_run(episodes: int, batch: int) -> dict:
    port = free_port()
    with tempfile.TemporaryDirectory(prefix="gpp-mem-") as tmp:
        ck = Path(tmp) / "ck"
        ep = f"tcp/127.0.0.1:{port}"
        common = ["--episodes", str(episodes), "--batch", str(batch), "--learner", "smdp_q"]
        learner = subprocess.Popen(
            [*GPP, "learner", "--run", "mem", "--listen", ep, "--quiet", "--checkpoint-dir",
             str(ck), "--checkpoint-s", "3600", *common, "vrp", "m=2"],
            stdout=subprocess.DEVNULL,
        )  # fmt: skip
        actors = [
            subprocess.Popen(
                [*GPP, "actor", "--run", "mem", "--id", str(i), "--connect", ep],
                stdout=subprocess.DEVNULL,
            )
            for i in range(2)
        ]
        t0 = time.monotonic()
        peak = rss = 0
        try:
            while learner.poll() is None:
                try:
                    rss, peak = vm(learner.pid, "VmRSS"), vm(learner.pid, "VmHWM")
                except OSError:
                    break
                time.sleep(0.2)
        finally:
            for p in [*actors, learner]:
                if p.poll() is None:
                    p.terminate()
            for p in [*actors, learner]:
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        size = (ck / "checkpoint.npz").stat().st_size
        return {
            "episodes": episodes,
            "wall_s": round(time.monotonic() - t0, 1),
            "rss_mb": round(rss / 1e6, 1),
            "peak_rss_mb": round(peak / 1e6, 1),
            "checkpoint_mb": round(size / 1e6, 3),
            "learner_exit": learner.returncode,
        }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, nargs="+", default=[200_000, 800_000])
    p.add_argument("--batch", type=int, default=256)
    args = p.parse_args()
    os.environ.setdefault("PYTHONPATH", str(Path(__file__).resolve().parents[1]))
    for n in args.episodes:
        print(json.dumps(one_run(n, args.batch)), flush=True)


if __name__ == "__main__":
    main()
