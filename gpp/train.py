"""Single-process trainer: one Rollout feeding one Learner, with checkpoints.

The distributed system folded into one process: ``gpp.loop.RolloutLoop``, the loop every
actor process runs, with an in-memory sink (the learner learns each group at once) and an
in-memory source (a read-only view of the learner's table, no copy; a distributed actor
receives copies instead). Metrics are recorded every ``record_every`` finished episodes
under namespaced keys. The config (``TrainConfig``) lives in ``gpp.config``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

# The config lives in gpp.config; these names stay importable from here.
from gpp.config import TrainConfig, make_config
from gpp.config import load_experiment as load_experiment
from gpp.learning.behaviour import make_policy
from gpp.learning.learners import Learner, PolicySnapshot, make_learner
from gpp.learning.metrics import Rate, VisitCounter, coverage, utility
from gpp.learning.shaping import make_shaper
from gpp.learning.sweeping import Sweeper
from gpp.loop import RolloutLoop
from gpp.params import ParamError
from gpp.problems.base import Problem
from gpp.rollout import EpisodeRecord, Rollout
from gpp.transitions import Transitions

CHECKPOINT_SCHEMA = 1


def make_problem(name: str, overrides: Mapping[str, Any] | None = None) -> Problem:
    """The problem by name, through the ``gpp.problems.make`` registry."""
    from gpp.problems import make

    return make(name, **dict(overrides or {}))


@dataclass
class TrainResult:
    """The outcome of ``train``: final snapshot and learner plus the recorded curves."""

    config: TrainConfig
    learner: Learner
    snapshot: PolicySnapshot
    lengths: np.ndarray  # primitive steps of every finished episode, in finishing order
    returns: np.ndarray
    log: dict[str, np.ndarray] = field(default_factory=dict)  # per record: episode, ...
    updates_per_second: float = 0.0
    wall_time: float = 0.0
    visits: np.ndarray | None = None
    extra: dict[str, float] = field(default_factory=dict)


def build_learner(config: TrainConfig, problem: Problem | None, n_states: int, n_actions: int):
    """The learner a config describes (shaping arrays need the problem)."""
    shaper = None
    if problem is not None:
        try:
            shaper = make_shaper(
                config.shaping, problem, config.gamma, w=config.w, bonus=config.bonus
            )
        except NotImplementedError as e:
            raise ParamError(
                f"parameter 'shaping' = {config.shaping!r} is not available: {e}"
            ) from None
    return make_learner(
        config.learner,
        n_states,
        n_actions,
        alpha=config.alpha,
        alpha_d=config.alpha_d,
        gamma=config.gamma,
        lambda_=config.lambda_,
        traces=config.traces,
        cut=config.cut,
        max_trace=config.max_trace,
        init=config.init,
        max_episodes=max(4096, 4 * config.batch),
        shaper=shaper,
    )


def build_policy(config: TrainConfig, problem: Problem):
    """The behaviour policy a config describes (shared by the trainer and actors)."""
    return make_policy(
        config.policy,
        problem,
        greedy_prob=config.greedy_prob,
        epsilon_min=config.epsilon_min,
        epsilon_max=config.epsilon_max,
        epsilon_d=config.epsilon_d,
        eta=config.eta,
        episodes=config.episodes,
    )


class _LearnerSink:
    """The in-process sink: each group of steps is learned at once, and recorded."""

    def __init__(self, config: TrainConfig, problem: Problem, learner, sweeper, progress):
        self.config, self.learner, self.sweeper, self.progress = config, learner, sweeper, progress
        self.visits = VisitCounter(problem.n_states)
        self.valid = problem.free_cells() if hasattr(problem, "free_cells") else None
        self.rate = Rate()
        self.lengths: list[int] = []
        self.returns: list[float] = []
        self.log: dict[str, list[float]] = {k: [] for k in LOG_KEYS}
        self.td_sum = self.td_max = 0.0
        self.td_n = 0
        self.next_record = config.record_every

    def write(self, batch: Transitions, finished: Sequence[EpisodeRecord]) -> None:
        learner = self.learner
        self.visits.add(batch.s, batch.s2)
        if self.sweeper is not None:
            self.sweeper.prioritize(batch, learner.table, learner.shaper.shape(batch))
        with self.rate.timing(len(batch)):
            stats = learner.update(batch)
        self.td_sum += stats["td_mean_abs"] * stats["updates"]
        self.td_n += stats["updates"]
        self.td_max = max(self.td_max, stats["td_max_abs"])
        for rec in finished:
            self.lengths.append(rec.length)
            self.returns.append(rec.ret)
        n = len(self.lengths)
        if n >= self.next_record or n >= self.config.episodes:
            self.record()

    def record(self) -> None:
        record = {
            "episode": float(len(self.lengths)),
            "utility": utility(self.learner.table.view(), self.visits.frequency()),
            "td_mean_abs": self.td_sum / self.td_n if self.td_n else 0.0,
            "td_max_abs": self.td_max,
            "coverage": coverage(self.visits.seen, self.valid),
            "length_mean": float(np.mean(self.lengths[-self.config.record_every :])),
            "updates_per_second": self.rate.per_second,
        }
        for k, v in record.items():
            self.log[k].append(v)
        self.td_sum = self.td_max = 0.0
        self.td_n = 0
        self.next_record = len(self.lengths) + self.config.record_every
        if self.progress is not None:
            self.progress({f"charts/{k}": v for k, v in record.items()})


class _LearnerSource:
    """The in-process source: a read-only view of the learner's table (no copy)."""

    def __init__(self, learner):
        self.learner = learner

    def latest(self) -> PolicySnapshot:
        return self.learner.snapshot(copy=False)


