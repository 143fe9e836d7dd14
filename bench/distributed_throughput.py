"""Distributed vs in-process throughput, scaling with actors, snapshot adoption on large
tables and time to greedy parity, measured side by side in one run.

    python bench/distributed_throughput.py [--problems vrp,mdp,taxi,agent] [--actors 1,2,4]
        [--repeats 3] [--scale 1.0] [--prefill 4000000,10000000] [--parity 3] [--out FILE]

Scaling (per problem): the single-process trainer (``gpp.train.train``), then a learner
with each number of actors as real OS processes over Zenoh on 127.0.0.1 (the learner's
embedded router), one after the other within each repeat. Reported, as medians over
repeats: transitions/s applied by the learner (first to last applied batch; in-process:
all transitions over the training wall time), its ratio to the in-process figure, the
learner's idle share, bytes on the wire per transition, and snapshot latency from learner
publish to actor adoption (p50 over the actors' medians, p99 over all their adoptions).

Adoption on large tables (``--prefill``): 2 actors while the learner's table starts with N
stored entries (bench/prefilled_learner.py): vrp 2x3 (250,000 states x 16 actions, dense)
and vrp 2x4 (9,765,625 states x 25 actions, sparse).

Time to greedy parity (``--parity R``): `gpp up` on vrp 2x3 with 2 actors, R times; wall
seconds from launching `gpp up` to the first progress line whose policy test (the
learner's, every 5 s on 100 fixed episodes) shows the learned policy better than greedy,
or, for a run that reaches its episode budget before such a line, to the final policy
test's `learned` row if that beats greedy.

Writes docs/benchmarks/distributed.md. Not a test: numbers depend on the machine (this one
has os.cpu_count() cores, shared by all processes and by other work: see the load line).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shlex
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

from bench.machine import load_note, loadavg  # noqa: E402
from gpp import kernels  # noqa: E402
from gpp.config import run_defaults  # noqa: E402
from gpp.train import make_config, make_problem, train  # noqa: E402

# Every problem runs the vrp preset's learning settings (smdp_q, batch 1024) so the rows
# compare the machinery, not the learners; episodes per measurement give each about the
# same number of transitions at the speeds measured here.
PROBLEMS = {
    "vrp": ("vrp 2x3 (closed-form SMDP)", "vrp", [], 400_000),
    "mdp": ("vrp 2x3, MDP view (primitive steps)", "vrp", ["view=mdp"], 40_000),
    # The plain joint view, as measured on 2026-12-15: the taxi preset's reference=route
    # (a learner-side choice for rollout_pi) would add its route plan to every greedy step.
    "taxi": ("taxi (stepped options)", "taxi", ["greedy_first=false", "reference=greedy"], 8_000),
    # The coarse view as measured (658,464 states, dense): the preset's order view since
    # 2026-12-24 has 87.6M states and needs the sparse table.
    "agent": (
        "vrp-agent 4x6 (agent-centric, largest)",
        "vrp-agent",
        ["n=4", "m=6", "features=coarse"],
        150_000,
    ),  # fmt: skip
}
PREFILL = {  # rows of the adoption table: (label, problem args, table)
    4_000_000: ("vrp 2x3, 250,000 states x 16 (dense, every entry)", ["vrp"]),
    10_000_000: ("vrp 2x4, 9,765,625 states x 25 (sparse)", ["vrp", "m=4", "--table", "sparse"]),
}
# smdp_q on every problem (--batch B replaces the 1024); the actors act on the behaviour
# policy, whatever a preset's lookahead_follow says, and the table is the default backend.
LEARN = ["--learner", "smdp_q", "--batch", "1024", "--lookahead-follow", "lookahead"]
LEARN += ["--table", "auto"]


def behaviour(problem: str) -> str:
    """The preset's behaviour policy, or egreedy where the preset runs rollout_pi's
    lookahead (taxi, vrp-agent since 2026-12-19), which smdp_q cannot use."""
    policy = run_defaults(problem).get("policy", "egreedy")
    return "egreedy" if policy == "lookahead" else policy


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def overrides(args: list[str]) -> dict:
    return dict(a.split("=", 1) for a in args)


def in_process(problem: str, extra: list[str], episodes: int) -> dict[str, float]:
    d = run_defaults(problem)
    cfg = make_config(
        {
            **d,
            "learner": "smdp_q",
            "lookahead_follow": "lookahead",
            "table": "auto",
            "batch": int(LEARN[LEARN.index("--batch") + 1]),
            "policy": behaviour(problem),
            "episodes": episodes,
            "overrides": {**d.get("overrides", {}), **overrides(extra)},
        }
    )
    problem_ = make_problem(cfg.problem, cfg.overrides)
    # The distributed rows time first to last applied batch, after the actors loaded the
    # compiled kernels; loading them (about 1 s) is kept out of this row's time too.
    kernels.warm()
    t0 = time.perf_counter()
    result = train(cfg, problem=problem_)
    wall = time.perf_counter() - t0
    n = result.learner.total_updates  # smdp_q: one Q update per transition
    return {"transitions_per_s": n / wall, "updates_per_s": result.updates_per_second}


def _agg(f, rows: list[dict], key: str) -> float | None:
    """``f`` of the rows' ``key`` where it is not None (None when none has it)."""
    vals = [x[key] for x in rows if x.get(key) is not None]
    return f(vals) if vals else None


