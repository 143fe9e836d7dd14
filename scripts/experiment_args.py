"""The flags every rollout-policy-iteration experiment script shares (scaling.py,
table_alone.py, generalisation.py): problem size, training budget, seeds, and the policies
and baselines of the test."""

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


def add_policy_test_args(ap: argparse.ArgumentParser, *, planner_episodes: int = 50) -> None:
    """The policies and baselines of the test (scripts/scaling.py ``policy_tests``):
    --no-lookahead, --samples, --crn-samples, --route, --protect, --planner-episodes,
    --planner-time, --no-exact."""
    from gpp.learning.route_base import RULES

    ap.add_argument("--no-lookahead", action="store_true", help="skip the lookahead policies")
    ap.add_argument(
        "--samples",
        default="1",
        help="futures averaged per action by learned + lookahead, comma-separated: one row "
        "per K (K=1: learned_lookahead, else learned_lookahead_kK; independent futures)",
    )
    ap.add_argument(
        "--route",
        choices=RULES,
        default=None,
        help="also the insertion-route base (gpp/learning/route_base.py): rows route, "
        "route_rollout and learned_route_lookahead (bases learned, greedy, route)",
    )
    ap.add_argument(
        "--crn-samples",
        default="",
        help="the same with common random numbers across actions (rows learned_lookahead_kK_crn)",
    )
    ap.add_argument(
        "--protect",
        type=float,
        default=0.0,
        help="also every K>1 lookahead row with protect=Z (rows ..._zZ): keep the first "
        "base's action unless another is shorter by Z standard errors",
    )
    ap.add_argument(
        "--planner-episodes",
        type=int,
        default=planner_episodes,
        help="planner test episodes (0: no planner)",
    )
    ap.add_argument("--planner-time", type=float, default=1.0, help="OR-Tools seconds per plan")
    ap.add_argument("--no-exact", action="store_true", help="skip the exact optimum")


def check_policy_test_args(ap: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse, before any training, what the policy test would refuse halfway: exact
    routes on an instance too large for them (one line, exit 2)."""
    if args.route == "exact":
        from gpp.learning.route_exact import check_size
        from gpp.params import ParamError

        try:
            check_size(args.n, args.m)
        except ParamError as e:
            ap.error(str(e))
