"""Time of one learner checkpoint write, in-process (``gpp.train.save_checkpoint``, what
the learner did before) against the learner's writer (compression on a thread, the file
written by ``learner_service/checkpoint_child.py``), on the same frozen state.

    PYTHONPATH=. python bench/checkpoint_write.py --repeats 5            # vrp (default)
    PYTHONPATH=. python bench/checkpoint_write.py vrp-agent n=10 m=30 interrupt=false

Prints the medians, their ratio and the load average; the folder is a temporary one on
the file system of ``--dir`` (default /tmp).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gpp.config import make_config, run_defaults  # noqa: E402
from gpp.train import build_learner, make_problem, save_checkpoint  # noqa: E402
from learner_service.checkpoints import CheckpointWriter, freeze  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem", nargs="*", default=["vrp"], help="problem and overrides")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dir", default="/tmp")
    args = ap.parse_args()
    name, *over = args.problem
    run = run_defaults(name)
    overrides = {**(run.get("overrides") or {})}
    for kv in over:
        k, v = kv.split("=", 1)
        overrides[k] = {"true": True, "false": False}.get(v, int(v) if v.isdigit() else v)
    config = make_config({**run, "overrides": overrides})
    problem = make_problem(config.problem, config.overrides)
    learner = build_learner(config, problem, problem.n_states, problem.n_actions)
    import numpy as np

    result = freeze(config, learner, {"batches": 0}, np.zeros(0), np.zeros(0))
    print(f"{name} {overrides}: {problem.n_states:,} states; load {os.getloadavg()[0]:.1f}")
    before, after = [], []
    with tempfile.TemporaryDirectory(dir=args.dir) as d:
        writer = CheckpointWriter(Path(d) / "child")
        for _ in range(args.repeats):
            t0 = time.monotonic()
            save_checkpoint(Path(d) / "inproc" / "checkpoint.npz", result, episodes=1)
            before.append(time.monotonic() - t0)
            t0 = time.monotonic()
            assert writer.save(result, 1) is not None, writer.counts
            after.append(time.monotonic() - t0)
        size = (Path(d) / "child" / "checkpoint.npz").stat().st_size
    b, a = statistics.median(before), statistics.median(after)
    print(
        f"in-process {b:.3f} s, child process {a:.3f} s (medians of {args.repeats}); "
        f"ratio {a / b:.2f}; file {size:,} B; load {os.getloadavg()[0]:.1f}"
    )


if __name__ == "__main__":
    main()