ACTOR_ARGS: list[str] = []  # every actor's extra flags (--max-inflight)


def distributed(
    problem_args: list[str], episodes: int, actors: int, prefill: int = 0
) -> dict[str, float]:
    port, run = free_port(), f"bench{actors}"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    gpp = [sys.executable, "-m", "cli"]
    head = [sys.executable, str(ROOT / "bench/prefilled_learner.py"), "--prefill", str(prefill)]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        learner = subprocess.Popen(
            [*(head if prefill else gpp), "learner", "--run", run]
            + ["--listen", f"tcp/127.0.0.1:{port}", "--quiet", "--no-checkpoint"]
            + ["--episodes", str(episodes), "--summary", str(tmp / "l.json"), *LEARN]
            + ["--policy", behaviour(problem_args[0])]
            + problem_args,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=open(tmp / "l.err", "w"),
        )
        procs = [
            subprocess.Popen(
                [*gpp, "actor", "--run", run, "--id", str(i)]
                # A prefilled learner opens its router only after filling its table.
                + (["--wait-s", "120"] if prefill else [])
                + ["--connect", f"tcp/127.0.0.1:{port}", "--summary", str(tmp / f"a{i}.json")]
                + ACTOR_ARGS,
                env=env,
                stdout=subprocess.DEVNULL,
            )
            for i in range(actors)
        ]
        try:
            learner.wait(timeout=1800)
            for p in procs:
                try:
                    p.wait(timeout=90)
                except subprocess.TimeoutExpired:
                    print(
                        f"bench: actor {p.args[5]} still running 90 s after the learner "
                        "ended; killed (its summary is missing)",
                        flush=True,
                    )
        finally:
            for p in [*procs, learner]:
                if p.poll() is None:
                    p.kill()
                    p.wait()
        try:
            s = json.loads((tmp / "l.json").read_text())
        except OSError:
            sys.exit("learner failed:\n" + (tmp / "l.err").read_text()[-3000:])
        a = [
            json.loads((tmp / f"a{i}.json").read_text())
            for i in range(actors)
            if (tmp / f"a{i}.json").is_file()
        ]
        warnings = [x for x in (tmp / "l.err").read_text().splitlines() if "warning" in x]
    sent = sum(x["sent_transitions"] for x in a)
    return {
        "transitions_per_s": s["transitions_per_s"],
        "updates_per_s": s["updates_per_s"],
        "bytes_per_transition": sum(x["sent_bytes"] for x in a) / max(sent, 1),
        "idle_share": s.get("idle_share"),
        "adopt_p50_ms": statistics.median(x["adoption_ms_p50"] or 0 for x in a),
        "adopt_p99_ms": max(x["adoption_ms_p99"] or 0 for x in a),
        # Links (the steady state) apart from keyframes (a join's or a resync's decode).
        "link_p50_ms": _agg(statistics.median, a, "link_adoption_ms_p50"),
        "link_p99_ms": _agg(max, a, "link_adoption_ms_p99"),
        # Links published once the actor held a table, and the ones that were queued
        # behind the decode of the keyframe it joined (or resynchronised) with.
        "settled_p50_ms": _agg(statistics.median, a, "settled_link_adoption_ms_p50"),
        "settled_p99_ms": _agg(max, a, "settled_link_adoption_ms_p99"),
        "links_behind_keyframe": sum(x.get("links_behind_keyframe", 0) for x in a),
        "keyframe_max_ms": _agg(max, a, "keyframe_adoption_ms_max"),
        "keyframes": s.get("snapshots_full"),
        "links": s.get("snapshots_delta"),
        "missed_links": sum(x.get("missed_links", 0) for x in a),
        "largest_snapshot_mib": (s.get("snapshot_largest_bytes") or 0) / 2**20,
        "warnings": warnings[:2],
        # Where the slowest adoptions went: the actor's own loop gap, its blocked puts.
        "poll_gap_ms_slowest": max((x.get("poll_gap_ms_slowest") or 0) for x in a),
        "put_ms_p99": max((x.get("put_ms_p99") or 0) for x in a),
        # The in-flight window: seconds the actors waited for acks instead of a put.
        "window_wait_s": sum(x.get("window_wait_s") or 0 for x in a),
    }


