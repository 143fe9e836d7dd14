"""Where an actor's time per decision goes: its loop (``RolloutLoop`` over ``Rollout``) with
the wire encoding, in one process, without Zenoh.

    python bench/profile_actor.py [--problem vrp] [--batch 1024] [--steps 400] [--cprofile N]
    python bench/profile_actor.py --against DIR [--repeats 3] [--out FILE]


The actor's problem and behaviour policy are the run preset's (vrp: 2 agents, 3 tasks,
pi3, B = 1024). The loop's phases are timed by wrapping the functions the step calls
(the wrappers add about a microsecond per call, far below a phase): the simulator
(``decide``), the state mapping (``observe``), the behaviour policy (``act``; the greedy
seeding ``problem.greedy`` inside it also separately), the finished-episode bookkeeping
(``Rollout._finish``), the wire encoding (``encode_transitions``) and the rest of the step
(building ``Transitions``, the loop). Prints a table of microseconds per step and per
decision; with ``--cprofile N`` also the N functions of largest own time under cProfile.

``--against DIR`` compares this checkout with another one (e.g. an export of an earlier
commit: ``git archive REV | tar -x -C DIR``): each repeat runs one measurement of each,
alternating, as separate processes, so both see the same (shared, noisy) machine; medians
of the repeats, and the ratio, are printed and written to ``--out`` (markdown).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _code_root() -> Path:
    """The checkout whose code is measured: --root DIR, else this one."""
    if "--root" in sys.argv:
        return Path(sys.argv[sys.argv.index("--root") + 1]).resolve()
    return ROOT


sys.path.insert(0, str(_code_root()))

from fleet_wire.protocol import TransitionBatch, encode_transitions  # noqa: E402
from gpp.config import run_defaults  # noqa: E402
from gpp.learning.learners import PolicySnapshot  # noqa: E402
from gpp.loop import RolloutLoop  # noqa: E402
from gpp.rollout import Rollout  # noqa: E402
from gpp.train import build_policy, make_config, make_problem  # noqa: E402


class EncodingSink:
    """The actor's sink without the network: encode every group as the actor does."""

    def __init__(self):
        self.bytes = self.rows = 0

    def write(self, batch, finished):
        payload = encode_transitions(
            TransitionBatch(
                actor=0,
                epoch=0,
                seq=0,
                batch=batch,
                version=0,
                newest=0,
                # Older checkouts hand over a list of records, newer ones columns.
                lengths=np.asarray([r.length for r in finished], dtype=np.float64)
                if isinstance(finished, list)
                else finished.length,
                returns=np.asarray([r.ret for r in finished], dtype=np.float64)
                if isinstance(finished, list)
                else finished.ret,
            )
        )
        self.bytes += len(payload)
        self.rows += len(batch)


class FixedSource:
    """A policy source that never has news (an actor between snapshots)."""

    def latest(self):
        return None


def build(problem_name: str, batch: int | None, seed: int = 0):
    cfg = make_config({**run_defaults(problem_name), **({"batch": batch} if batch else {})})
    problem = make_problem(cfg.problem, cfg.overrides)
    rng = np.random.default_rng(1)
    # A learned-looking table (random values): argmax ties are rare, as after training.
    q = rng.standard_normal((problem.n_states, problem.n_actions))
    rollout = Rollout(
        problem,
        build_policy(cfg, problem),
        batch=cfg.batch,
        seed=seed,
        t_max=cfg.t_max,
        gamma=cfg.gamma,
        snapshot=PolicySnapshot(0, q, {}),
    )
    sink = EncodingSink()
    loop = RolloutLoop(rollout, sink, FixedSource(), update_every=cfg.update_every)
    return cfg, problem, rollout, loop, sink


# CPU time of this process, not wall time: on the shared machine other work stretches
# wall time by 2x and more, and CPU time is what the fleet's 2-core budget is made of.
CLOCK = time.process_time


def timed(totals, name, fn):
    def wrapper(*a, **kw):
        t0 = CLOCK()
        try:
            return fn(*a, **kw)
        finally:
            totals[name] += CLOCK() - t0

    return wrapper


def phases(problem_name: str, batch: int | None, steps: int) -> tuple[dict, float, int]:
    import fleet_wire.codec as codec

    cfg, problem, rollout, loop, sink = build(problem_name, batch)
    totals: dict[str, float] = defaultdict(float)
    problem.decide = timed(totals, "simulator (decide)", problem.decide)
    problem.observe = timed(totals, "state mapping (observe)", problem.observe)
    problem.greedy = timed(totals, "  of which greedy seeding (problem.greedy)", problem.greedy)
    policy = rollout.policy
    policy.act = timed(totals, "behaviour policy (act, incl. greedy)", policy.act)
    rollout._finish = timed(totals, "finished episodes (_finish)", rollout._finish)
    enc = codec.encode_transitions
    globals()["encode_transitions"] = timed(totals, "wire encoding (encode)", enc)
    for _ in range(20):  # warm-up: first calls allocate
        loop.step()
    totals.clear()
    t0 = CLOCK()
    for _ in range(steps):
        loop.step()
    wall = CLOCK() - t0
    globals()["encode_transitions"] = enc
    return dict(totals), wall, rollout.B


