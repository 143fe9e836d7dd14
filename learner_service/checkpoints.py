"""Learner checkpoints: ``gpp.train.save_checkpoint`` files plus the service's own state.

The file is an ordinary trainer checkpoint (``gpp test`` and ``gpp.train.load_checkpoint``
read it); the de-duplication state, actor table and counters ride in its metadata under
``extra["service"]``, so one atomic ``os.replace`` covers the tables and the dedup state
together (a crash can never pair new tables with old sequence numbers).

Writing can fail (disk full, read-only, removed directory): the service reports it in one
line, counts it and keeps learning; ``preflight`` says so at start-up already, and removes
temporary files that killed writers left behind.
"""

from __future__ import annotations

import copy
import os
import shutil
import sys
import threading
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from gpp.learning.learners import Learner, PolicySnapshot
from gpp.problems.base import Problem
from gpp.train import (
    TMP_MARK,
    CheckpointError,
    TrainConfig,
    TrainResult,
    checkpoint_episodes,
    clean_stale_tmp,
    load_checkpoint,
    save_checkpoint,
)

__all__ = [
    "CheckpointError",
    "CheckpointWriter",
    "checkpoint_path",
    "freeze",
    "load",
    "preflight",
    "write",
]

FILENAME = "checkpoint.npz"


def checkpoint_path(directory: str | Path) -> Path:
    return Path(directory) / FILENAME


class FrozenLearner:
    """The learner's state at one instant, for a write on another thread: the learning
    loop goes on while the checkpoint is compressed and written (about 1 s for the default
    vrp table), and the file still pairs these tables with the dedup state of the same
    instant. Quacks like ``Learner`` for ``save_checkpoint``."""

    def __init__(self, learner: Learner):
        self.kind, self.version = learner.kind, learner.version
        self.n_states, self.n_actions = learner.n_states, learner.n_actions
        # state_dict() copies the tables; anything it returns as a view is copied here.
        self._state = {
            k: v if isinstance(v, np.ndarray) and v.flags.owndata else np.array(v, copy=True)
            for k, v in learner.state_dict().items()
        }

    def state_dict(self) -> dict[str, np.ndarray]:
        return self._state


def freeze(
    config: TrainConfig,
    learner: Learner,
    service: dict[str, Any],
    lengths: np.ndarray,
    returns: np.ndarray,
    *,
    log: dict[str, np.ndarray] | None = None,
    wall_time: float = 0.0,
    updates_per_second: float = 0.0,
) -> TrainResult:
    """Everything a checkpoint holds, copied now (the caller may go on changing it)."""
    frozen = FrozenLearner(learner)
    return TrainResult(
        config=config,
        learner=frozen,  # type: ignore[arg-type]
        snapshot=PolicySnapshot(frozen.version, frozen.state_dict()["q"], {}),
        lengths=np.array(lengths, dtype=np.float64),
        returns=np.array(returns, dtype=np.float64),
        log={k: np.array(v) for k, v in (log or {}).items()},
        updates_per_second=updates_per_second,
        wall_time=wall_time,
        extra={"service": copy.deepcopy(service)},
    )


def write(path: Path, result: TrainResult, episodes: int | None = None) -> Path:
    """Write a ``freeze`` result atomically (via ``save_checkpoint``); a checkpoint there
    that has trained more ``episodes`` is kept (``CheckpointError``)."""
    return save_checkpoint(path, result, episodes=episodes)


def load(path: Path, problem: Problem) -> tuple[TrainResult, dict[str, Any]]:
    """The trainer result and the service state (empty for a plain trainer checkpoint)."""
    result = load_checkpoint(path, problem)
    service = dict(result.extra.get("service", {})) if isinstance(result.extra, dict) else {}
    return result, service


