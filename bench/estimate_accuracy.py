"""The up-front estimate (gpp/estimate.py) against one measured wave of the lookahead.

For each size: the probe's estimate of one actor's wave of B episodes, and the time an
in-process ``AdvantageRollout`` (what an actor runs) takes to finish B episodes, with the
first step's time. Prints one JSON row per case; docs/results/estimate.md quotes them.

    PYTHONPATH=. python bench/estimate_accuracy.py 3x3:1:64 4x6:1:64 10x30:0:32
"""

from __future__ import annotations

import json
import os
import sys
import time

from gpp.config import make_config, run_defaults
from gpp.estimate import probe
from gpp.train import build_policy, build_rollout, make_problem


def case(n: int, m: int, interrupt: bool, batch: int, limit_s: float) -> dict:
    d = run_defaults("vrp-agent")
    d["overrides"].update(n=n, m=m, interrupt=interrupt)
    d.update(batch=batch, episodes=batch)
    config = make_config(d)
    problem = make_problem(config.problem, config.overrides)
    # One process on an idle share of the machine: the model alone, no slow-down.
    est = probe(config, problem, actors=1, cores=2, load=0.0)
    ro = build_rollout(config, problem, build_policy(config, problem), seed=1)
    t0 = time.perf_counter()
    ro.step()
    first = time.perf_counter() - t0
    while ro.episodes_finished < batch and time.perf_counter() - t0 < limit_s:
        ro.step()
    wave = time.perf_counter() - t0
    return {
        "case": f"{n}x{m} interrupt={str(interrupt).lower()} B={batch}",
        "probe_s": round(est.probe_s, 3),
        "D": round(est.decisions, 1),
        "estimated_wave_s": round(est.train_s, 2),
        "measured_wave_s": round(wave, 2),
        "finished": ro.episodes_finished >= batch,
        "steps": int(ro.steps.max()) if ro.episodes_finished < batch else None,
        "first_step_s": round(first, 3),
        "ratio": round(est.train_s / wave, 2) if ro.episodes_finished >= batch else None,
        "load": os.getloadavg()[0],
    }


def main(argv: list[str]) -> None:
    limit = float(os.environ.get("LIMIT_S", "600"))
    for spec in argv:
        size, intr, batch = spec.split(":")
        n, m = map(int, size.split("x"))
        print(json.dumps(case(n, m, intr == "1", int(batch), limit)), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
