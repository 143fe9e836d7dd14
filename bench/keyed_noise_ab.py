"""A/B of the stepped simulator before and after keyed noise (gpp/keyed_noise.py): the
primitive step now asks whether its batch carries noise keys. Run it once per checkout,
alternating, e.g. ``PYTHONPATH=<old checkout> python bench/keyed_noise_ab.py`` and the
same with this one; it prints the median wall time of 1,024 stepped vrp 2x3 episodes
(p_fail = 0.1) run to the end by greedy, over 5 repetitions."""

import time

import numpy as np

import gpp
import gpp.evaluation as ev
from gpp.problems import make


def main() -> None:
    p = make("vrp", n=2, m=3, p_fail=0.1)  # stepped options: every step runs _primitive
    start = ev.start_states(p, 1024, 3)
    walls = []
    for _ in range(5):
        s, rng = start.copy(), np.random.default_rng(0)
        t = time.perf_counter()
        while not p.done(s).all():
            p.decide(s, p.greedy(s), rng)
        walls.append(time.perf_counter() - t)
    checkout = gpp.__file__.split("/gpp/")[0]
    print(f"{checkout}: median {np.median(walls) * 1e3:.1f} ms per 1,024 episodes")


if __name__ == "__main__":
    main()
