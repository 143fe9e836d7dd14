"""Single-process trainer: one Rollout feeding one Learner, with checkpoints and TOML configs.

The loop is the distributed system folded into one process: the actor (``Rollout``) makes
transitions from the latest snapshot, the learner consumes them and publishes a new
snapshot. In-process the snapshot is a read-only view of the learner's table (no copy);
a distributed actor would receive copies instead. Metrics are recorded every
``record_every`` finished episodes under namespaced keys.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gpp.learning.behaviour import make_policy
from gpp.learning.learners import Learner, PolicySnapshot, make_learner
from gpp.learning.metrics import Rate, VisitCounter, coverage, utility
from gpp.learning.shaping import make_shaper
from gpp.learning.sparse import SparseTable, SparseVisitCounter, make_table
from gpp.learning.sweeping import Sweeper
from gpp.params import ParamError, build, param
from gpp.problems.base import Problem
from gpp.rollout import Rollout
from gpp.transitions import Transitions

CHECKPOINT_SCHEMA = 1


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run needs (ranges after Table 4.4 of the thesis)."""

    problem: str = param("maze", "problem name for gpp.problems.make")
    overrides: Mapping[str, Any] | None = None  # problem parameters (validated by the problem)
    learner: str = param(
        "q_lambda", "learning algorithm", choices=("q_lambda", "sarsa_lambda", "smdp_q")
    )
    alpha: float = param(0.5, "learning rate alpha", lo=0, hi=1, lo_open=True)
    alpha_d: float = param(
        0.0, "learning decay rate: alpha / (1 + alpha_d n(s,a)); 0 = constant", lo=0, hi=1
    )
    gamma: float = param(0.99, "discount factor gamma", lo=0, hi=1, lo_open=True, hi_open=True)
    lambda_: float = param(0.8, "eligibility trace parameter lambda", lo=0, hi=1)
    traces: str = param("replacing", "trace kind", choices=("replacing", "accumulating"))
    cut: str = param(
        "both",
        "Q(lambda) trace cut: exploratory per actor flag, learner table, or both",
        choices=("actor", "learner", "both"),
    )
    max_trace: int = param(
        128, "max trace entries kept per episode", lo=1, hi=1 << 16, integer=True
    )
    init: float = param(0.0, "initial Q value", lo=-1e6, hi=1e6)
    policy: str = param(
        "egreedy", "behaviour policy", choices=("egreedy", "linear", "decay", "pi3")
    )
    greedy_prob: float = param(
        0.8, "thesis epsilon: probability of the GREEDY action (egreedy, decay)", lo=0, hi=1
    )
    epsilon_min: float = param(0.2, "greedy probability at episode 0 (linear, pi3)", lo=0, hi=1)
    epsilon_max: float = param(0.8, "greedy probability at episode E (linear, pi3)", lo=0, hi=1)
    epsilon_d: float = param(
        1.0, "exploration decay rate: 1 - greedy_prob shrinks by this per episode", lo=0, hi=1
    )
    eta: float = param(0.5, "pi3 seeding weight: heuristic share of non-greedy actions", lo=0, hi=1)
    episodes: int = param(1000, "number of learning episodes E", lo=1, hi=10**9, integer=True)
    batch: int = param(16, "concurrent episodes B", lo=1, hi=1 << 16, integer=True)
    t_max: int = param(
        1000, "learning episode timeout (primitive steps)", lo=1, hi=10**9, integer=True
    )
    sweeping: bool = param(False, "prioritized sweeping on/off (pQ flag)")
    pq_min: float = param(0.0, "priority queue threshold pQ_min", lo=0, hi=1)
    shaping: str = param(
        "none", "reward shaping", choices=("none", "subgoal", "potential", "human_sim")
    )
    bonus: float = param(0.5, "subgoal shaping bonus per task (Eq. 4.15)", lo=-100, hi=100)
    w: float = param(0.0, "human reward weight w (Eq. 5.3)", lo=0, hi=1)
    update_every: int = param(
        1,
        "rollout steps gathered per learner update (1 = fully online)",
        lo=1,
        hi=1 << 16,
        integer=True,
    )
    seed: int = param(0, "random seed", lo=0, hi=2**63 - 1, integer=True)
    table: str = param(
        "auto",
        "value-table backend: dense array, sparse hash (stored entries only), or auto "
        "(dense while it fits table_budget)",
        choices=("auto", "dense", "sparse"),
    )
    table_budget: float = param(
        512.0, "memory budget of a dense table (MiB) for table=auto/dense", lo=1, hi=2**24
    )
    record_every: int = param(
        10, "finished episodes between metric records", lo=1, hi=10**9, integer=True
    )

    def check(self) -> None:
        """Reject combinations the ranges alone cannot catch."""
        if self.epsilon_min > self.epsilon_max:
            raise ParamError(
                f"parameter 'epsilon_min' = {self.epsilon_min} must be <= "
                f"'epsilon_max' = {self.epsilon_max}"
            )
        if self.overrides is not None and not isinstance(self.overrides, Mapping):
            raise ParamError("parameter 'overrides' must be a table of problem parameters")


