"""Soak: `gpp up` for --minutes with faults on a schedule; is everything flat and exact?

    python bench/soak.py [--minutes 10] [--actors 2] [--cycle-s 60] [--learner-every 2]

Runs `gpp up` as a user would (default problem, per-run credentials and ACL, recorder
on, a budget it does not reach) and, in every cycle of --cycle-s seconds:

- +5 s   SIGKILL of one actor (alternating; the launcher restarts it with back-off)
- +20 s  SIGSTOP of the other actor, SIGCONT 10 s later
- +40 s  a hostile burst: 300 malformed operator messages and a flood of 200 rewards of
         +10 from one sender (console identity: authenticated but misbehaving), 40
         forged transition batches (actor 0's identity: seq 2**62 on a real stream, rewards
         of 1.7e308, NaN durations, a key that differs from the payload's id), 20 of them
         each from a new publisher on a new forged actor id, and 20 liveliness tokens of
         forged actor ids (held until the next burst). Since per-actor identities, the
         router drops whatever actor 0's login puts on another actor's keys, so only the
         batches on actor 0's own key reach the learner's reject counters
- +50 s  in every --learner-every-th cycle: SIGKILL of the learner (`gpp up` restarts it
         with --resume; its RSS just before each kill is reported, one row per life)
- always one console reward (|value| <= 1) every 2 s, a human's pace

At the start (after a warm-up that includes the first checkpoint) and at the end it
records: batches sent (the actors' own stats, per actor epoch) and applied (the learner),
duplicates and gaps, rejections by reason, resident memory of the learner, the actors
and the recorder, and the checkpoint and recording sizes. It prints the table and writes
docs/benchmarks/soak.md. Not a test: the figures depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import msgpack  # noqa: E402
import numpy as np  # noqa: E402
import zenoh  # noqa: E402

from bench.machine import load_note, loadavg  # noqa: E402
from fleet_wire import codec  # noqa: E402
from fleet_wire import messages as m  # noqa: E402
from fleet_wire.access import apply, load  # noqa: E402
from fleet_wire.keys import Keys  # noqa: E402
from gpp.transitions import SCHEMA, Transitions  # noqa: E402

BLOCK = zenoh.CongestionControl.BLOCK


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def session(port: int, creds_path: Path) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    apply(conf, load(creds_path), router=False, prefix="")
    deadline = time.monotonic() + 60
    while True:
        try:
            return zenoh.open(conf)
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


# -- the fleet's processes ---------------------------------------------------------------------
def children(pid: int) -> dict[str, int]:
    """role name -> pid of the launcher's children (learner, actor 0.., recorder)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            if ppid != pid:
                continue
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        argv = [a.decode() for a in argv]
        if "learner" in argv:
            out["learner"] = int(d.name)
        elif "actor" in argv:
            out[f"actor {argv[argv.index('--id') + 1]}"] = int(d.name)
        elif "record" in argv:
            out["recorder"] = int(d.name)
    return out


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def size_mb(path: Path) -> float | None:
    try:
        return path.stat().st_size / 2**20
    except OSError:
        return None