def profile(problem_name: str, batch: int | None, steps: int, top: int) -> str:
    _, _, _, loop, _ = build(problem_name, batch)
    for _ in range(20):
        loop.step()
    pr = cProfile.Profile()
    pr.enable()
    for _ in range(steps):
        loop.step()
    pr.disable()
    out = io.StringIO()
    pstats.Stats(pr, stream=out).sort_stats("tottime").print_stats(top)
    return out.getvalue()


def table(totals: dict, wall: float, steps: int, B: int) -> list[tuple[str, float]]:
    """(phase, seconds) rows in decreasing order, then the unaccounted rest."""
    inner = "  of which greedy seeding (problem.greedy)"
    named = sum(v for k, v in totals.items() if k != inner)
    return sorted(totals.items(), key=lambda kv: -kv[1]) + [("rest of the step", wall - named)]


def against(other: Path, args) -> int:
    """Alternating measurements of this checkout and ``other``; medians and ratios."""
    import json
    import statistics
    import subprocess

    from machine import load_note, loadavg

    def run(root: Path) -> dict:
        cmd = [sys.executable, __file__, "--root", str(root), "--json"]
        cmd += ["--problem", args.problem, "--steps", str(args.steps)]
        if args.batch:
            cmd += ["--batch", str(args.batch)]
        return json.loads(subprocess.run(cmd, check=True, capture_output=True).stdout)

    load0 = loadavg()
    res: dict[str, list[dict]] = {"before": [], "after": []}
    for r in range(args.repeats):
        res["before"].append(run(other))
        res["after"].append(run(ROOT))
        print(
            f"repeat {r + 1}: before {res['before'][-1]['decisions_per_s']:,.0f}, "
            f"after {res['after'][-1]['decisions_per_s']:,.0f} decisions/s"
        )
    load1 = loadavg()
    B = res["after"][0]["batch"]
    med = {k: statistics.median(x["decisions_per_s"] for x in v) for k, v in res.items()}
    # The best repeat is the least disturbed one on a shared machine (as timeit's min).
    top = {k: max(x["decisions_per_s"] for x in v) for k, v in res.items()}
    phases = [k for k, _ in res["after"][0]["phases"]]
    phases += [k for k, _ in res["before"][0]["phases"] if k not in phases]

    def ns(which: str, phase: str) -> float:
        vals = [dict(x["phases"]).get(phase, 0.0) / x["steps"] for x in res[which]]
        return statistics.median(vals) * 1e9 / B

    lines = [
        f"{args.problem}, B = {B}, {args.steps} steps per measurement, medians of "
        f"{args.repeats} alternating measurements of each checkout in one run. "
        + load_note(load0, load1),
        "",
        f"Command: `python bench/profile_actor.py --against DIR --repeats {args.repeats}` "
        "(DIR: an export of the earlier commit).",
        "",
        "CPU time of the process (time.process_time), per phase.",
        "",
        "| | before | after | after / before |",
        "|---|---:|---:|---:|",
        f"| decisions per CPU second | {med['before']:,.0f} | {med['after']:,.0f} | "
        f"{med['after'] / med['before']:.2f} |",
        f"| decisions per CPU second, best repeat | {top['before']:,.0f} | {top['after']:,.0f} | "
        f"{top['after'] / top['before']:.2f} |",
    ]
    for ph in phases:
        b, a = ns("before", ph), ns("after", ph)
        lines.append(
            f"| {ph.strip()} (ns/decision) | {b:,.0f} | {a:,.0f} | "
            + (f"{a / b:.2f} |" if b else "- |")
        )
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text)
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default="vrp")
    ap.add_argument("--batch", type=int, default=None, help="default: the preset's")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--cprofile", type=int, default=0, metavar="N")
    ap.add_argument("--root", default=None, help="measure the code of this checkout")
    ap.add_argument("--json", action="store_true", help="one JSON line (for --against)")
    ap.add_argument("--against", default=None, metavar="DIR")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None)
    ap.add_argument(
        "--plain", action="store_true", help="only run the loop (for py-spy: no phase wrappers)"
    )
    args = ap.parse_args()
    if args.plain:
        loop = build(args.problem, args.batch)[3]
        for _ in range(args.steps):
            loop.step()
        return 0
    if args.against:
        return against(Path(args.against).resolve(), args)
    totals, wall, B = phases(args.problem, args.batch, args.steps)
    rows = table(totals, wall, args.steps, B)
    if args.json:
        import json

        print(
            json.dumps(
                {
                    "decisions_per_s": args.steps * B / wall,
                    "batch": B,
                    "steps": args.steps,
                    "phases": rows,
                }
            )
        )
        return 0
    per = 1e6 / args.steps
    print(
        f"{args.problem}, B = {B}, {args.steps} steps: {args.steps * B / wall:,.0f} "
        "decisions per CPU second"
    )
    print(f"{'phase (CPU time)':48s} {'us/step':>9s} {'ns/decision':>12s} {'share':>6s}")
    for k, v in rows:
        print(f"{k:48s} {v * per:9.0f} {v * per * 1e3 / B:12.0f} {v / wall:6.1%}")
    print(f"{'total':48s} {wall * per:9.0f} {wall * per * 1e3 / B:12.0f} {1:6.1%}")
    if args.cprofile:
        print(profile(args.problem, args.batch, args.steps, args.cprofile))
    return 0


if __name__ == "__main__":
    sys.exit(main())
