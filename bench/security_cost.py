"""What authentication plus the fleet's ACL cost, measured side by side in one run.

    python bench/security_cost.py [--episodes 200000] [--repeats 3] [--messages 100000]

1. The default problem as `gpp up` runs it: a learner (embedded router on 127.0.0.1) and
   2 actors as real OS processes, once with per-run credentials and the ACL
   (fleet_wire.access, what `gpp up` does by default) and once without (`--insecure`),
   alternating which goes first in each repeat. Reported: the learner's transitions/s
   (first to last applied batch), medians over repeats.
2. Small messages, where per-message cost dominates: 32-byte reliable, blocking puts from
   an actor-identity client to a learner-identity subscriber through a router in this
   process, on a transitions key, with and without auth + ACL.

Writes docs/benchmarks/security.md. Not a test: numbers depend on the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fleet_wire.access import generate, load  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fleet(episodes: int, secure: bool, actors: int = 2) -> float:
    port, run = free_port(), "bench"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    gpp = [sys.executable, "-m", "cli"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cred = {}
        if secure:
            access = generate(tmp, run, range(actors))  # as `gpp up`: one identity per actor
            cred = {p.stem: ["--credentials", str(p)] for p in access.glob("*.json")}
        learner = subprocess.Popen(
            [*gpp, "learner", "--run", run, "--listen", f"tcp/127.0.0.1:{port}", "--quiet"]
            + ["--no-checkpoint", "--episodes", str(episodes), "--summary", str(tmp / "l.json")]
            + cred.get("learner", []),
            env=env,
            stdout=subprocess.DEVNULL,
        )
        procs = [
            subprocess.Popen(
                [*gpp, "actor", "--run", run, "--id", str(i), "--connect", f"tcp/127.0.0.1:{port}"]
                + cred.get(f"actor{i}", []),
                env=env,
                stdout=subprocess.DEVNULL,
            )
            for i in range(actors)
        ]
        try:
            learner.wait(timeout=600)
            for p in procs:  # their numbers are not used: do not wait out their timeouts
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    pass
        finally:
            for p in [*procs, learner]:
                if p.poll() is None:
                    p.kill()
                    p.wait()
        return json.loads((tmp / "l.json").read_text())["transitions_per_s"]


def small_messages(n: int, secure: bool, actor: str = "actor0") -> float:
    """32-byte puts on transitions/0 through a router, published as ``actor``: actor 0's
    own identity (as `gpp up`) or ``actor``, deploy/'s shared one."""
    import zenoh

    from fleet_wire.access import apply

    port, prefix = free_port(), "gpp/bench"
    with tempfile.TemporaryDirectory() as tmp:
        access = generate(Path(tmp), "bench", None if actor == "actor" else [0])

        def conf(mode: str, role: str) -> zenoh.Config:
            c = zenoh.Config()
            c.insert_json5("mode", json.dumps(mode))
            key = "listen/endpoints" if mode == "router" else "connect/endpoints"
            c.insert_json5(key, json.dumps([f"tcp/127.0.0.1:{port}"]))
            c.insert_json5("scouting/multicast/enabled", "false")
            if secure:
                apply(c, load(access / f"{role}.json"), router=mode == "router", prefix=prefix)
            return c

        router = zenoh.open(conf("router", "learner"))
        sub_s, pub_s = zenoh.open(conf("client", "learner")), zenoh.open(conf("client", actor))
        got = [0]
        done = __import__("threading").Event()

        def on(_sample) -> None:
            got[0] += 1
            if got[0] == n:
                done.set()

        key = f"{prefix}/transitions/0"
        sub = sub_s.declare_subscriber(key, on)
        pub = pub_s.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )
        while got[0] == 0:  # until the subscription has reached the publisher
            pub.put(b"x" * 32)
            time.sleep(0.01)
        got[0] = 0
        t0 = time.perf_counter()
        for _ in range(n):
            pub.put(b"x" * 32)
        done.wait(60)
        rate = got[0] / (time.perf_counter() - t0)
        pub.undeclare()
        sub.undeclare()
        for s in (pub_s, sub_s, router):
            s.close()
        return rate