def make_config(overrides: Mapping[str, Any] | None = None, *, where: str = "") -> TrainConfig:
    """A validated TrainConfig from defaults plus ``overrides``."""
    return build(TrainConfig, overrides, where=where)


def load_experiment(path: str | os.PathLike) -> TrainConfig:
    """Read a TOML experiment file onto TrainConfig.

    Top-level keys (or those of a ``[train]`` table) are TrainConfig fields; the
    ``[overrides]`` table holds the problem's own parameters. Errors name the field.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ParamError(f"cannot read experiment file {path}: {e}") from None
    if "train" in data:
        train = dict(data.pop("train"))
        if "overrides" in data:
            train["overrides"] = data.pop("overrides")
        data = {**data, **train}
    if "lambda" in data:  # TOML users write the thesis name
        data["lambda_"] = data.pop("lambda")
    return make_config(data, where=f" in {path}")


def make_problem(name: str, overrides: Mapping[str, Any] | None = None) -> Problem:
    """The problem by name, through the ``gpp.problems.make`` registry when it exists."""
    try:
        from gpp.problems import make  # type: ignore[attr-defined]
    except ImportError:
        make = None
    if make is not None:
        return make(name, **dict(overrides or {}))
    if name == "maze":
        from gpp.problems.maze import Maze

        return Maze(dict(overrides or {}))
    raise ParamError(f"parameter 'problem' = {name!r} is unknown (no problem registry yet)")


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
    table = make_table(
        config.table,
        n_states,
        n_actions,
        init=config.init,
        counts=config.alpha_d > 0,
        budget_mib=config.table_budget,
    )
    return make_learner(
        config.learner,
        n_states,
        n_actions,
        table=table,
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
    policy = build_policy(config, problem)
    sweeper = Sweeper(S, A, gamma=config.gamma, pq_min=config.pq_min) if config.sweeping else None
    rollout = Rollout(
        problem,
        policy,
        batch=config.batch,
        seed=config.seed,
        t_max=config.t_max,
        gamma=config.gamma,
        start=sweeper,
        snapshot=learner.snapshot(copy=False),
    )
    sparse = isinstance(learner.table, SparseTable)
    # A dense visit count is as large as the state space: sparse tables get sparse counts.
    visits = SparseVisitCounter(S) if sparse else VisitCounter(S)
    valid = problem.free_cells() if hasattr(problem, "free_cells") else None
    rate = Rate()
    lengths: list[int] = []
    returns: list[float] = []
    log: dict[str, list[float]] = {
        k: []
        for k in (
            "episode",
            "utility",
            "td_mean_abs",
            "td_max_abs",
            "coverage",
            "length_mean",
            "updates_per_second",
        )
    }
    td_sum = td_max = 0.0
    td_n = 0
    next_record = config.record_every
    pending: list = []
    while len(lengths) < config.episodes:
        pending.append(rollout.step())
        if len(pending) < config.update_every:
            for rec in rollout.pop_finished():
                lengths.append(rec.length)
                returns.append(rec.ret)
            continue
        batch = pending[0] if len(pending) == 1 else Transitions.concat(pending)
        pending = []
        visits.add(batch.s, batch.s2)
        if sweeper is not None:
            sweeper.prioritize(batch, learner.table, learner.shaper.shape(batch))
        with rate.timing(len(batch)):
            stats = learner.update(batch)
        rollout.set_snapshot(learner.snapshot(copy=False))
        td_sum += stats["td_mean_abs"] * stats["updates"]
        td_n += stats["updates"]
        td_max = max(td_max, stats["td_max_abs"])
        for rec in rollout.pop_finished():
            lengths.append(rec.length)
            returns.append(rec.ret)
        if len(lengths) >= next_record or len(lengths) >= config.episodes:
            if sparse:
                util, cover = visits.utility(learner.table), visits.coverage()
            else:
                util = utility(learner.table.view(), visits.frequency())
                cover = coverage(visits.seen, valid)
            record = {
                "episode": float(len(lengths)),
                "utility": util,
                "td_mean_abs": td_sum / td_n if td_n else 0.0,
                "td_max_abs": td_max,
                "coverage": cover,
                "length_mean": float(np.mean(lengths[-config.record_every :])),
                "updates_per_second": rate.per_second,
            }
            for k, v in record.items():
                log[k].append(v)
            td_sum = td_max = 0.0
            td_n = 0
            next_record = len(lengths) + config.record_every
            if progress is not None:
                progress({f"charts/{k}": v for k, v in record.items()})
    if pending:  # steps gathered after the last record: learn from them too
        batch = Transitions.concat(pending)
        visits.add(batch.s, batch.s2)
        with rate.timing(len(batch)):
            learner.update(batch)
    n = config.episodes
    return TrainResult(
        config=config,
        learner=learner,
        snapshot=learner.snapshot(),
        lengths=np.array(lengths[:n], dtype=np.int64),
        returns=np.array(returns[:n]),
        log={k: np.array(v) for k, v in log.items()},
        updates_per_second=rate.per_second,
        wall_time=time.perf_counter() - t0,
        visits=visits.counts.copy(),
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
