"""``gpp train`` and ``gpp test``: the single-process trainer and the policy test of a
checkpoint against the greedy heuristic and the exact optimum."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from gpp import evaluation as ev
from gpp.params import ParamError, parse_assignments

# What `gpp train` does with no arguments: learn the 2-agent 3-task routing policy with
# SMDP-Q, seeded by the greedy heuristic (pi_3), on the cost state that keeps the
# comparisons an allocation needs (relative bins, see docs/results/table_4_5).
DEFAULT_RUN = {
    "problem": "vrp",
    "learner": "smdp_q",
    "policy": "pi3",
    "alpha": 0.5,
    "alpha_d": 0.05,
    "gamma": 0.99,
    "eta": 0.5,
    "epsilon_min": 0.2,
    "epsilon_max": 0.9,
    "episodes": 1_000_000,
    "batch": 1024,
    "record_every": 10_000,
}
DEFAULT_VRP = {
    "n": 2,
    "m": 3,
    "c": 5,
    "cost_scale": "relative",
    "r_nloiter": 0.0,
    "r_ndualalloc": 0.0,
}


def _config_fields():
    from gpp.train import TrainConfig

    return [f for f in dataclasses.fields(TrainConfig) if f.name not in ("problem", "overrides")]


def _add_train_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("problem", nargs="?", default=None, help="problem (default: vrp, tuned)")
    p.add_argument("overrides", nargs="*", metavar="name=value", help="problem parameters")
    p.add_argument("--config", help="TOML experiment file (flags override it)")
    p.add_argument("--out", default=None, help="run directory (default runs/<time>)")
    p.add_argument("--test-episodes", type=int, default=100)
    p.add_argument("--test-seed", type=int, default=12345)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    for f in _config_fields():
        flag = "--" + f.name.rstrip("_").replace("_", "-")
        p.add_argument(
            flag,
            dest=f"cfg_{f.name}",
            default=None,
            help=f"{f.metadata.get('help', '')} (default {f.default})",
        )


def _train_config(args: argparse.Namespace):
    from gpp.train import load_experiment, make_config

    if args.config:
        base = dataclasses.asdict(load_experiment(args.config))
        base["overrides"] = dict(base["overrides"] or {})
    elif (
        args.problem in (None, "vrp")
        and not args.overrides
        and all(getattr(args, f"cfg_{f.name}") is None for f in _config_fields())
    ):
        base = {**DEFAULT_RUN, "overrides": dict(DEFAULT_VRP)}
    else:
        base = {"problem": args.problem or "vrp", "overrides": {}}
        if base["problem"] == "vrp":
            base.update({k: v for k, v in DEFAULT_RUN.items() if k != "problem"})
            base["overrides"] = dict(DEFAULT_VRP)
    if args.problem is not None and args.problem != base["problem"]:
        base["problem"] = args.problem
        base["overrides"] = {}
    base["overrides"].update(parse_assignments(args.overrides))
    flags = {f.name: getattr(args, f"cfg_{f.name}") for f in _config_fields()}
    base.update(parse_assignments([f"{k}={v}" for k, v in flags.items() if v is not None]))
    return make_config(base)


class _Progress:
    """A one-line progress bar on stderr (no dependency needed for this)."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled, self.t0 = total, enabled and sys.stderr.isatty(), time.time()
        self.last = 0.0

    def __call__(self, rec: dict[str, float]) -> None:
        done = rec["charts/episode"]
        line = (
            f"episode {int(done):>9,}/{self.total:,} {100 * done / self.total:5.1f}%  "
            f"length {rec['charts/length_mean']:7.1f} steps  utility "
            f"{rec['charts/utility']:+.4f}  coverage {rec['charts/coverage']:.3f}  "
            f"{rec['charts/updates_per_second']:,.0f} updates/s  {time.time() - self.t0:.0f}s"
        )
        if self.enabled:
            print("\r" + line, end="", file=sys.stderr, flush=True)
        elif time.time() - self.last > 10 or done >= self.total:
            print(line, file=sys.stderr, flush=True)
            self.last = time.time()

    def close(self) -> None:
        if self.enabled:
            print(file=sys.stderr)


def policy_report(problem, q, episodes: int, seed: int, reject_outliers: bool = True):
    """Learned table vs greedy (vs the exact optimum where it is defined) on one set of
    seeded test episodes."""
    start = ev.start_states(problem, episodes, seed)
    tests = [
        ev.run_policy(problem, ev.table_policy(q), start, name="learned", seed=seed),
        ev.run_policy(problem, ev.greedy_policy, start, name="greedy", seed=seed),
    ]
    try:
        tests.append(ev.optimal_test(problem, start))
    except ParamError as exc:
        print(f"(no exact optimum: {exc})")
    return tests, ev.compare(tests, reject_outliers=reject_outliers)


def cmd_train(args: argparse.Namespace) -> int:
    from gpp.train import make_problem, save_checkpoint, train

    config = _train_config(args)
    problem = make_problem(config.problem, config.overrides)
    out = Path(args.out or f"runs/{time.strftime('%Y%m%d-%H%M%S')}")
    d = problem.describe()
    print(
        f"training {config.learner} on {d['problem']} ({d['view']}, {d['states']} states, "
        f"{d['actions']} actions) for {config.episodes:,} episodes, batch {config.batch}, "
        f"seed {config.seed}"
    )
    bar = _Progress(config.episodes, not args.quiet)
    result = train(config, problem=problem, progress=bar)
    bar.close()
    path = save_checkpoint(out / "checkpoint.npz", result)
    print(
        f"trained in {result.wall_time:.1f} s ({result.updates_per_second:,.0f} updates/s); "
        f"checkpoint {path}"
    )
    _, rows = policy_report(problem, result.snapshot.q, args.test_episodes, args.test_seed)
    metrics = {k: v.tolist() for k, v in result.log.items()}
    (out / "metrics.json").write_text(
        json.dumps(
            {
                "config": dataclasses.asdict(config) | {"overrides": dict(config.overrides or {})},
                "wall_time": result.wall_time,
                "updates_per_second": result.updates_per_second,
                "log": metrics,
                "policy_test": rows,
            }
        )
    )
    print(f"policy test, {args.test_episodes} episodes, seed {args.test_seed}:")
    print(ev.format_table(rows))
    return 0


def cmd_test(args: argparse.Namespace) -> int:
    from gpp.train import load_checkpoint, make_problem

    result = load_checkpoint(args.checkpoint)  # CheckpointError: one line naming the file
    if args.episodes < 1:
        raise ParamError(f"parameter 'episodes' = {args.episodes} is out of range: must be >= 1")
    cfg = result.config
    problem = make_problem(cfg.problem, cfg.overrides)
    _, rows = policy_report(
        problem, result.snapshot.q, args.episodes, args.seed, reject_outliers=True
    )
    if args.json:
        print(json.dumps({"checkpoint": args.checkpoint, "rows": rows}))
    else:
        print(
            f"policy test of {args.checkpoint} ({cfg.learner} on {cfg.problem}), "
            f"{args.episodes} episodes, seed {args.seed}:"
        )
        print(ev.format_table(rows))
    return 0


def register(sub) -> None:
    p = sub.add_parser("train", help="learn a policy in one process and test it")
    _add_train_args(p)
    p.set_defaults(func=cmd_train)
    p = sub.add_parser("test", help="policy test of a checkpoint vs greedy and optimal")
    p.add_argument("checkpoint")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_test)