def actor_acl(n: int, repeats: int) -> int:
    """Whether one identity per actor (exact keys per subject) costs more per message than
    deploy/'s shared identity (wildcard keys): the three back to back, order rotated."""
    kinds = {"per-actor": (True, "actor0"), "shared": (True, "actor"), "none": (False, "actor0")}
    runs: dict[str, list[float]] = {k: [] for k in kinds}
    names = list(kinds)
    for i in range(repeats):
        for k in names[i % 3 :] + names[: i % 3]:
            secure, actor = kinds[k]
            runs[k].append(small_messages(n, secure, actor))
            print(k, f"{runs[k][-1]:,.0f}", flush=True)
    med = {k: statistics.median(v) for k, v in runs.items()}
    pairs = sorted(a / b for a, b in zip(runs["per-actor"], runs["shared"], strict=True))
    print("medians (messages/s): " + ", ".join(f"{k} {v:,.0f}" for k, v in med.items()))
    print(
        f"per-actor / shared: medians {100 * med['per-actor'] / med['shared']:.0f}%, paired "
        f"{100 * statistics.median(pairs):.0f}% [{100 * pairs[0]:.0f}%, {100 * pairs[-1]:.0f}%]"
    )
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=200_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--messages", type=int, default=100_000)
    ap.add_argument("--out", default=str(ROOT / "docs/benchmarks/security.md"))
    ap.add_argument(
        "--actor-acl",
        action="store_true",
        help="only small messages: per-actor identity vs the shared one vs none (prints)",
    )
    args = ap.parse_args()
    if args.actor_acl:
        return actor_acl(args.messages, args.repeats)
    runs: dict[str, list[float]] = {"fleet on": [], "fleet off": [], "msg on": [], "msg off": []}
    for i in range(args.repeats):
        for secure in (i % 2 == 0, i % 2 == 1):  # alternate the order: drift hits both
            tag = "on" if secure else "off"
            runs[f"fleet {tag}"].append(fleet(args.episodes, secure))
            runs[f"msg {tag}"].append(small_messages(args.messages, secure))
            print(tag, runs[f"fleet {tag}"][-1], runs[f"msg {tag}"][-1], flush=True)
    med = {k: statistics.median(v) for k, v in runs.items()}
    cmd = "python bench/security_cost.py"
    if (args.episodes, args.repeats, args.messages) != (200_000, 3, 100_000):
        cmd += f" --episodes {args.episodes} --repeats {args.repeats} --messages {args.messages}"
    rows = [
        ("default problem, learner + 2 actors: transitions/s", "fleet"),
        ("32-byte messages through the router: messages/s", "msg"),
    ]
    lines = [
        "# Cost of authentication and access control (bench/security_cost.py)",
        "",
        f"Command: `{cmd}`. Medians of {args.repeats} repeats, secure and insecure "
        f"alternating, on {platform.machine()} with {os.cpu_count()} cores shared by every "
        "process (and by whatever else ran on the machine). Secure = what `gpp up` does by "
        "default: user/password login for every client and the least-privilege ACL of "
        "fleet_wire/access.py on the learner's embedded router; insecure = `gpp up "
        "--insecure`.",
        "",
        "| measurement | secure | insecure | secure / insecure |",
        "|---|---:|---:|---:|",
    ]
    lines[-2:] = [
        "| measurement | secure | insecure | secure / insecure (medians) | paired ratios, "
        "median [min, max] |",
        "|---|---:|---:|---:|---:|",
    ]
    for label, k in rows:
        on, off = med[f"{k} on"], med[f"{k} off"]
        # Each repeat measures both back to back: their ratio cancels slow drift in load.
        pairs = sorted(a / b for a, b in zip(runs[f"{k} on"], runs[f"{k} off"], strict=True))
        lines.append(
            f"| {label} | {on:,.0f} | {off:,.0f} | {100 * on / off:.0f}% | "
            f"{100 * statistics.median(pairs):.0f}% [{100 * pairs[0]:.0f}%, "
            f"{100 * pairs[-1]:.0f}%] |"
        )
    lines += [
        "",
        "All runs: "
        + "; ".join(f"{k}: {', '.join(f'{x:,.0f}' for x in v)}" for k, v in runs.items())
        + ".",
        "",
        "The ACL is checked per message at the router (on the way in with the sender's "
        "identity, on the way out with the receiver's), so its cost is per message, and "
        "the fleet sends transitions in batches (1,024 per message by default); the login "
        "itself costs only at connect time. Compare the spread of the single runs above "
        "with the difference of the medians before reading much into a few percent.",
        "",
    ]
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
