"""Single-process trainer: one Rollout feeding one Learner, with checkpoints.

The distributed system folded into one process: ``gpp.loop.RolloutLoop``, the loop every
actor process runs, with an in-memory sink (the learner learns each group at once) and an
in-memory source (a read-only view of the learner's table, no copy; a distributed actor
receives copies instead). Metrics are recorded every ``record_every`` finished episodes
under namespaced keys. The config (``TrainConfig``) lives in ``gpp.config``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gpp import kernels

# The config lives in gpp.config; these names stay importable from here.
from gpp.config import TrainConfig, make_config
from gpp.config import load_experiment as load_experiment
from gpp.learning.behaviour import make_policy
from gpp.learning.learners import Learner, PolicySnapshot, make_learner
from gpp.learning.metrics import Rate, VisitCounter, coverage
from gpp.learning.shaping import make_shaper
from gpp.learning.sparse import SparseVisitCounter, is_sparse_table, make_table
from gpp.learning.sweeping import Sweeper
from gpp.loop import RolloutLoop
from gpp.params import ParamError
from gpp.problems.base import Problem
from gpp.rollout import FinishedEpisodes, Rollout
from gpp.transitions import Transitions

CHECKPOINT_SCHEMA = 2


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
    table = make_table(
        config.table,
        n_states,
        n_actions,
        init=config.init,
        counts=config.alpha_d > 0,
        budget_mib=config.table_budget,
    )
    learner = make_learner(
        # rollout_pi's learner is SMDP-Q: its rows are terminated one-step targets.
        "smdp_q" if config.learner == "rollout_pi" else config.learner,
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
    # Dense SMDP-Q with visit counts updates in one compiled pass when its kernel is loaded
    # (SMDPQ._fused_wave): loaded here from numba's cache, never compiled by a learner.
    if learner.kind == "smdp_q" and isinstance(learner.counts, np.ndarray) and kernels.cached():
        kernels.warm_update()
    return learner


def build_policy(config: TrainConfig, problem: Problem):
    """The behaviour policy a config describes (shared by the trainer and actors)."""
    if config.policy == "lookahead":
        from gpp.learning.rollout_pi import LookaheadBehaviour

        return LookaheadBehaviour(
            problem,
            timeout=config.t_max,
            crn=config.lookahead_crn,
            objective=config.lookahead_objective,
            follow=config.lookahead_follow,
        )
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


def build_rollout(config: TrainConfig, problem: Problem, policy, **kw) -> Rollout:
    """The rollout a config describes (shared by the trainer and actors): the plain one,
    or for ``learner=rollout_pi`` the one whose steps are advantage rows."""
    cls = Rollout
    if config.learner == "rollout_pi":
        from gpp.learning.rollout_pi import AdvantageRollout

        cls = AdvantageRollout
    return cls(
        problem,
        policy,
        batch=kw.pop("batch", config.batch),
        t_max=config.t_max,
        gamma=config.gamma,
        **kw,
    )


class _LearnerSink:
    """The in-process sink: each group of steps is learned at once, and recorded."""

    def __init__(
        self, config: TrainConfig, problem: Problem, learner, sweeper, progress, intra=None
    ):
        self.config, self.learner, self.sweeper, self.progress = config, learner, sweeper, progress
        self.intra = intra  # IntraOption: its queued rows are learned after each batch
        self.sparse = is_sparse_table(learner.table)
        # A dense visit count is as large as the state space: sparse tables get sparse counts.
        counter = SparseVisitCounter if self.sparse else VisitCounter
        self.visits = counter(problem.n_states)
        self.valid = problem.free_cells() if hasattr(problem, "free_cells") else None
        self.rate = Rate()
        self.lengths: list[int] = []
        self.returns: list[float] = []
        self.log: dict[str, list[float]] = {k: [] for k in LOG_KEYS}
        self.td_sum = self.td_max = 0.0
        self.td_n = 0
        self.next_record = config.record_every
        self.intra_updates = 0

    def write(self, batch: Transitions, finished: FinishedEpisodes) -> None:
        learner = self.learner
        self.visits.add(batch.s, batch.s2)
        if self.sweeper is not None:
            self.sweeper.prioritize(batch, learner.table, learner.shaper.shape(batch))
        with self.rate.timing(len(batch)):
            stats = learner.update(batch)
        extra = self.intra.pop() if self.intra is not None else None
        if extra is not None and len(extra):
            with self.rate.timing(len(extra)):
                more = learner.update(extra)
            self.intra_updates += more["updates"]
        self.td_sum += stats["td_mean_abs"] * stats["updates"]
        self.td_n += stats["updates"]
        self.td_max = max(self.td_max, stats["td_max_abs"])
        self.lengths += finished.length.tolist()
        self.returns += finished.ret.tolist()
        n = len(self.lengths)
        if n >= self.next_record or n >= self.config.episodes:
            self.record()

    def record(self) -> None:
        if self.sparse:
            util, cover = self.visits.utility(self.learner.table), self.visits.coverage()
        else:
            util = self.visits.utility(self.learner.table.view())
            cover = coverage(self.visits.seen, self.valid)
        record = {
            "episode": float(len(self.lengths)),
            "utility": util,
            "td_mean_abs": self.td_sum / self.td_n if self.td_n else 0.0,
            "td_max_abs": self.td_max,
            "coverage": cover,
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
    stop: Callable[[], bool] | None = None,
) -> TrainResult:
    """Run ``config.episodes`` learning episodes; ``progress`` gets each metric record.

    ``stop`` (a Ctrl-C): once it is true the run ends after the current step, with every
    step taken learned; the result holds the episodes finished by then and says
    ``extra["stopped_at"]`` (the budget was not reached)."""
    t0 = time.perf_counter()
    if problem is None:
        problem = make_problem(config.problem, config.overrides)
    intra = None
    if config.intra_option:
        from gpp.learning.intra_option import IntraOption, check_supported

        check_supported(problem, config.learner)
        problem = intra = IntraOption(problem)
    S, A = problem.n_states, problem.n_actions
    learner = build_learner(config, problem, S, A)
    sweeper = Sweeper(S, A, gamma=config.gamma, pq_min=config.pq_min) if config.sweeping else None
    rollout = build_rollout(
        config,
        problem,
        build_policy(config, problem),
        seed=config.seed,
        start=sweeper,
        snapshot=learner.snapshot(copy=False),
    )
    sink = _LearnerSink(config, problem, learner, sweeper, progress, intra)
    loop = RolloutLoop(
        rollout,
        sink,
        _LearnerSource(learner),
        update_every=config.update_every,
        budget=config.episodes,
    )
    loop.run(stop)
    n = config.episodes
    stopped = len(sink.lengths) < n
    return TrainResult(
        config=config,
        learner=learner,
        snapshot=learner.snapshot(),
        lengths=np.array(sink.lengths[:n], dtype=np.float64),
        returns=np.array(sink.returns[:n]),
        log={k: np.array(v) for k, v in sink.log.items()},
        updates_per_second=sink.rate.per_second,
        wall_time=time.perf_counter() - t0,
        visits=sink.visits.counts.copy(),
        extra={
            **(sweeper.stats() if sweeper is not None else {}),
            **({"intra_option_updates": float(sink.intra_updates)} if intra else {}),
            **({"stopped_at": float(len(sink.lengths))} if stopped else {}),
        },
    )


# -- checkpoints ------------------------------------------------------------------------------
# Schema 2: members deflate-compressed (np.savez_compressed; a default vrp table of 64 MB is
# mostly untouched states and shrinks to well under a megabyte), ``sha256`` of every array
# in the metadata, ``episodes`` trained. Schema 1 files (uncompressed, no checksum) still load.
READABLE_SCHEMAS = (1, 2)
TMP_MARK = ".tmp-"  # temporary files are ".<name>.tmp-<pid>" next to the checkpoint


class CheckpointError(ParamError):
    """A checkpoint that cannot be read or must not be written; one line naming the file."""


def _digest(arrays: Mapping[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(f"{k}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.reshape(-1).view(np.uint8))
    return h.hexdigest()


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def clean_stale_tmp(directory: str | os.PathLike) -> list[Path]:
    """Remove ``.<name>.tmp-<pid>`` files of processes that no longer run (a kill during a
    write leaves one; 20 kills left 315 MB); returns what was removed."""
    removed = []
    try:
        entries = list(Path(directory).iterdir())
    except OSError:
        return removed
    for p in entries:
        name = p.name
        if not name.startswith(".") or TMP_MARK not in name:
            continue
        pid = name.rsplit(TMP_MARK, 1)[1]
        if not pid.isdigit() or int(pid) == os.getpid() or _pid_alive(int(pid)):
            continue
        try:
            p.unlink()
            removed.append(p)
        except OSError:
            pass
    return removed


def checkpoint_episodes(path: str | os.PathLike) -> int | None:
    """Episodes trained by the checkpoint at ``path`` (None if there is no readable one);
    reads only the metadata, not the tables."""
    try:
        with zipfile.ZipFile(path) as z:
            meta = json.loads(np.lib.format.read_array(z.open("meta.json.npy")).tobytes())
            if "episodes" in meta:
                return int(meta["episodes"])
            with z.open("curve.lengths.npy") as f:  # schema 1: the curve's length
                major, _ = np.lib.format.read_magic(f)
                read = (
                    np.lib.format.read_array_header_1_0
                    if major == 1
                    else np.lib.format.read_array_header_2_0
                )
                return int(read(f)[0][0])
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError):
        return None


def _fsync_dir(directory: Path) -> None:
    """Make the rename durable: without it a power cut can bring back the old name."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def refuse_less_trained(path: str | os.PathLike, episodes: int, held: int | None) -> None:
    """``CheckpointError`` if the checkpoint at ``path``, which has trained ``held``
    episodes (None: there is none), has trained more than ``episodes``."""
    if held is not None and held > episodes:
        raise CheckpointError(
            f"checkpoint '{path}' holds {held:,} trained episodes, more than this run's "
            f"{episodes:,}; it is not overwritten (resume it or write elsewhere)"
        )


