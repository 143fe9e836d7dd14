"""The step-by-step option kernel of two checkouts on the same calls, in one process.

    git archive REV | tar -x -C /tmp/before
    python bench/option_steps_ab.py --against /tmp/before [--repeats 5] [--out FILE]

For every step-by-step configuration of bench/sim_throughput.py (vrp variants and taxi,
B = 1,024, random decisions as there), this checkout's problem records the arguments of
``--calls`` calls of ``gpp.kernels.option_steps`` (after 10 calls of warm-up). Both
checkouts' kernels then run those same calls, alternately, ``--repeats`` times each, on
fresh copies (the kernel writes its arrays in place and advances the generator). The
table gives the median CPU time (``time.process_time``) of each, and whether the two
left every output, every array they write and the generator identical: a kernel change
that is meant to be the same arithmetic must show "yes".

On this shared machine the sim_throughput figures of one configuration move by 20-30%
from run to run; alternating the same calls in one process keeps the ratio to a few
percent.
"""

from __future__ import annotations

import argparse
import copy
import importlib.util
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from machine import load_note, loadavg  # noqa: E402
from sim_throughput import CONFIGS  # noqa: E402

import gpp.problems.fleet as fleet  # noqa: E402
from gpp import kernels  # noqa: E402
from gpp.train import make_problem  # noqa: E402

STEPPED = [c for c in CONFIGS if "step by step" in c[0] or c[1] == "taxi"]


def record(label: str, name: str, params: dict, calls: int, batch: int = 1024) -> list:
    """The arguments of ``calls`` option_steps calls of one configuration."""
    problem = make_problem(name, params)
    rng = np.random.default_rng(0)
    state = problem.reset(rng, batch)
    real, seen = fleet.option_steps, []

    def keep(*args):
        seen.append(copy.deepcopy(args))
        return real(*args)

    # fleet.py imported the kernel by name: the recording goes where it is called.
    fleet.option_steps = keep
    try:
        for _ in range(50 * (calls + 10)):
            if len(seen) >= calls + 10:
                break
            d = problem.decide(state, rng.integers(0, problem.n_actions, batch), rng, gamma=0.99)
            ended = d.terminated | d.truncated
            if ended.any():
                problem.reset_where(state, ended, rng)
    finally:
        fleet.option_steps = real
    if len(seen) < calls + 10:
        raise SystemExit(f"option_steps_ab: {label} made {len(seen)} kernel calls")
    return seen[10 : 10 + calls]


def identical(x, y) -> bool:
    if isinstance(x, np.ndarray):
        return x.dtype == y.dtype and np.array_equal(x, y, equal_nan=x.dtype.kind == "f")
    if isinstance(x, np.random.Generator):
        return x.bit_generator.state == y.bit_generator.state
    if isinstance(x, tuple | list):
        return len(x) == len(y) and all(identical(a, b) for a, b in zip(x, y, strict=True))
    return x == y or (x != x and y != y)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", required=True, type=Path, help="the other checkout")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--calls", type=int, default=40)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    spec = importlib.util.spec_from_file_location(
        "other_kernels", args.against.resolve() / "gpp" / "kernels.py"
    )
    other = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(other)
    kernels.warm()
    other.warm()
    load0 = loadavg()
    rows = []
    for label, name, params in STEPPED:
        calls = record(label, name, params, args.calls)
        times: dict[str, list[float]] = {"before": [], "after": []}
        same = True
        for rep in range(args.repeats):
            results = {}
            for which, mod in (("before", other), ("after", kernels)):
                work = copy.deepcopy(calls)
                t0 = time.process_time()
                outs = [mod.option_steps(*a) for a in work]
                times[which].append(time.process_time() - t0)
                results[which] = (outs, work)
            if rep == 0:
                same = identical(results["before"], results["after"])
        before, after = (statistics.median(times[k]) for k in ("before", "after"))
        rows.append((label, before, after, same))
        print(f"{label}: before {before * 1e3:.1f} ms, after {after * 1e3:.1f} ms", flush=True)
    lines = [
        f"option_steps on {args.calls} recorded calls per configuration (B = 1,024), medians "
        f"of {args.repeats} alternating runs of each checkout's kernel in one process; "
        f"{load_note(load0, loadavg())}",
        "",
        f"Command: `python bench/option_steps_ab.py --against DIR --repeats {args.repeats}` "
        "(DIR: an export of the earlier commit).",
        "",
        "| configuration | before, CPU ms | after, CPU ms | after / before | identical |",
        "|---|---:|---:|---:|---|",
    ]
    for label, before, after, same in rows:
        lines.append(
            f"| {label} | {before * 1e3:,.1f} | {after * 1e3:,.1f} | {after / before:.2f} | "
            f"{'yes' if same else 'NO'} |"
        )
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0 if all(r[3] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