PROGRESS = re.compile(r"vs greedy ([+-][0-9.]+)%")
# The final policy test's row for the learned policy: its last column is "vs greedy".
FINAL_ROW = re.compile(r"^learned\s.*\s([+-][0-9.]+)%$")


def parity(timeout_s: float = 120.0, batch: int = 1024) -> dict[str, float | None]:
    """Seconds from launching `gpp up` (vrp 2x3, 2 actors) to the first progress line
    whose policy test beats greedy; the run is stopped (SIGTERM to its pid) then."""
    port = free_port()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.monotonic()
        up = subprocess.Popen(
            [sys.executable, "-m", "cli", "up", "vrp", "--insecure", "--no-record"]
            + ["--port", str(port), "--run", "parity", "--checkpoint-dir", tmp]
            + (["--batch", str(batch)] if batch != 1024 else [])
            + ACTOR_ARGS,  # gpp up passes --max-inflight on to its actors
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        found, first_gap = None, None
        try:
            for line in up.stdout:
                # Since the compiled kernels the main job's 1M episodes can end before the
                # learner's first periodic test: then the final test is the first verdict.
                m = PROGRESS.search(line) or FINAL_ROW.search(line.rstrip())
                if m and first_gap is None:
                    first_gap = float(m.group(1))
                if m and float(m.group(1)) < 0:
                    found = (time.monotonic() - t0, float(m.group(1)))
                    break
                if time.monotonic() - t0 > timeout_s:
                    break
        finally:
            up.send_signal(signal.SIGTERM)
            try:
                up.wait(timeout=30)
            except subprocess.TimeoutExpired:
                up.kill()
                up.wait()
    return {
        "parity_s": None if found is None else found[0],
        "gap_pct": None if found is None else found[1],
    }


LOG_LINE = re.compile(r"^repeat (\d+): (\w+)(?: ([0-9,]+))?: (\{.*\})$")


def from_log(text: str) -> tuple[dict, int]:
    """The rows of the repeats a run printed, and how many repeats it completed."""
    rows: dict[tuple[str, str], list[dict]] = {}
    done = 0
    for line in text.splitlines():
        if line.startswith("repeat ") and ": parity " in line:
            r = int(line.split()[1].rstrip(":"))
            d = line.split(": parity ", 1)[1].replace("None", "null").replace("'", '"')
            rows.setdefault(("parity", "up"), []).append(json.loads(d))
            continue
        m = LOG_LINE.match(line)
        if not m:
            continue
        r, what, n, d = int(m.group(1)), m.group(2), m.group(3), json.loads(m.group(4))
        done = max(done, r)
        if what == "prefill":
            rows.setdefault(("prefill", n.replace(",", "")), []).append(d)
        else:
            for run, v in d.items():
                rows.setdefault((what, run), []).append(v)
    # Only repeats that ran every problem count (the last may have been cut short).
    return rows, done


def med(rows: list[dict], key: str) -> float | None:
    return _agg(statistics.median, rows, key)


def fmt(v, spec: str, unit: str = "") -> str:
    return "-" if v is None else f"{v:{spec}}{unit}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", default="vrp,mdp,taxi,agent")
    ap.add_argument("--actors", default="1,2,4")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--scale", type=float, default=1.0, help="episodes x this")
    ap.add_argument("--prefill", default="4000000,10000000", help="stored entries ('' none)")
    ap.add_argument("--prefill-episodes", type=int, default=150_000)
    ap.add_argument("--parity", type=int, default=3, help="gpp up runs (0: none)")
    ap.add_argument(
        "--batch",
        type=int,
        default=1024,
        help="episodes per actor step (B) of every run, in-process and fleet (default: the "
        "vrp preset's 1024; the parity probe's `gpp up` too)",
    )
    ap.add_argument(
        "--max-inflight",
        type=int,
        default=None,
        help="every actor's in-flight window (gpp actor --max-inflight; default: its own)",
    )
    ap.add_argument("--out", default=str(ROOT / "docs/benchmarks/distributed.md"))
    ap.add_argument(
        "--from-log",
        default=None,
        help="render the repeats a run printed (its stdout) instead of measuring; with "
        "--loads 'START|END' and --started 'YYYY-MM-DD HH:MM UTC'",
    )
    ap.add_argument("--loads", default="n/a|n/a")
    ap.add_argument("--started", default="")
    args = ap.parse_args()
    LEARN[LEARN.index("--batch") + 1] = str(args.batch)
    if args.max_inflight is not None:
        ACTOR_ARGS[:] = ["--max-inflight", str(args.max_inflight)]
    problems = [p for p in args.problems.split(",") if p]
    counts = [int(x) for x in args.actors.split(",") if x]
    prefills = [int(float(x)) for x in args.prefill.split(",") if x]
    rows: dict[tuple[str, str], list[dict]] = {}
    load0 = loadavg()
    t_start = time.time()
    if args.from_log:
        rows, done = from_log(Path(args.from_log).read_text())
        args.repeats = 0  # nothing to measure
        load0, load1 = args.loads.split("|")
    for r in range(args.repeats):
        for p in problems:
            label, name, extra, episodes = PROBLEMS[p]
            episodes = max(1, int(episodes * args.scale))
            rows.setdefault((p, "in-process"), []).append(in_process(name, extra, episodes))
            for k in counts:
                out = distributed([name, *extra], episodes, k)
                rows.setdefault((p, f"{k} actor{'s' if k > 1 else ''}"), []).append(out)
            print(
                f"repeat {r + 1}: {p}: "
                + json.dumps({k[1]: v[-1] for k, v in rows.items() if k[0] == p}, default=str),
                flush=True,
            )
        for n in prefills:
            out = distributed(PREFILL[n][1], int(args.prefill_episodes * args.scale), 2, n)
            rows.setdefault(("prefill", str(n)), []).append(out)
            print(f"repeat {r + 1}: prefill {n:,}: {json.dumps(out, default=str)}", flush=True)
        if r < args.parity:
            rows.setdefault(("parity", "up"), []).append(parity(batch=args.batch))
            print(f"repeat {r + 1}: parity {rows[('parity', 'up')][-1]}", flush=True)
    if not args.from_log:
        load1, done = loadavg(), args.repeats
    problems = [p for p in problems if (p, "in-process") in rows]
    prefills = [n for n in prefills if ("prefill", str(n)) in rows]
    when = args.started or time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(t_start))
    minutes = "" if args.from_log else f", {(time.time() - t_start) / 60:.0f} minutes"
    args.repeats = done
    cmd = (
        f"python bench/distributed_throughput.py --problems {shlex.quote(args.problems)} --actors "
        f"{args.actors} --repeats {args.repeats} --scale {args.scale:g} --prefill "
        f"'{args.prefill}' --prefill-episodes {args.prefill_episodes} --parity {args.parity}"
        + (f" --batch {args.batch}" if args.batch != 1024 else "")
        + (f" --max-inflight {args.max_inflight}" if args.max_inflight is not None else "")
    )
    lines = [
        "# Distributed throughput (bench/distributed_throughput.py)",
        "",
        f"Medians of {args.repeats} repeats measured side by side in one run on "
        f"{platform.machine()} with {os.cpu_count()} cores (learner, actors and the in-process "
        f"trainer share them, with other work on the machine). Started {when}{minutes}. "
        f"Command: `{cmd}`"
        + (" (rendered from its output with --from-log)." if args.from_log else "."),
        "",
        load_note(load0, load1),
        "",
        f"Every problem runs smdp_q with B = {args.batch:,}"
        + (" (the vrp preset's learner and batch)" if args.batch == 1024 else " episodes per step")
        + " and its own behaviour policy (vrp: pi3; taxi, vrp-agent: egreedy).",
        "",
        "## Scaling with actors",
        "",
        "| problem | run | transitions/s | vs in-process | learner idle | bytes/transition "
        "| adoption p50 / p99 ms | slowest 1%: poll gap / put p99 ms | keyframes / links "
        "| missed links |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for p in problems:
        label, _, _, episodes = PROBLEMS[p]
        base = med(rows[(p, "in-process")], "transitions_per_s")
        for (q, run), rs in rows.items():
            if q != p:
                continue
            tps = med(rs, "transitions_per_s")
            idle = med(rs, "idle_share")
            kf, ln = med(rs, "keyframes"), med(rs, "links")
            lines.append(
                f"| {label}, {int(episodes * args.scale):,} episodes | {run} | {tps:,.0f} | "
                f"{100 * tps / base:.0f}% | {fmt(idle and 100 * idle, '.0f', '%')} | "
                f"{fmt(med(rs, 'bytes_per_transition'), '.1f')} | "
                + (
                    f"{med(rs, 'adopt_p50_ms'):.1f} / {med(rs, 'adopt_p99_ms'):.1f} | "
                    f"{fmt(med(rs, 'poll_gap_ms_slowest'), '.0f')} / "
                    f"{fmt(med(rs, 'put_ms_p99'), '.0f')} | "
                    f"{kf:.0f} / {ln:,.0f} | {med(rs, 'missed_links'):.0f} |"
                    if run != "in-process"
                    else "- | - | - | - |"
                )
            )
    if prefills:
        lines += [
            "",
            "## Snapshot adoption on large tables (2 actors)",
            "",
            f"The learner's table starts with the stored entries shown "
            f"(bench/prefilled_learner.py), then {int(args.prefill_episodes * args.scale):,} "
            "episodes are learned.",
            "",
            "| table | stored entries | transitions/s | adoption p50 / p99 ms | links only: "
            "p50 / p99 ms | links published after the join: p50 / p99 ms (links behind the "
            "join's keyframe) | keyframe adoption ms (slowest) | largest snapshot MiB | "
            "keyframes / links | missed links | learner warning |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
        ]
        for n in prefills:
            rs = rows[("prefill", str(n))]
            warn = next((w for x in rs for w in x["warnings"]), "")
            lines.append(
                f"| {PREFILL[n][0]} | {n:,} | {med(rs, 'transitions_per_s'):,.0f} | "
                f"{med(rs, 'adopt_p50_ms'):.1f} / {med(rs, 'adopt_p99_ms'):.1f} | "
                f"{fmt(med(rs, 'link_p50_ms'), '.1f')} / {fmt(med(rs, 'link_p99_ms'), '.1f')} | "
                f"{fmt(med(rs, 'settled_p50_ms'), '.1f')} / "
                f"{fmt(med(rs, 'settled_p99_ms'), '.1f')} "
                f"({fmt(med(rs, 'links_behind_keyframe'), '.0f')}) | "
                f"{fmt(med(rs, 'keyframe_max_ms'), ',.0f')} | "
                f"{med(rs, 'largest_snapshot_mib'):.1f} | {med(rs, 'keyframes'):.0f} / "
                f"{med(rs, 'links'):,.0f} | {med(rs, 'missed_links'):.0f} | "
                f"{warn.replace('|', '/')[:160]} |"
            )
    if ("parity", "up") in rows:
        rs = rows[("parity", "up")]
        each = ", ".join(fmt(x["parity_s"], ".1f", " s") for x in rs)
        lines += [
            "",
            "## Time to greedy parity (vrp 2x3, `gpp up`, 2 actors)",
            "",
            f"Wall seconds from launching `gpp up vrp --insecure --no-record` to the first "
            f"progress line whose policy test beats greedy: median "
            f"{fmt(med(rs, 'parity_s'), '.1f', ' s')} (runs: {each}; gap then "
            f"{', '.join(fmt(x['gap_pct'], '+.1f', '%') for x in rs)}). The learner tests "
            "every 5 s and `gpp up` prints every 2 s, so this is an upper bound by up to 7 s.",
        ]
    lines += [
        "",
        "transitions/s: transitions applied by the learner per second of wall time (first to "
        "last applied batch; in-process: over the whole training loop, rollout included). "
        "Adoption latency: learner publish time to actor adoption (same machine clock). "
        "Learner idle: share of the learner's wall time spent waiting with nothing to apply "
        "(near 0: the learner is the limit). Keyframes / links: snapshot messages by kind "
        "(fleet_wire/snapshots.py); missed links: links an actor could not apply (it then "
        "queried the learner for a keyframe). Slowest 1%: for the adoptions at or above an "
        "actor's p99 latency, the median time since that actor had last polled its snapshot "
        "channel (its own loop: a step, or a put blocked on a full learner), and the p99 of "
        "its transition puts.",
        "",
    ]
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
