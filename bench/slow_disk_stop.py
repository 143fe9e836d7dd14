"""SIGTERM-to-exit of a learner whose checkpoint disk goes slow (docs/faults.md, "A slow
checkpoint disk"): a real loop device throttled by the kernel (tests/slow_disk.py).

Per trial: a learner (vrp m=2, --checkpoint-s 1) and one actor on 127.0.0.1, the
checkpoint folder on the loop device; once ``--warm-s`` have passed and its first
checkpoint exists, the device is throttled to ``--bps``; ``--slow-s`` later the learner
gets SIGTERM. Printed: seconds from the SIGTERM to its exit (given up after ``--cap-s``:
then the throttle is lifted and the time still counted from the SIGTERM), and what its
log said about the write. ``--src`` runs another checkout's code (e.g. main's, exported
with ``git archive``) under this harness. As root:

    PYTHONPATH=. python bench/slow_disk_stop.py --trials 3
    PYTHONPATH=. python bench/slow_disk_stop.py --src /tmp/main-src --trials 3

``--already-slow BYTES``: the disk is slow before the learner starts. It is throttled to
``--bps`` and another process writes and fsyncs BYTES there, 0.5 s before the learner and
its actor start; ``--slow-s`` after the start the learner gets SIGTERM. Also printed: when
its start line came and how many episodes it had learned by its end.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from slow_disk import SlowDisk  # noqa: E402


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def trial(args, work: Path) -> dict:
    disk = SlowDisk(work)
    port, run = free_port(), f"sd{os.getpid()}"
    env = {**os.environ, "PYTHONPATH": str(args.src)}
    gpp = [sys.executable, "-m", "cli"]
    ck = disk.mount / "ck"
    logs = {n: open(work / f"{n}.log", "w") for n in ("learner", "actor")}
    hog = None
    if args.already_slow:
        disk.throttle(args.bps)
        code = (
            f"import os; f = open({str(disk.mount / 'hog.bin')!r}, 'wb'); "
            f"f.write(os.urandom({args.already_slow})); f.flush(); os.fsync(f.fileno())"
        )
        hog = subprocess.Popen([sys.executable, "-c", code])
        time.sleep(0.5)  # its fsync is under way
    t_start = time.monotonic()
    learner = subprocess.Popen(
        [*gpp, "learner", "--run", run, "--listen", f"tcp/127.0.0.1:{port}"]
        + ["--checkpoint-dir", str(ck), "--checkpoint-s", "1", "--episodes", "100000000"]
        + ["--batch", "64", "--test-episodes", "5", *args.learner_args, "vrp", "m=2"],
        stdout=logs["learner"],
        stderr=subprocess.STDOUT,
        env=env,
        cwd=args.src,
    )
    actor = subprocess.Popen(
        [*gpp, "actor", "--run", run, "--id", "0", "--connect", f"tcp/127.0.0.1:{port}"]
        + ["--wait-s", "60"],
        stdout=logs["actor"],
        stderr=subprocess.STDOUT,
        env=env,
        cwd=args.src,
    )
    started = None
    try:
        if args.already_slow:
            size = 0
            while time.monotonic() - t_start < args.slow_s:
                if started is None and "learner: run '" in (work / "learner.log").read_text():
                    started = time.monotonic() - t_start
                time.sleep(0.05)
        else:
            time.sleep(args.warm_s)
            deadline = time.monotonic() + 60
            while not (ck / "checkpoint.npz").exists() and time.monotonic() < deadline:
                time.sleep(0.1)  # a loaded machine: the first checkpoint comes late
            size = (ck / "checkpoint.npz").stat().st_size
            disk.throttle(args.bps)
            time.sleep(args.slow_s)
        t0 = time.monotonic()
        learner.send_signal(signal.SIGTERM)
        try:
            learner.wait(timeout=args.cap_s)
            capped = False
        except subprocess.TimeoutExpired:
            capped = True
            disk.throttle(0)
            learner.wait()
        took = time.monotonic() - t0
    finally:
        if hog is not None:
            disk.throttle(0)  # a process in fsync dies only once that returns
            hog.kill()
            hog.wait()
        for p in (learner, actor):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                p.wait()
        for f in logs.values():
            f.close()
        disk.close()
    log = (work / "learner.log").read_text()
    said = [
        line
        for line in log.splitlines()
        if "abandoned" in line
        or "final checkpoint saved" in line
        or "still running" in line
        or "has not taken" in line
        or line.startswith("learner: stopped")
    ]
    return {"exit_s": took, "capped": capped, "size": size, "said": said, "started": started}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--src", type=Path, default=ROOT, help="the checkout whose code runs")
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--bps", type=int, default=4096, help="throttled write rate, bytes/s")
    ap.add_argument("--warm-s", type=float, default=4.0)
    ap.add_argument("--slow-s", type=float, default=4.0)
    ap.add_argument("--cap-s", type=float, default=120.0)
    ap.add_argument("--already-slow", type=int, default=0, metavar="BYTES")
    ap.add_argument("learner_args", nargs="*", help="more learner flags (after --)")
    args = ap.parse_args()
    print(f"src {args.src}; {os.getloadavg()[0]:.1f} load at the start", flush=True)
    times = []
    for i in range(args.trials):
        with tempfile.TemporaryDirectory() as d:
            r = trial(args, Path(d))
        times.append(r["exit_s"])
        cap = f" (gave up at {args.cap_s:g} s, then lifted the throttle)" if r["capped"] else ""
        start = "" if r["started"] is None else f"; start line at {r['started']:.2f} s"
        if args.already_slow and r["started"] is None:
            start = f"; no start line in {args.slow_s:g} s"
        print(
            f"trial {i}: exit {r['exit_s']:.2f} s{cap}; checkpoint {r['size']:,} B{start}",
            flush=True,
        )
        for line in r["said"]:
            print(f"    {line[:160]}", flush=True)
    print(f"median exit {statistics.median(times):.2f} s; load {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