# -- what the fleet says about itself ----------------------------------------------------------
class Watch:
    """The newest learner stats, and the newest sent_batches of every actor epoch."""

    def __init__(self, s: zenoh.Session, keys: Keys):
        self.lock = threading.Lock()
        self.learner: dict | None = None
        self.sent: dict[tuple[int, int], int] = {}  # (actor, epoch) -> sent_batches
        # (actor, epoch) -> newest resent / dropped_unacked (batches dropped on purpose)
        self.resent: dict[tuple[int, int], int] = {}
        self.dropped: dict[tuple[int, int], int] = {}
        self.sub = s.declare_subscriber(keys.stats_all, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        try:
            st = codec.decode_stats(sample.payload.to_bytes())
        except codec.WireError:
            return
        with self.lock:
            if st.role == "learner":
                self.learner = st.values
            elif st.role == "actor":
                tag = (int(st.ident), int(st["epoch"]))
                self.sent[tag] = max(self.sent.get(tag, 0), int(st["sent_batches"]))
                for name, into in (("resent", self.resent), ("dropped_unacked", self.dropped)):
                    v = st.values.get(name)
                    if isinstance(v, int):
                        into[tag] = max(into.get(tag, 0), v)

    def snapshot(self) -> tuple[dict, dict]:
        with self.lock:
            return dict(self.learner or {}), dict(self.sent)

    def actor_totals(self) -> tuple[int, int]:
        """(resent, dropped on purpose) summed over every actor epoch seen."""
        with self.lock:
            return sum(self.resent.values()), sum(self.dropped.values())


# -- hostile input -----------------------------------------------------------------------------
def rows(n: int, S: int, A: int) -> Transitions:  # noqa: N803
    return Transitions(**{k: np.zeros(n, dt) for k, dt in SCHEMA.items()})


def hostile_operator(rng: np.random.Generator, n: int) -> list[tuple[str, bytes]]:
    """Malformed control and human messages (each rejected by the decoders)."""
    out = []
    for i in range(n):
        pick = i % 6
        if pick == 0:
            out.append(("human/feedback", rng.bytes(int(rng.integers(1, 200)))))
        elif pick == 1:
            fb = codec.encode_feedback(m.Feedback(0, 1.0, 1, None, 1.0, i, "soak-bad"))
            msg = msgpack.unpackb(fb)
            msg["value"] = [math.nan, math.inf, 1.7e308][i % 3]
            out.append(("human/feedback", msgpack.packb(msg)))
        elif pick == 2:
            out.append(("control/autonomy", codec.encode_control(m.Autonomy(i, "soak-bad", w=2.0))))
        elif pick == 3:
            out.append(("control/stop", codec.encode_control(m.Pause(i, "soak-bad"))))
        elif pick == 4:
            adv = m.Advice(states=np.array([10**9]), values=np.array([1.0]), sender="soak-bad")
            out.append(("human/potential", codec.encode_advice(adv)))
        else:
            out.append(("control/pause", msgpack.packb({"schema": 2, "kind": "control",
                                                         "command": [], "seq": i})))  # fmt: skip
    return out


def forged_batches(learner: dict, S: int, A: int) -> list[tuple[int, bytes]]:  # noqa: N803
    """Transition batches an actor identity could forge; every one must be refused."""
    out = []
    info = (learner.get("actors") or {}).get("0", {})
    epoch = int(info.get("epoch", 0))
    none = np.zeros(0)
    for i in range(10):
        b = rows(4, S, A)
        out.append((0, codec.encode_transitions(m.TransitionBatch(0, epoch, 2**62 + i, b, 0, 0,
                                                                  none, none))))  # fmt: skip
        b = rows(4, S, A)
        b.r[:] = 1.7e308
        out.append((1, codec.encode_transitions(m.TransitionBatch(1, 0, 10**6 + i, b, 0, 0,
                                                                  none, none))))  # fmt: skip
        b = rows(4, S, A)
        b.k[:] = math.nan
        out.append((0, codec.encode_transitions(m.TransitionBatch(0, epoch, 10**7, b, 0, 0,
                                                                  none, none))))  # fmt: skip
        out.append((1, codec.encode_transitions(m.TransitionBatch(0, epoch, 2**62, rows(2, S, A),
                                                                  0, 0, none, none))))  # fmt: skip
    return out


# -- the run -----------------------------------------------------------------------------------
def measure(up_pid: int, folder: Path, watch: Watch) -> dict:
    kids = children(up_pid)
    learner, sent = watch.snapshot()
    resent, dropped = watch.actor_totals()
    return {
        "t": time.monotonic(),
        "load": loadavg(),
        "rss": {name: rss_mb(pid) for name, pid in sorted(kids.items())},
        "checkpoint_mb": size_mb(folder / "checkpoint.npz"),
        # Every file of the recording: the first and the rotated segments beside it.
        "recording_mb": sum(size_mb(f) or 0.0 for f in folder.glob("run*.rrd")),
        "recording_files": [
            f"{f.name} {size_mb(f) or 0.0:.2f} MB" for f in sorted(folder.glob("run*.rrd"))
        ],
        "episodes": learner.get("episodes"),
        "applied": learner.get("batches"),
        "sent": sum(sent.values()),
        "duplicates": learner.get("duplicates"),
        "gaps": learner.get("gaps"),
        "resent": resent,
        "dropped_unacked": dropped,
        "sender_dropped": learner.get("sender_dropped"),
        "zenoh_missed": dict(learner.get("zenoh_missed") or {}),
        "capped": dict(learner.get("capped") or {}),
        "rejected": dict(learner.get("rejected") or {}),
        "operator_rejected": dict((learner.get("operator") or {}).get("rejected") or {}),
        "operator_accepted": dict((learner.get("operator") or {}).get("accepted") or {}),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--actors", type=int, default=2)
    ap.add_argument("--cycle-s", type=float, default=60.0, help="fault schedule period")
    ap.add_argument(
        "--learner-every", type=int, default=2,
        help="SIGKILL the learner in every n-th cycle (0: never)",
    )  # fmt: skip
    ap.add_argument("--warmup-s", type=float, default=45.0, help="start figures after this")
    ap.add_argument(
        "--record-mb", type=float, default=None,
        help="gpp up --record-mb: the recording's disk budget (default gpp up's, 64 MB)",
    )  # fmt: skip
    ap.add_argument("--workdir", default=None, help="run folder (default: a temporary one)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "soak.md"))
    ap.add_argument(
        "problem",
        nargs="*",
        default=["vrp", "m=2"],
        help="problem and parameters for gpp up (default: vrp m=2; see docs/benchmarks/soak.md "
        "for why not the default problem)",
    )
    args = ap.parse_args()
    import tempfile

    work = Path(args.workdir or tempfile.mkdtemp(prefix="gpp-soak-"))
    folder = work / "run"
    port, run = free_port(), f"soak-{os.getpid()}"
    keys = Keys(run)
    cmd = [sys.executable, "-m", "cli", "up", "--run", run, "--port", str(port),
           "--actors", str(args.actors), "--checkpoint-dir", str(folder),
           "--summary", str(work / "learner.json"), "--episodes", str(10**9),
           *(["--record-mb", str(args.record_mb)] if args.record_mb else []),
           *args.problem]  # fmt: skip
    shown = "gpp up " + " ".join(cmd[4:])
    load0 = loadavg()
    log = open(work / "up.log", "w")
    # An existing PYTHONPATH is kept after ROOT (a profiling hook can ride along).
    extra = os.environ.get("PYTHONPATH")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT)] + ([extra] if extra else []))}
    up = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=work)
    print(f"soak: {shown}  (log {work / 'up.log'})", flush=True)
    sessions = []
    events: Counter[str] = Counter()
    try:
        access = folder / "access"
        deadline = time.monotonic() + 60
        while not (access / "console.json").exists():
            if up.poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"soak: gpp up did not start:\n{(work / 'up.log').read_text()}")
            time.sleep(0.2)
        observer = session(port, access / "observer.json")
        console = session(port, access / "console.json")
        forger = session(port, access / "actor0.json")  # actor 0's own identity
        sessions = [observer, console, forger]
        watch = Watch(observer, keys)
        while watch.snapshot()[0].get("batches", 0) < 1:
            if up.poll() is not None:
                raise SystemExit(f"soak: gpp up ended:\n{(work / 'up.log').read_text()[-3000:]}")
            time.sleep(0.5)
        from fleet_wire.adapters import fetch_latest

        reply = fetch_latest(observer, keys, timeout=5.0)
        S, A = reply.shape  # noqa: N806
        pubs: dict[str, zenoh.Publisher] = {}

        def put(s: zenoh.Session, key: str, payload: bytes) -> None:
            if key not in pubs:
                pubs[key] = s.declare_publisher(key, congestion_control=BLOCK)
            pubs[key].put(payload)

        rng = np.random.default_rng(0)
        t_start = time.monotonic()
        end = t_start + 60 * args.minutes
        first = None
        seq = 0
        next_reward = t_start
        stopped: tuple[int, float] | None = None
        lives: list[tuple[float, float | None]] = []  # (minute, learner RSS before its kill)
        tokens: list = []  # forged liveliness tokens held until the next burst
        done_at: set[tuple[int, str]] = set()
        while time.monotonic() < end:
            if up.poll() is not None:
                tail = (work / "up.log").read_text()[-3000:]
                raise SystemExit(f"soak: gpp up ended early:\n{tail}")
            now = time.monotonic()
            if first is None and now - t_start >= args.warmup_s:
                first = measure(up.pid, folder, watch)
                print(f"soak: start figures {json.dumps(first['rss'])}", flush=True)
            cycle, at = divmod(now - t_start, args.cycle_s)
            cycle = int(cycle)
            kids = children(up.pid)
            victim, other = f"actor {cycle % args.actors}", f"actor {(cycle + 1) % args.actors}"
            if at >= 5 and (cycle, "kill") not in done_at and victim in kids:
                done_at.add((cycle, "kill"))
                os.kill(kids[victim], signal.SIGKILL)
                events["SIGKILL actor"] += 1
            if at >= 20 and (cycle, "stop") not in done_at and other in kids:
                done_at.add((cycle, "stop"))
                os.kill(kids[other], signal.SIGSTOP)
                stopped = (kids[other], now + 10)
                events["SIGSTOP actor 10 s"] += 1
            if stopped is not None and now >= stopped[1]:
                try:
                    os.kill(stopped[0], signal.SIGCONT)
                except ProcessLookupError:
                    pass
                stopped = None
            if at >= 40 and (cycle, "burst") not in done_at:
                done_at.add((cycle, "burst"))
                for key, payload in hostile_operator(rng, 300):
                    put(console, f"{keys.prefix}/{key}", payload)
                events["malformed operator messages"] += 300
                for i in range(200):
                    fb = m.Feedback(0, 10.0, 1, None, 1.0, 10**6 * (cycle + 1) + i, "soak-flood")
                    put(console, keys.human("feedback"), codec.encode_feedback(fb))
                events["flood rewards (+10, one sender)"] += 200
                learner, _ = watch.snapshot()
                for actor, payload in forged_batches(learner, S, A):
                    put(forger, keys.transitions(actor), payload)
                    events["forged transition batches"] += 1
                # New publishers on new forged ids (payload id 0: refused as key_mismatch,
                # after the learner has noted the publisher), and forged liveliness tokens.
                base = 10**5 + 20 * cycle
                for i in range(20):
                    _, payload = forged_batches(learner, S, A)[3]
                    pub = forger.declare_publisher(keys.transitions(base + i),
                                                   congestion_control=BLOCK)  # fmt: skip
                    pub.put(payload)
                    pub.undeclare()
                events["forged batches from new publishers on new ids"] += 20
                for t in tokens:
                    t.undeclare()
                tokens = [forger.liveliness().declare_token(keys.alive("actor", base + i))
                          for i in range(20)]  # fmt: skip
                events["forged liveliness tokens"] += 20
            if (
                args.learner_every
                and cycle % args.learner_every == args.learner_every - 1
                and at >= 50
                and (cycle, "learner") not in done_at
                and "learner" in kids
            ):
                done_at.add((cycle, "learner"))
                lives.append(((now - t_start) / 60, rss_mb(kids["learner"])))
                os.kill(kids["learner"], signal.SIGKILL)
                events["SIGKILL learner (restarted with --resume)"] += 1
            if now >= next_reward:
                value = float(rng.uniform(-1, 1))
                fb = m.Feedback(0, value, 1, None, 1.0, seq, "soak-human")
                put(console, keys.human("feedback"), codec.encode_feedback(fb))
                seq += 1
                events["human rewards (|v| <= 1, every 2 s)"] += 1
                next_reward = now + 2.0
            time.sleep(0.2)
        if stopped is not None:
            os.kill(stopped[0], signal.SIGCONT)
        for t in tokens:
            t.undeclare()
        time.sleep(3.0)  # the last stats of every process
        last = measure(up.pid, folder, watch)
        lives.append(((time.monotonic() - t_start) / 60, last["rss"].get("learner")))
    finally:
        for s in sessions:
            try:
                s.close()
            except Exception:
                pass
        if up.poll() is None:
            os.kill(up.pid, signal.SIGTERM)
        try:
            code = up.wait(timeout=120)
        except subprocess.TimeoutExpired:
            os.kill(up.pid, signal.SIGKILL)
            code = up.wait()
        log.close()
    summary = json.loads((work / "learner.json").read_text())
    load1 = loadavg()
    report(args, shown, first, last, summary, events, code, load0, load1, work, lives)
    return 0


