"""A resumed learner's resident memory against the actors' Zenoh publisher cache.

    python bench/learner_restart_memory.py [--trials 3] [--caches 1024,16] [--learn-s 20]

Per trial and cache size (interleaved, so that the sizes are measured side by side): a
router in this process, a learner (checkpoints every 2 s) and 2 actors (`gpp actor --cache
N`) on 127.0.0.1; after --learn-s seconds the learner is SIGKILLed and restarted with
--resume, and its VmRSS is sampled every 0.2 s for --watch-s seconds. A (re)joining
learner's advanced subscriber fetches every actor's cache as history, while the actors
re-send every batch above its ack from their own buffers anyway (actors/actor.py), so
the history is the same batches a second time. Prints a table and writes
docs/benchmarks/learner_restart_memory.md. Not a test: the figures depend on the load.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import zenoh  # noqa: E402

from bench.machine import load_note, loadavg  # noqa: E402
from fleet_wire.keys import Keys  # noqa: E402
from fleet_wire.protocol import WireError, decode_stats  # noqa: E402

GPP = [sys.executable, "-m", "cli"]
PROBLEM = ["vrp", "m=2"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


class Stats:
    def __init__(self, session: zenoh.Session, run: str):
        self.sub = session.declare_subscriber(
            Keys(run).stats("learner", 0), zenoh.handlers.FifoChannel(4096)
        )
        self.last: dict = {}

    def poll(self) -> dict:
        while (s := self.sub.try_recv()) is not None:
            try:
                self.last = decode_stats(s.payload.to_bytes()).values
            except WireError:
                pass
        return self.last


def start(args: list[str], log: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = open(log, "a")
    return subprocess.Popen([*GPP, *args], stdout=out, stderr=subprocess.STDOUT, env=env)


def stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        os.kill(p.pid, signal.SIGTERM)
    try:
        p.wait(timeout=15)
    except subprocess.TimeoutExpired:
        os.kill(p.pid, signal.SIGKILL)
        p.wait()


def trial(cache: int, learn_s: float, watch_s: float, work: Path) -> dict:
    run, port = f"rss{cache}", free_port()
    ep = f"tcp/127.0.0.1:{port}"
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps([ep]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    router = zenoh.open(conf)
    stats = Stats(router, run)
    ck = work / "ck"
    largv = [
        "learner", "--run", run, "--connect", ep, "--checkpoint-dir", str(ck),
        "--checkpoint-s", "2", "--episodes", "1000000000", "--quiet", *PROBLEM,
    ]  # fmt: skip
    procs: list[subprocess.Popen] = []
    try:
        learner = start(largv, work / "learner.log")
        procs.append(learner)
        for i in range(2):
            aargv = ["actor", "--run", run, "--id", str(i), "--connect", ep, "--cache", str(cache)]
            procs.append(start([*aargv, "--wait-s", "60"], work / f"actor{i}.log"))
        deadline = time.monotonic() + 120
        while stats.poll().get("batches", 0) == 0 and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(learn_s)
        first = rss_mb(learner.pid)
        dup0 = stats.poll().get("duplicates", 0)
        os.kill(learner.pid, signal.SIGKILL)
        learner.wait()
        second = start([*largv, "--resume"], work / "learner2.log")
        procs.append(second)
        t0, samples = time.monotonic(), []
        while time.monotonic() - t0 < watch_s:
            if (r := rss_mb(second.pid)) is not None:
                samples.append(r)
            time.sleep(0.2)
        st = stats.poll()
    finally:
        for p in reversed(procs):
            stop(p)
        stats.sub.undeclare()
        router.close()
    return {
        "cache": cache,
        "first_life_mb": first,
        "resumed_peak_mb": max(samples),
        "resumed_end_mb": samples[-1],
        "repeats_refused": int(st.get("duplicates", 0)) - int(dup0),
        "batches": int(st.get("batches", 0)),
        "gaps": int(st.get("gaps", 0)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--caches", default="1024,16")
    ap.add_argument("--learn-s", type=float, default=20.0)
    ap.add_argument("--watch-s", type=float, default=12.0)
    ap.add_argument("--out", default=str(ROOT / "docs/benchmarks/learner_restart_memory.md"))
    a = ap.parse_args()
    caches = [int(c) for c in a.caches.split(",")]
    la0, t_start = loadavg(), time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    rows = []
    for k in range(a.trials):
        for cache in caches:
            with tempfile.TemporaryDirectory(prefix="gpp-rss-") as d:
                r = trial(cache, a.learn_s, a.watch_s, Path(d))
            r["trial"] = k + 1
            print(json.dumps(r), flush=True)
            rows.append(r)
    la1 = loadavg()
    lines = [
        "# A resumed learner's memory against the actors' publisher cache",
        "",
        f"Command (bench/learner_restart_memory.py, {t_start}):",
        "",
        f"    python bench/learner_restart_memory.py --trials {a.trials} --caches {a.caches} "
        f"--learn-s {a.learn_s:g} --watch-s {a.watch_s:g}",
        "",
        f"vrp m=2, a learner (checkpoints every 2 s) and 2 actors with `--cache N`; after "
        f"{a.learn_s:g} s of learning the learner is SIGKILLed and restarted with --resume, and "
        f"its VmRSS sampled every 0.2 s for {a.watch_s:g} s. Cache sizes interleaved within "
        "each trial. " + load_note(la0, la1),
        "",
        "| cache (batches) | trial | first life, before the kill (MB) | resumed: peak (MB) | "
        "resumed: at the end (MB) | repeats refused after the restart | gaps |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['cache']} | {r['trial']} | {r['first_life_mb']:.1f} | "
            f"{r['resumed_peak_mb']:.1f} | {r['resumed_end_mb']:.1f} | "
            f"{r['repeats_refused']:,} | {r['gaps']} |"
        )
    lines += ["", "Medians over the trials:", ""]
    lines += ["| cache | first life (MB) | resumed peak (MB) | peak / first life | repeats |"]
    lines += ["|---:|---:|---:|---:|---:|"]
    for cache in caches:
        rs = [r for r in rows if r["cache"] == cache]
        first = statistics.median(r["first_life_mb"] for r in rs)
        peak = statistics.median(r["resumed_peak_mb"] for r in rs)
        rep = statistics.median(r["repeats_refused"] for r in rs)
        lines.append(f"| {cache} | {first:.1f} | {peak:.1f} | {peak / first:.2f} | {rep:,.0f} |")
        print(f"cache {cache}: first life {first:.1f} MB, resumed peak {peak:.1f} MB, "
              f"repeats {rep:,.0f}")  # fmt: skip
    Path(a.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
