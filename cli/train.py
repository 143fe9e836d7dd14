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
from gpp.config import TEST_EPISODES, TEST_SEED, add_test_args, add_train_args, train_config
from gpp.params import ParamError


class _Progress:
    """A one-line progress bar on stderr (no dependency needed for this)."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled, self.t0 = total, enabled and sys.stderr.isatty(), time.time()
        self.last = 0.0

    def __call__(self, rec: dict[str, float]) -> None:
        # The last batch may pass the budget; the line never says more than 100%.
        done = min(rec["charts/episode"], self.total)
        spent = time.time() - self.t0
        eta = spent * (self.total - done) / done if done else float("nan")
        line = (
            f"episode {int(done):>9,}/{self.total:,} {100 * done / self.total:5.1f}%  "
            f"ETA {eta:.0f}s  "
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


def cmd_train(args: argparse.Namespace) -> int:
    from fleet_wire.signals import StopFlag
    from gpp.estimate import check_budget, check_hours
    from gpp.train import make_problem, save_checkpoint, train

    config = train_config(args)
    # Before the run folder exists: a run that cannot finish is refused, not started.
    if args.no_estimate:
        check_hours(args.max_hours)
        est = None
    else:
        est = check_budget(
            config, actors=1, test_episodes=args.test_episodes, max_hours=args.max_hours,
            what="process",
        )  # fmt: skip
    problem = make_problem(config.problem, config.overrides)
    from gpp import runs

    out = Path(args.out) if args.out else runs.ROOT / runs.new_run_id()
    # Held while training: a second `gpp train --out` on the same folder is refused.
    lock = runs.RunLock(out).acquire("run folder")
    runs.write_run_json(out, kind="train", problem=config.problem, started=time.time())
    if not args.out:
        runs.set_latest(out)
    d = problem.describe()
    print(
        f"training {config.learner} on {d['problem']} ({d['view']}, {d['states']} states, "
        f"{d['actions']} actions) for {config.episodes:,} episodes, batch {config.batch}, "
        f"seed {config.seed}"
        + ("" if est is None else f"; estimated {est.describe()}, probe {est.probe_s:.2f} s")
    )
    bar = _Progress(config.episodes, not args.quiet)
    # Ctrl-C or SIGTERM ends training after the current step; what it learned is saved.
    stop = StopFlag()
    result = train(config, problem=problem, progress=bar, stop=lambda: bool(stop))
    ended = time.monotonic()  # a stopped run's final test ends STOP_TEST_S after this
    bar.close()
    path = save_checkpoint(out / "checkpoint.npz", result)
    runs.write_run_json(out, ended=time.time(), episodes=len(result.lengths))
    if stop:
        print(
            f"stopped ({stop.reason}) after {len(result.lengths):,} of {config.episodes:,} "
            "episodes; every step taken is learned and in the checkpoint"
        )
    print(
        f"trained in {result.wall_time:.1f} s ({result.updates_per_second:,.0f} updates/s); "
        f"checkpoint {path}"
    )
    rows, cut = ev.final_report(
        problem,
        result.snapshot.q,
        args.test_episodes,
        args.test_seed,
        lambda: bool(stop),
        ev.STOP_TEST_S - (time.monotonic() - ended),
        counts=result.learner.counts,
    )
    if rows is None:
        print(f"{cut} ({stop.reason}); gpp test {path} runs it")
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
    if rows is not None:
        print(f"policy test, {args.test_episodes} episodes, seed {args.test_seed}:")
        print(ev.format_table(rows, problem.length_unit))
    lock.release()
    return 0


def cmd_test(args: argparse.Namespace) -> int:
    from gpp.train import load_checkpoint, make_problem

    result = load_checkpoint(args.checkpoint)  # CheckpointError: one line naming the file
    if args.episodes < 1:
        raise ParamError(f"parameter 'episodes' = {args.episodes} is out of range: must be >= 1")
    cfg = result.config
    problem = make_problem(cfg.problem, cfg.overrides)
    _, rows = ev.policy_report(
        problem,
        result.snapshot.q,
        args.episodes,
        args.seed,
        reject_outliers=True,
        counts=result.learner.counts,
    )
    if args.json:
        print(json.dumps({"checkpoint": args.checkpoint, "rows": rows}))
    else:
        print(
            f"policy test of {args.checkpoint} ({cfg.learner} on {cfg.problem}), "
            f"{args.episodes} episodes, seed {args.seed}:"
        )
        print(ev.format_table(rows, problem.length_unit))
    return 0


def register(sub) -> None:
    p = sub.add_parser("train", help="learn a policy in one process and test it")
    add_train_args(p)
    from gpp.estimate import add_estimate_args

    add_estimate_args(p)
    p.add_argument("--out", default=None, help="run directory (default runs/<date>-<time>-<id>)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_test_args(p)
    p.set_defaults(func=cmd_train)
    p = sub.add_parser("test", help="policy test of a checkpoint vs greedy and optimal")
    p.add_argument("checkpoint")
    p.add_argument(
        "--episodes", type=int, default=TEST_EPISODES, help="test episodes (default %(default)s)"
    )
    p.add_argument(
        "--seed", type=int, default=TEST_SEED, help="seed of the episodes (default %(default)s)"
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_test)