def checkpoint_arrays(result: TrainResult, episodes: int | None = None) -> dict[str, np.ndarray]:
    """The members of ``result``'s checkpoint file, metadata and checksum included, for
    ``np.savez_compressed`` (``save_checkpoint``, or a writer that puts the bytes on disk
    itself: the learner service's)."""
    episodes = len(result.lengths) if episodes is None else int(episodes)
    arrays: dict[str, np.ndarray] = {}
    for k, v in result.learner.state_dict().items():
        arrays[f"learner.{k}"] = np.asarray(v)
    arrays["curve.lengths"] = np.asarray(result.lengths)
    arrays["curve.returns"] = np.asarray(result.returns)
    for k, v in result.log.items():
        arrays[f"log.{k}"] = np.asarray(v)
    if result.visits is not None:
        arrays["visits"] = np.asarray(result.visits)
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
        "episodes": episodes,
        "updates_per_second": result.updates_per_second,
        "wall_time": result.wall_time,
        "extra": result.extra,
        "sha256": _digest(arrays),
    }
    arrays["meta.json"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    return arrays


def save_checkpoint(
    path: str | os.PathLike,
    result: TrainResult,
    *,
    episodes: int | None = None,
    overwrite_more_trained: bool = False,
) -> Path:
    """Write ``result`` atomically as one compressed .npz (arrays plus a JSON metadata
    entry with a checksum): a temporary file in the same directory, fsynced, renamed over
    ``path``, the directory fsynced. ``episodes``: how many episodes the result has trained
    (default: its curve's length). A checkpoint at ``path`` that has trained more episodes
    is not overwritten (``CheckpointError``) unless ``overwrite_more_trained``. ``OSError``
    (disk full, read-only) propagates; no temporary file is left behind."""
    path = Path(path)
    episodes = len(result.lengths) if episodes is None else int(episodes)
    if not overwrite_more_trained:
        refuse_less_trained(path, episodes, checkpoint_episodes(path))
    arrays = checkpoint_arrays(result, episodes)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_tmp(path.parent)
    tmp = path.with_name(f".{path.name}{TMP_MARK}{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    finally:
        try:
            tmp.unlink()
        except OSError:  # renamed (the normal case), or the directory refuses us
            pass
    return path


def _read_checkpoint(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Arrays and metadata of ``path``, or ``CheckpointError`` saying what is wrong."""

    def bad(what: str) -> CheckpointError:
        return CheckpointError(f"checkpoint '{path}' cannot be read: {what}")

    if path.is_dir():
        raise bad("it is a directory, not a checkpoint file (give the .npz file inside it)")
    if not path.exists():
        raise bad("it does not exist")
    try:
        size = path.stat().st_size
        if size == 0:
            raise bad("it is empty (0 bytes): it was never completely written")
        if not zipfile.is_zipfile(path):
            with open(path, "rb") as f:
                head = f.read(4)
            if head.startswith(b"PK"):
                raise bad(f"it is truncated or corrupt ({size:,} bytes, the archive is incomplete)")
            raise bad("it is not a checkpoint (not an .npz archive written by gpp)")
        with np.load(path, allow_pickle=False) as z:
            if "meta.json" not in z.files:
                raise bad("it is an .npz archive but not a gpp checkpoint (no metadata)")
            data = {k: z[k] for k in z.files}
    except CheckpointError:
        raise
    except OSError as exc:
        raise bad(f"{exc.strerror or exc}") from None
    except (ValueError, zipfile.BadZipFile, EOFError, KeyError) as exc:
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise bad(f"it is truncated or corrupt ({why})") from None
    try:
        meta = json.loads(data.pop("meta.json").tobytes().decode())
    except (ValueError, UnicodeDecodeError):
        raise bad("its metadata is unreadable (corrupt)") from None
    if not isinstance(meta, dict) or meta.get("schema") not in READABLE_SCHEMAS:
        schema = meta.get("schema") if isinstance(meta, dict) else None
        raise bad(f"it has schema {schema!r}; this gpp reads schemas {READABLE_SCHEMAS}")
    if "sha256" in meta and _digest(data) != meta["sha256"]:
        raise bad("it fails its checksum (changed or damaged after it was written)")
    return data, meta


def load_checkpoint(path: str | os.PathLike, problem: Problem | None = None) -> TrainResult:
    """Read a checkpoint written by ``save_checkpoint``.

    The learner is rebuilt from the saved config; pass ``problem`` to rebuild problem-derived
    shaping too (needed only to continue training with shaping). Any problem with the file
    (missing, a directory, empty, truncated, not a checkpoint, bad checksum) is one
    ``CheckpointError`` line naming the file.
    """
    path = Path(path)
    data, meta = _read_checkpoint(path)
    try:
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
    except CheckpointError:
        raise
    except (KeyError, ValueError, TypeError) as exc:
        raise CheckpointError(
            f"checkpoint '{path}' cannot be read: it is incomplete ({type(exc).__name__}: "
            f"{str(exc).splitlines()[0] if str(exc) else ''})"
        ) from None