LOG_KEYS = (
    "episode",
    "utility",
    "td_mean_abs",
    "td_max_abs",
    "coverage",
    "length_mean",
    "updates_per_second",
)


def train(
    config: TrainConfig,
    problem: Problem | None = None,
    progress: Callable[[dict[str, float]], None] | None = None,
) -> TrainResult:
    """Run ``config.episodes`` learning episodes; ``progress`` gets each metric record."""
    t0 = time.perf_counter()
    if problem is None:
        problem = make_problem(config.problem, config.overrides)
    S, A = problem.n_states, problem.n_actions
    learner = build_learner(config, problem, S, A)
    sweeper = Sweeper(S, A, gamma=config.gamma, pq_min=config.pq_min) if config.sweeping else None
    rollout = Rollout(
        problem,
        build_policy(config, problem),
        batch=config.batch,
        seed=config.seed,
        t_max=config.t_max,
        gamma=config.gamma,
        start=sweeper,
        snapshot=learner.snapshot(copy=False),
    )
    sink = _LearnerSink(config, problem, learner, sweeper, progress)
    loop = RolloutLoop(
        rollout,
        sink,
        _LearnerSource(learner),
        update_every=config.update_every,
        budget=config.episodes,
    )
    loop.run()
    n = config.episodes
    return TrainResult(
        config=config,
        learner=learner,
        snapshot=learner.snapshot(),
        lengths=np.array(sink.lengths[:n], dtype=np.int64),
        returns=np.array(sink.returns[:n]),
        log={k: np.array(v) for k, v in sink.log.items()},
        updates_per_second=sink.rate.per_second,
        wall_time=time.perf_counter() - t0,
        visits=sink.visits.counts.copy(),
        extra=sweeper.stats() if sweeper is not None else {},
    )


# -- checkpoints ------------------------------------------------------------------------------
def save_checkpoint(path: str | os.PathLike, result: TrainResult) -> Path:
    """Write ``result`` atomically as one .npz (arrays plus a JSON metadata entry)."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {}
    for k, v in result.learner.state_dict().items():
        arrays[f"learner.{k}"] = np.asarray(v)
    arrays["curve.lengths"] = result.lengths
    arrays["curve.returns"] = result.returns
    for k, v in result.log.items():
        arrays[f"log.{k}"] = v
    if result.visits is not None:
        arrays["visits"] = result.visits
    cfg = dataclasses.asdict(result.config)
    ov = result.config.overrides
    cfg["overrides"] = None if ov is None else dict(ov)
    meta = {
        "schema": CHECKPOINT_SCHEMA,
        "config": cfg,
        "learner": result.learner.kind,
        "n_states": result.learner.n_states,
        "n_actions": result.learner.n_actions,
        "version": result.snapshot.version,
        "updates_per_second": result.updates_per_second,
        "wall_time": result.wall_time,
        "extra": result.extra,
    }
    arrays["meta.json"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def load_checkpoint(path: str | os.PathLike, problem: Problem | None = None) -> TrainResult:
    """Read a checkpoint written by ``save_checkpoint``.

    The learner is rebuilt from the saved config; pass ``problem`` to rebuild problem-derived
    shaping too (needed only to continue training with shaping).
    """
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(data.pop("meta.json").tobytes().decode())
    if meta.get("schema") != CHECKPOINT_SCHEMA:
        raise ValueError(
            f"checkpoint {path} has schema {meta.get('schema')}, expected {CHECKPOINT_SCHEMA}"
        )
    config = make_config(meta["config"], where=f" in checkpoint {path}")
    learner = build_learner(config, problem, meta["n_states"], meta["n_actions"])
    learner.load_state_dict(
        {k[len("learner.") :]: v for k, v in data.items() if k.startswith("learner.")}
    )
    return TrainResult(
        config=config,
        learner=learner,
        snapshot=learner.snapshot(),
        lengths=data["curve.lengths"],
        returns=data["curve.returns"],
        log={k[len("log.") :]: v for k, v in data.items() if k.startswith("log.")},
        updates_per_second=meta["updates_per_second"],
        wall_time=meta["wall_time"],
        visits=data.get("visits"),
        extra=meta.get("extra", {}),
    )
