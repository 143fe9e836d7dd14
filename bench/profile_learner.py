"""Where the learner's time per transition goes: ``Ingest.apply`` on real actor batches, in
one process, without Zenoh.

    python bench/profile_learner.py [--problem vrp] [--batches 600]
    python bench/profile_learner.py --against DIR [--repeats 3] [--out FILE]

An actor loop (the run preset's problem, policy and batch) produces ``--batches`` encoded
transition batches first; then the learner's ingest (the service's ``Ingest`` with its
guarded table, sequence tracker and episode history) applies them one after another, as
``LearnerService._drain`` does, and the phases are timed by wrapping the functions it
calls: decoding (``decode_transitions``), the reward guard (``check_batch``), the
de-duplication (``SequenceTracker.admit``), the learner's update (``Learner.update``;
inside it the one-step targets and table writes of ``_wave`` also separately) and the
episode history. CPU time (``time.process_time``) and wall time are both reported: the
machine is shared, and CPU time is what the 2-core budget is about.

``--against DIR`` compares with another checkout as bench/profile_actor.py does.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _code_root() -> Path:
    if "--root" in sys.argv:
        return Path(sys.argv[sys.argv.index("--root") + 1]).resolve()
    return ROOT


sys.path.insert(0, str(_code_root()))

import learner_service.ingest as ingest_mod  # noqa: E402
from fleet_wire.protocol import Keys, TransitionBatch, encode_transitions  # noqa: E402
from gpp.config import run_defaults  # noqa: E402
from gpp.learning.learners import PolicySnapshot  # noqa: E402
from gpp.rollout import Rollout  # noqa: E402
from gpp.train import build_learner, build_policy, make_config, make_problem  # noqa: E402
from learner_service.history import EpisodeHistory  # noqa: E402
from learner_service.ingest import Ingest  # noqa: E402


def payloads(problem_name: str, n: int, batch: int | None = None, seed: int = 0):
    cfg = make_config({**run_defaults(problem_name), **({"batch": batch} if batch else {})})
    problem = make_problem(cfg.problem, cfg.overrides)
    q = np.random.default_rng(1).standard_normal((problem.n_states, problem.n_actions))
    ro = Rollout(
        problem,
        build_policy(cfg, problem),
        batch=cfg.batch,
        seed=seed,
        t_max=cfg.t_max,
        gamma=cfg.gamma,
        snapshot=PolicySnapshot(0, q, {}),
    )
    out = []
    for seq in range(n):
        batch = ro.step()
        fin = ro.pop_finished()
        lengths = np.asarray([r.length for r in fin]) if isinstance(fin, list) else fin.length
        returns = np.asarray([r.ret for r in fin]) if isinstance(fin, list) else fin.ret
        msg = TransitionBatch(
            actor=0, epoch=1, seq=seq, batch=batch, version=0, newest=0,
            lengths=np.asarray(lengths, np.float64), returns=np.asarray(returns, np.float64),
        )  # fmt: skip
        out.append(encode_transitions(msg))
    return cfg, problem, out


def timed(totals, name, fn):
    def wrapper(*a, **kw):
        t0 = time.process_time()
        try:
            return fn(*a, **kw)
        finally:
            totals[name] += time.process_time() - t0

    return wrapper


def phases(problem_name: str, batches: int, batch: int | None) -> tuple[dict, float, float, int]:
    cfg, problem, data = payloads(problem_name, batches + 20, batch)
    learner = build_learner(cfg, problem, problem.n_states, problem.n_actions)
    keys = Keys("prof")
    ing = Ingest(
        keys, learner, reward_bound=1e6, q_bound=1e12, max_actors=256, history=EpisodeHistory()
    )
    key = keys.transitions(0)
    totals: dict[str, float] = defaultdict(float)
    ingest_mod.decode_transitions = timed(totals, "decode", ingest_mod.decode_transitions)
    ingest_mod.check_batch = timed(totals, "reward guard (check_batch)", ingest_mod.check_batch)
    tr = ing.tracker
    tr.admit = timed(totals, "dedup (tracker.admit)", tr.admit)
    learner.update = timed(totals, "learner.update", learner.update)
    learner._wave = timed(totals, "  of which TD targets + writes (_wave)", learner._wave)
    ing.history.add = timed(totals, "episode history", ing.history.add)
    for p in data[:20]:  # warm-up
        ing.apply(key, p)
    totals.clear()
    c0, w0 = time.process_time(), time.perf_counter()
    for p in data[20:]:
        ok, _ = ing.apply(key, p)
        assert ok, ing.rejected
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    return dict(totals), cpu, wall, batches * cfg.batch


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default="vrp")
    ap.add_argument("--batches", type=int, default=600)
    ap.add_argument("--batch", type=int, default=None, help="rows per batch (B; default: preset)")
    ap.add_argument("--root", default=None)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--against", default=None, metavar="DIR")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    if args.against:
        return against(Path(args.against).resolve(), args)
    totals, cpu, wall, n = phases(args.problem, args.batches, args.batch)
    named = sum(v for k, v in totals.items() if not k.startswith("  "))
    rows = sorted(totals.items(), key=lambda kv: -kv[1]) + [("rest of Ingest.apply", cpu - named)]
    if args.json:
        import json

        print(json.dumps({"per_s": n / cpu, "wall_per_s": n / wall, "n": n, "phases": rows}))
        return 0
    print(
        f"{args.problem}, {args.batches} batches of {n // args.batches}: {n / cpu:,.0f} "
        "transitions per "
        f"CPU second ({n / wall:,.0f} per wall second)"
    )
    print(f"{'phase':44s} {'ns/transition':>14s} {'share':>6s}")
    for k, v in rows:
        print(f"{k:44s} {v * 1e9 / n:14.0f} {v / cpu:6.1%}")
    return 0


def against(other: Path, args) -> int:
    import json
    import statistics
    import subprocess

    from machine import load_note, loadavg

    def run(root: Path) -> dict:
        cmd = [sys.executable, __file__, "--root", str(root), "--json"]
        cmd += ["--problem", args.problem, "--batches", str(args.batches)]
        if args.batch:
            cmd += ["--batch", str(args.batch)]
        return json.loads(subprocess.run(cmd, check=True, capture_output=True).stdout)

    load0 = loadavg()
    res: dict[str, list[dict]] = {"before": [], "after": []}
    for r in range(args.repeats):
        res["before"].append(run(other))
        res["after"].append(run(ROOT))
        print(
            f"repeat {r + 1}: before {res['before'][-1]['per_s']:,.0f}, "
            f"after {res['after'][-1]['per_s']:,.0f} transitions per CPU second"
        )
    load1 = loadavg()
    med = {k: statistics.median(x["per_s"] for x in v) for k, v in res.items()}
    # The best repeat is the least disturbed one on a shared machine (as timeit's min).
    top = {k: max(x["per_s"] for x in v) for k, v in res.items()}
    names = [k for k, _ in res["before"][0]["phases"]]
    names += [k for k, _ in res["after"][0]["phases"] if k not in names]

    def ns(which: str, phase: str) -> float:
        return statistics.median(
            dict(x["phases"]).get(phase, 0.0) * 1e9 / x["n"] for x in res[which]
        )

    lines = [
        f"{args.problem}, {args.batches} batches of {res['after'][0]['n'] // args.batches} "
        "rows per measurement, medians of "
        f"{args.repeats} alternating measurements of each checkout in one run; CPU time "
        "(time.process_time) of the learner's ingest. " + load_note(load0, load1),
        "",
        f"Command: `python bench/profile_learner.py --against DIR --repeats {args.repeats}`.",
        "",
        "| | before | after | after / before |",
        "|---|---:|---:|---:|",
        f"| transitions per CPU second | {med['before']:,.0f} | {med['after']:,.0f} | "
        f"{med['after'] / med['before']:.2f} |",
        f"| transitions per CPU second, best repeat | {top['before']:,.0f} | {top['after']:,.0f} | "
        f"{top['after'] / top['before']:.2f} |",
    ]
    for ph in names:
        b, a = ns("before", ph), ns("after", ph)
        lines.append(
            f"| {ph.strip()} (ns/transition) | {b:,.0f} | {a:,.0f} | "
            + (f"{a / b:.2f} |" if b else "- |")
        )
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
