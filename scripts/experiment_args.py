"""The flags every rollout-policy-iteration experiment script shares (scaling.py,
table_alone.py, generalisation.py): problem size, training budget, seeds and the test."""

from __future__ import annotations

import argparse


def add_rollout_pi_args(
    ap: argparse.ArgumentParser,
    *,
    episodes: int,
    iterations: int,
    n: int | None = None,
    m: int | None = None,
) -> None:
    """--n/--m (required unless given a default), --episodes and --iterations (per round,
    rounds), --batch, --interrupt, --seed (training), --test-episodes, --test-seed."""
    ap.add_argument("--n", type=int, required=n is None, default=n)
    ap.add_argument("--m", type=int, required=m is None, default=m)
    ap.add_argument("--episodes", type=int, default=episodes, help="training episodes per round")
    ap.add_argument("--iterations", type=int, default=iterations, help="policy-iteration rounds")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--interrupt", action="store_true", help="interruptible options")
    ap.add_argument("--seed", type=int, default=1, help="training seed")
    ap.add_argument("--test-episodes", type=int, default=500)
    ap.add_argument("--test-seed", type=int, default=12345)