def preflight(directory: Path, need_bytes: int, episodes: int) -> list[str]:
    """Problems with writing checkpoints to ``directory``, one line each (empty: none).

    Removes stale temporary files first; then checks that the directory can be created and
    written, that it has ``need_bytes`` free (the uncompressed state: an upper bound of one
    checkpoint, which exists next to the old one while it is written), and whether the
    checkpoint already there has trained more than ``episodes`` (then it is kept).
    """
    directory = Path(directory)
    problems = []
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return [f"checkpoint directory '{directory}' cannot be created ({exc.strerror or exc})"]
    for p in clean_stale_tmp(directory):
        problems.append(f"removed '{p.name}', a temporary file a killed writer left behind")
    probe = directory / f".{FILENAME}.probe{TMP_MARK}{os.getpid()}"
    try:
        with open(probe, "wb") as f:
            f.write(b"\0")
            f.flush()
            os.fsync(f.fileno())
    except OSError as exc:
        problems.append(
            f"checkpoint directory '{directory}' is not writable ({exc.strerror or exc})"
        )
    finally:
        try:
            probe.unlink()
        except OSError:
            pass
    try:
        free = shutil.disk_usage(directory).free
    except OSError:
        free = None
    if free is not None and free < need_bytes:
        problems.append(
            f"checkpoint directory '{directory}' has {free / 1e6:,.1f} MB free; a checkpoint "
            f"can need up to {need_bytes / 1e6:,.1f} MB"
        )
    held = checkpoint_episodes(checkpoint_path(directory))
    if held is not None and held > episodes:
        problems.append(
            f"'{checkpoint_path(directory)}' holds {held:,} trained episodes, more than this "
            f"run's {episodes:,}: it is kept until this run has trained more (use --resume to "
            "continue it, or another --checkpoint-dir)"
        )
    return problems


class CheckpointWriter:
    """The learner's periodic and final checkpoints into one directory.

    A failure (disk full, read-only, a more-trained checkpoint in the way) is reported in
    one line and counted, never raised: the run is worth more than one checkpoint, and the
    next attempt may succeed. The state is frozen by the caller on the loop's thread;
    ``wait=False`` compresses and writes it on a background thread (one write at a time;
    a period that finds the previous write still running is skipped, counted as ``busy``).
    """

    def __init__(self, directory: Path):
        self.path = checkpoint_path(directory)
        self.counts: Counter[str] = Counter()  # written, failed, withheld, busy
        self.last: str | None = None  # path of the last write, None if it failed
        self._said: set[str] = set()
        self._thread: threading.Thread | None = None

    def preflight(self, need_bytes: int, episodes: int) -> None:
        """Say at start-up what will go wrong with checkpoints (the run starts anyway)."""
        for line in preflight(self.path.parent, need_bytes, episodes):
            print(f"learner: {line}", file=sys.stderr, flush=True)

    def busy(self, wait: bool) -> bool:
        """Whether a background write is still running (``wait``: join it first)."""
        if self._thread is None or not self._thread.is_alive():
            return False
        if wait:
            self._thread.join()
            return False
        self.counts["busy"] += 1
        return True

    def save(self, result: TrainResult, episodes: int, wait: bool = True) -> Path | None:
        if wait:
            return self._write(result, episodes)
        self._thread = threading.Thread(target=self._write, args=(result, episodes), daemon=True)
        self._thread.start()
        return None

    def _write(self, result: TrainResult, episodes: int) -> Path | None:
        try:
            write(self.path, result, episodes)
        except CheckpointError as exc:
            self._failed("withheld", str(exc))
            return None
        except OSError as exc:
            self._failed(
                "failed", f"checkpoint not written to '{self.path}': {exc.strerror or exc}"
            )
            return None
        except Exception as exc:  # on the writer thread nothing else would report it
            self._failed("failed", f"checkpoint not written to '{self.path}': {exc!r}")
            return None
        self.counts["written"] += 1
        self.last = str(self.path)
        return self.path

    def _failed(self, key: str, line: str) -> None:
        """One line per kind of checkpoint trouble, then every 10th occurrence."""
        self.last = None
        self.counts[key] += 1
        n = self.counts[key]
        if key not in self._said or n % 10 == 0:
            self._said.add(key)
            print(f"learner: {line} ({key} {n}); learning continues", file=sys.stderr, flush=True)
