"""Run a command and sample the RSS of it and every descendant (psutil, every 0.5 s).

    python scripts/watch_rss.py OUT.json -- python -m cli up ...

Writes per process (its command line's role: learner, actor N, launcher, ...) the
peak RSS seen, its CPU seconds at the last sample (a process's time in its last 0.5 s is
missed), the peak of the sum over the whole tree, the wall time and the exit code.
Sampling can miss a peak shorter than the interval; /usr/bin/time -v gives only the
largest single descendant, not which one, hence this.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import psutil


def role(cmd: list[str]) -> str:
    """learner, actor N, record, up, ...: the gpp subcommand (and actor id) of a process."""
    for word in cmd:
        if word in ("learner", "actor", "up", "record", "viewer"):
            if "--id" in cmd:
                return f"{word} {cmd[cmd.index('--id') + 1]}"
            return word
    return " ".join(cmd[:3])


def main() -> int:
    out, cmd = sys.argv[1], sys.argv[sys.argv.index("--") + 1 :]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd)
    root = psutil.Process(proc.pid)
    peaks: dict[int, dict] = {}
    tree_peak = 0
    while proc.poll() is None:
        total = 0
        try:
            procs = [root, *root.children(recursive=True)]
        except psutil.NoSuchProcess:
            break
        for p in procs:
            try:
                rss = p.memory_info().rss
                cpu = p.cpu_times()
                if p.pid not in peaks:
                    peaks[p.pid] = {"role": role(p.cmdline()), "peak_rss_mib": 0.0}
                peaks[p.pid]["cpu_s"] = cpu.user + cpu.system
            except psutil.Error:
                continue
            total += rss
            peaks[p.pid]["peak_rss_mib"] = max(peaks[p.pid]["peak_rss_mib"], rss / 2**20)
        tree_peak = max(tree_peak, total)
        time.sleep(0.5)
    rc = proc.wait()
    rows = {
        "command": cmd,
        "wall_s": time.perf_counter() - t0,
        "rc": rc,
        "tree_peak_rss_mib": tree_peak / 2**20,
        "processes": sorted(peaks.values(), key=lambda r: -r["peak_rss_mib"]),
    }
    with open(out, "w") as f:
        json.dump(rows, f, indent=1)
    print(json.dumps({k: v for k, v in rows.items() if k != "processes"}))
    return rc


if __name__ == "__main__":
    sys.exit(main())