def _n(x) -> str:
    return "-" if x is None else f"{x:,}"


def _ratio(a, b) -> str:
    if a is None or b is None or not a:
        return "-"
    return f"{b / a:.2f}"


def report(args, shown, first, last, summary, events, code, load0, load1, work, lives) -> None:
    minutes = (last["t"] - first["t"]) / 60
    table = []
    flat_fail = []
    for name in sorted(set(first["rss"]) | set(last["rss"])):
        a, b = first["rss"].get(name), last["rss"].get(name)
        label = f"RSS {name} (MB)"
        if name == "learner" and len(lives) > 1:
            label += " (end: its last life, since the last kill)"
        table.append((label, a, b))
    table.append(("checkpoint.npz (MB)", first["checkpoint_mb"], last["checkpoint_mb"]))
    table.append(
        (
            "recording, every run*.rrd file (MB)",
            first["recording_mb"],
            last["recording_mb"],
        )
    )
    lines = ["| figure | start | end | end/start |", "|---|---|---|---|"]
    for label, a, b in table:
        fa = "-" if a is None else f"{a:,.1f}"
        fb = "-" if b is None else f"{b:,.1f}"
        r = _ratio(a, b)
        if r != "-" and float(r) > 1.10:
            flat_fail.append(f"{label}: {fa} -> {fb} ({r}x)")
        lines.append(f"| {label} | {fa} | {fb} | {r} |")
    counts = [
        ("episodes (learner)", "episodes"),
        ("batches sent (actors' stats, every epoch)", "sent"),
        ("batches applied (learner, carried across its restarts)", "applied"),
        ("re-sent by actors (unacknowledged, after a learner restart or a miss)", "resent"),
        ("dropped on purpose from actors' re-send buffers (full; `dropped_unacked`)",
         "dropped_unacked"),
        ("written off by the learner as dropped by the sender (`sender_dropped`)",
         "sender_dropped"),
        ("repeats refused by de-duplication (received again, not applied)", "duplicates"),
        ("gaps (seqs below an applied one never applied)", "gaps"),
    ]  # fmt: skip
    for label, key in counts:
        lines.append(f"| {label} | {_n(first[key])} | {_n(last[key])} | |")
    life_lines = ["| life | ended at (min) | RSS just before (MB) |", "|---|---|---|"]
    for n, (t, mb) in enumerate(lives, 1):
        end = "SIGKILL" if n < len(lives) else "end of soak"
        life_lines.append(f"| {n} ({end}) | {t:.1f} | {'-' if mb is None else f'{mb:,.1f}'} |")
    rej = Counter(last["rejected"])
    rej.subtract(first["rejected"])
    # Operator counters are not checkpointed: after a learner restart they are its last
    # life's, so they are shown as they are then rather than as a difference.
    orej, oacc = Counter(last["operator_rejected"]), Counter(last["operator_accepted"])
    if len(lives) == 1:
        orej.subtract(first["operator_rejected"])
        oacc.subtract(first["operator_accepted"])
    final = {
        k: summary.get(k)
        for k in (
            "episodes", "batches", "duplicates", "gaps", "sender_dropped", "after_end",
            "zenoh_missed", "capped",
        )
    }  # fmt: skip
    kills = (
        f"; every {args.learner_every} cycles (at +50 s of the last), SIGKILL of the learner "
        "(the launcher restarts it with --resume)"
        if args.learner_every
        else ""
    )
    rec_arg = f" --record-mb {args.record_mb:g}" if args.record_mb else ""
    files = (
        f"Recording files at the start: {', '.join(first['recording_files']) or 'none'}; at "
        f"the end: {', '.join(last['recording_files']) or 'none'} (the budget, "
        f"{args.record_mb or 64:g} MB, is kept by rotation: operator_console/series.Segments)."
    )
    text = f"""# Soak: `gpp up` for {args.minutes:g} minutes with faults on a schedule

Command (bench/soak.py, {time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}):

    python bench/soak.py --minutes {args.minutes:g} --actors {args.actors} \\
        --cycle-s {args.cycle_s:g} --learner-every {args.learner_every} \\
        --warmup-s {args.warmup_s:g}{rec_arg} {" ".join(args.problem)}

which runs `{shown}` (per-run credentials and ACL, recorder on) and,
every {args.cycle_s:g} s: SIGKILL of one actor (alternating; the launcher restarts it),
SIGSTOP of the other for 10 s, and a hostile burst (300 malformed operator messages and
200 rewards of +10 from one console sender, as the console identity; 40 forged
transition batches as actor 0's identity (the router drops those on other actors' keys,
so the learner counts only those on actor 0's own key): seq 2**62, rewards 1.7e308, NaN durations,
key/payload id mismatch; 20 more from a new publisher each on new forged actor ids; 20
liveliness tokens of forged actor ids){kills}; throughout, one console reward (|v| <= 1)
every 2 s.
{load_note(load0, load1)}

Why `vrp m=2` and not the default problem (vrp 2x3, 250,000 states x 16 actions): on
this machine at load 16-18 the default problem's fleet did not start in 2 minutes. Each
`policy/latest` reply is the whole 32 MB table; encoding and sending one took longer than
the 1 s the actors and the recorder wait for it, so they asked again, and the learner's
loop spent its time answering queries whose askers had given up (py-spy: in
`SnapshotDiffer.reply` and `encode_snapshot`, called from `_serve_queries`); the actors
gave up after 30 s and were restarted, three times (seen in an earlier soak run on this
machine; not retried here).

Events injected: {", ".join(f"{k}: {v:,}" for k, v in events.items())}.

Figures at the start (after {args.warmup_s:g} s of warm-up, the first checkpoint
included) and at the end, {minutes:.1f} minutes later:

{chr(10).join(lines)}

{files}

The learner's resident memory at the end of each of its lives (minutes since the schedule
started):

{chr(10).join(life_lines)}

Rejections in between (learner, by reason): batches {dict(+rej) or "{}"}; operator
messages{" (the learner's last life)" if len(lives) > 1 else ""} {dict(+orej) or "{}"};
operator messages accepted {dict(+oacc) or "{}"}.
Refused or forgotten by the learner's caps (whole run): {last["capped"] or "{}"}.
Zenoh misses (whole run, per actor): {last["zenoh_missed"] or "{}"}.

The learner's own summary after `gpp up` stopped (exit code {code}): {json.dumps(final)}.
"""
    sent, applied = last["sent"], last["applied"]
    verdict = []
    verdict.append(
        f"Sent {sent:,} and applied {applied:,} batches, {last['gaps']} gaps, "
        f"{last['sender_dropped']} written off as dropped by the sender. The "
        f"{last['dropped_unacked']:,} batches the actors dropped from full re-send buffers had "
        "been sent; they were lost only where a learner kill came before the checkpoint that "
        "holds them, and then the learner writes them off as `sender_dropped`. The actors' "
        "figure is the newest stats of each actor epoch (every 0.5 s), so an epoch ended by "
        "SIGKILL is short by what it "
        "sent after its last stats, and what a SIGKILLed actor had not yet had acknowledged "
        "died with it (it is neither a gap nor applied). The learner's repeats "
        f"({last['duplicates']:,}) were received again (re-sent after a learner restart, or "
        "by Zenoh's recovery) and refused, not applied: the tracker applies each (actor, "
        "epoch, seq) once, and after a learner restart it is the checkpoint's tracker, "
        "restored with the table it belongs to."
    )
    if flat_fail:
        verdict.append("**Not flat within 10%:** " + "; ".join(flat_fail) + ".")
    else:
        verdict.append("Memory, checkpoint and recording stayed within 10% of their start.")
    text += "\n" + "\n\n".join(verdict) + f"\n\nRun folder and log: {work} (not kept).\n"
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    sys.exit(main())
