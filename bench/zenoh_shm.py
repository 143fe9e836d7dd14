"""Would Zenoh shared memory pay for local actors? Transition-batch-sized messages between
two OS processes on 127.0.0.1, side by side with and without SHM.

    python bench/zenoh_shm.py [--repeats 3] [--batches 256,1024,4096] [--out FILE]

Cases (publisher = an actor, subscriber = the learner; SHM = transport/shared_memory):
  router-today    subscriber in router mode listening on tcp/127.0.0.1:P, publisher a client,
                  plain bytes: the fleet today (learner_service/cli.py turns SHM off on the
                  learner; the actor keeps Zenoh's default, on), so no link can use SHM
  router-implicit the same with Zenoh's defaults on both sides (SHM on, and its
                  transport_optimization copies puts over 3 KB into a 16 MiB pool): the
                  fleet before the learner turned SHM off (docs/benchmarks/soak.md)
  router-shm      SHM on in both, each payload copied into a zenoh.shm provider buffer
  peer-tcp        both in peer mode (subscriber listens, publisher connects), SHM off
  peer-shm        peer to peer, SHM on, provider buffers

Per trial: the publisher puts as fast as it can (reliable, CongestionControl.BLOCK, as the
actors do); the subscriber counts messages received in a WINDOW_S window after WARM_S
warm-up, and both take time.process_time over their window (all threads: the subscriber's
includes its router). Then LAT_N messages at LAT_HZ carry time.monotonic_ns (system-wide on
Linux) for one-way latency. The subscriber reads each payload with to_bytes(), as the
learner does, and notes whether ZBytes.as_shm() says it is SHM-backed. Cases and sizes are
interleaved within each repeat; the page reports medians over repeats.

Writes docs/benchmarks/zenoh_shm.md. Not a test: figures depend on the (shared) machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import select
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.machine import load_note, loadavg  # noqa: E402

BYTES_PER_TRANSITION = 52
# case: (layout, subscriber SHM, publisher SHM (None: Zenoh's default), provider payloads)
CASES = {
    "router-today": ("router", False, None, False),
    "router-implicit": ("router", None, None, False),
    "router-shm": ("router", True, True, True),
    "peer-tcp": ("peer", False, False, False),
    "peer-shm": ("peer", True, True, True),
}
WARM_S, WINDOW_S, TAIL_S = 1.0, 3.0, 0.5
LAT_N, LAT_HZ = 200, 100
TRIAL_TIMEOUT_S = 40.0
KEY = "bench/shm"
THR, LAT, END = 0, 1, 2  # first payload byte: which phase a message belongs to
POOL = 16 << 20  # provider size: the same as Zenoh's implicit pool, so memory compares


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def config(case: str, side: str, port: int):
    import zenoh

    layout, sub_shm, pub_shm, _ = CASES[case]
    shm = sub_shm if side == "sub" else pub_shm
    conf = zenoh.Config()
    ep = f"tcp/127.0.0.1:{port}"
    if side == "sub":
        conf.insert_json5("mode", json.dumps(layout))
        conf.insert_json5("listen/endpoints", json.dumps([ep]))
    else:
        conf.insert_json5("mode", json.dumps("client" if layout == "router" else "peer"))
        conf.insert_json5("connect/endpoints", json.dumps([ep]))
        # A peer listens on every interface (tcp/[::]:0) unless told otherwise.
        conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    if shm is not None:
        conf.insert_json5("transport/shared_memory/enabled", json.dumps(shm))
    return conf


def rss_mb() -> float | None:
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


def sub_main(case: str, size: int, port: int) -> None:
    import zenoh

    zenoh.init_log_from_env_or("error")
    session = zenoh.open(config(case, "sub", port))
    sub = session.declare_subscriber(KEY, zenoh.handlers.FifoChannel(256))
    print("ready", flush=True)
    n = nbytes = shm = 0
    start = end = None
    mark0 = mark1 = None  # (count, bytes, cpu) at window start and end
    lat: list[float] = []
    while True:
        sample = sub.recv()
        shm += sample.payload.as_shm() is not None
        data = sample.payload.to_bytes()
        now = time.monotonic_ns()
        kind = data[0]
        if kind == THR:
            if start is None:
                start = now + int(WARM_S * 1e9)
                end = start + int(WINDOW_S * 1e9)
            if mark0 is None and now >= start:
                mark0 = (n, nbytes, time.process_time())
            if mark1 is None and now >= end:
                mark1 = (n, nbytes, time.process_time())
            n += 1
            nbytes += len(data)
        elif kind == LAT:
            lat.append((now - int.from_bytes(data[1:9], "little")) / 1e6)
        else:
            break
    if mark1 is None:  # the publisher stopped before the window ended
        mark1 = (n, nbytes, time.process_time())
    dn, db, dcpu = (b - a for a, b in zip(mark0 or mark1, mark1, strict=True))
    q = statistics.quantiles(lat, n=100) if len(lat) > 1 else [float("nan")] * 99
    out = {
        "msgs_per_s": dn / WINDOW_S,
        "mb_per_s": db / WINDOW_S / 1e6,
        "sub_cpu_s_per_gb": dcpu / (db / 1e9) if db else None,
        "lat_p50_ms": statistics.median(lat) if lat else None,
        "lat_p99_ms": q[98],
        "lat_n": len(lat),
        "shm_share": shm / (n + len(lat) + 1),  # +1: the END message
        "sub_rss_mb": rss_mb(),  # mapped SHM pools count here (docs/benchmarks/soak.md)
    }
    print(json.dumps(out), flush=True)
    sub.undeclare()
    session.close()


def pub_main(case: str, size: int, port: int) -> None:
    import zenoh

    zenoh.init_log_from_env_or("error")
    session = zenoh.open(config(case, "pub", port))
    pub = session.declare_publisher(
        KEY,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )
    provider = zenoh.shm.ShmProvider.default_backend(POOL) if CASES[case][3] else None
    policy = zenoh.shm.BlockOn(zenoh.shm.GarbageCollect())
    tail = os.urandom(size - 9)  # built once: both paths then copy the payload once per put

    def put(kind: int) -> None:
        head = bytes([kind]) + time.monotonic_ns().to_bytes(8, "little")
        if provider is None:
            pub.put(head + tail)
        else:
            buf = provider.alloc(size, policy=policy)
            buf[0:9] = head
            buf[9:size] = tail
            pub.put(buf)

    # Puts before the subscriber's interest has reached us would go nowhere.
    t = time.monotonic() + 10
    while not pub.matching_status.matching and time.monotonic() < t:
        time.sleep(0.01)
    t0 = time.monotonic()
    mark0 = mark1 = None
    sent = 0
    while (now := time.monotonic()) < t0 + WARM_S + WINDOW_S + TAIL_S:
        if mark0 is None and now >= t0 + WARM_S:
            mark0 = (sent, time.process_time())
        if mark1 is None and now >= t0 + WARM_S + WINDOW_S:
            mark1 = (sent, time.process_time())
        put(THR)
        sent += size
    time.sleep(0.5)  # let the backlog drain so latency is not queueing behind it
    nxt = time.monotonic()
    for _ in range(LAT_N):
        nxt += 1 / LAT_HZ
        put(LAT)
        time.sleep(max(0.0, nxt - time.monotonic()))
    put(END)
    db, dcpu = mark1[0] - mark0[0], mark1[1] - mark0[1]
    print(json.dumps({"pub_cpu_s_per_gb": dcpu / (db / 1e9) if db else None}), flush=True)
    time.sleep(0.2)  # closing at once could drop END still in the send queue
    pub.undeclare()
    session.close()


def trial(case: str, size: int) -> dict:
    port = free_port()
    me = [sys.executable, str(Path(__file__).resolve()), "--case", case, "--size", str(size)]
    me += ["--port", str(port), "--child"]
    with tempfile.TemporaryFile("w+") as sub_err, tempfile.TemporaryFile("w+") as pub_err:
        sub = subprocess.Popen(me + ["sub"], stdout=subprocess.PIPE, stderr=sub_err, text=True)
        pub = None
        try:
            if not select.select([sub.stdout], [], [], 15)[0] or sub.stdout.readline() != "ready\n":
                raise RuntimeError("subscriber not ready")
            pub = subprocess.Popen(me + ["pub"], stdout=subprocess.PIPE, stderr=pub_err, text=True)
            p_out = pub.communicate(timeout=TRIAL_TIMEOUT_S)[0]
            s_out = sub.communicate(timeout=10)[0]
            out = {**json.loads(s_out.splitlines()[-1]), **json.loads(p_out.splitlines()[-1])}
        except (RuntimeError, subprocess.TimeoutExpired, IndexError, ValueError) as exc:
            errs = []
            for name, f in (("sub", sub_err), ("pub", pub_err)):
                f.seek(0)
                errs.append(f"{name}: {f.read()[-1500:].strip()}")
            out = {"error": f"{type(exc).__name__}: {exc}; " + " | ".join(errs)}
        finally:
            for p in (pub, sub):
                if p is not None and p.poll() is None:
                    p.kill()
                    p.wait()
        for name, f in (("sub", sub_err), ("pub", pub_err)):
            f.seek(0)
            if text := f.read().strip():
                out.setdefault("stderr", []).append(f"{name}: {text[-500:]}")
    return out


def med(rows: list[dict], key: str):
    vals = [r[key] for r in rows if r.get(key) is not None]
    return statistics.median(vals) if vals else None


def fmt(v, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batches", default="256,1024,4096", help="transitions per batch")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--out", default=str(ROOT / "docs/benchmarks/zenoh_shm.md"))
    ap.add_argument("--child", choices=("sub", "pub"), help=argparse.SUPPRESS)
    ap.add_argument("--case", help=argparse.SUPPRESS)
    ap.add_argument("--size", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        (sub_main if a.child == "sub" else pub_main)(a.case, a.size, a.port)
        return 0
    import zenoh  # only for the default the page reports

    default_shm = json.loads(zenoh.Config().get_json("transport/shared_memory"))
    batches = [int(b) for b in a.batches.split(",")]
    cases = a.cases.split(",")
    load0, started = loadavg(), time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    rows: dict[tuple[str, int], list[dict]] = {}
    errors: list[str] = []
    for r in range(a.repeats):
        for b in batches:
            for case in cases:
                out = trial(case, b * BYTES_PER_TRANSITION)
                print(f"repeat {r + 1}: {case} b{b}: {json.dumps(out)}", flush=True)
                if "error" in out or "stderr" in out:
                    what = out.get("error") or out["stderr"]
                    errors.append(f"{case} b{b} repeat {r + 1}: {what}")
                if "error" not in out:
                    rows.setdefault((case, b), []).append(out)
    load1 = loadavg()
    cmd = "python bench/zenoh_shm.py" + "".join(
        f" --{k} {v}"
        for k, v in (("repeats", a.repeats), ("batches", a.batches), ("cases", a.cases))
        if v != ap.get_default(k)
    )
    lines = [
        "# Zenoh shared memory for local actors (bench/zenoh_shm.py)",
        "",
        f"Command: `{cmd}`. Started {started}; {platform.machine()} with {os.cpu_count()} "
        f"cores, Python {platform.python_version()}, two OS processes per trial on "
        f"127.0.0.1. Medians of {a.repeats} repeats, cases interleaved. " + load_note(load0, load1),
        "",
        f"Zenoh's default `transport/shared_memory` (actors get it; the learner turns it off): "
        f"`{json.dumps(default_shm)}`.",
        "",
        "| case | batch (payload) | msg/s | MB/s | MB/s vs router-today | pub CPU s/GB "
        "| sub CPU s/GB | latency p50 / p99 ms | received SHM-backed | sub RSS MB |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for b in batches:
        base = med(rows.get(("router-today", b), []), "mb_per_s")
        for case in cases:
            rs = rows.get((case, b), [])
            mb = med(rs, "mb_per_s")
            ratio = f"{mb / base:.2f}x" if mb and base else "n/a"
            lines.append(
                f"| {case} | {b} ({b * BYTES_PER_TRANSITION / 1e3:.0f} KB) "
                f"| {fmt(med(rs, 'msgs_per_s'), ',.0f')} | {fmt(mb, ',.0f')} | {ratio} "
                f"| {fmt(med(rs, 'pub_cpu_s_per_gb'), '.2f')} "
                f"| {fmt(med(rs, 'sub_cpu_s_per_gb'), '.2f')} "
                f"| {fmt(med(rs, 'lat_p50_ms'), '.2f')} / {fmt(med(rs, 'lat_p99_ms'), '.2f')} "
                f"| {fmt(med(rs, 'shm_share'), '.0%')} | {fmt(med(rs, 'sub_rss_mb'), '.0f')} |"
            )
    lines += ["", f"Trials that failed or wrote to stderr: {len(errors)}.", ""]
    lines += [f"- {e}" for e in errors[:20]]
    Path(a.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
