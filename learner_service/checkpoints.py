"""Learner checkpoints: ``gpp.train.save_checkpoint`` files plus the service's own state.

The file is an ordinary trainer checkpoint (``gpp test`` and ``gpp.train.load_checkpoint``
read it); the de-duplication state, actor table and counters ride in its metadata under
``extra["service"]``, so one atomic ``os.replace`` covers the tables and the dedup state
together (a crash can never pair new tables with old sequence numbers).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from gpp.learning.learners import Learner, PolicySnapshot
from gpp.problems.base import Problem
from gpp.train import TrainConfig, TrainResult, load_checkpoint, save_checkpoint

FILENAME = "checkpoint.npz"


def checkpoint_path(directory: str | Path) -> Path:
    return Path(directory) / FILENAME


def save(
    path: Path,
    config: TrainConfig,
    learner: Learner,
    service: dict[str, Any],
    lengths: np.ndarray,
    returns: np.ndarray,
    *,
    log: dict[str, np.ndarray] | None = None,
    wall_time: float = 0.0,
    updates_per_second: float = 0.0,
) -> Path:
    """Write everything atomically (via ``save_checkpoint``)."""
    result = TrainResult(
        config=config,
        learner=learner,
        snapshot=PolicySnapshot(learner.version, learner.table.view(), {}),
        lengths=np.asarray(lengths, dtype=np.int64),
        returns=np.asarray(returns, dtype=np.float64),
        log=dict(log or {}),
        updates_per_second=updates_per_second,
        wall_time=wall_time,
        extra={"service": service},
    )
    return save_checkpoint(path, result)


def load(path: Path, problem: Problem) -> tuple[TrainResult, dict[str, Any]]:
    """The trainer result and the service state (empty for a plain trainer checkpoint)."""
    result = load_checkpoint(path, problem)
    service = dict(result.extra.get("service", {})) if isinstance(result.extra, dict) else {}
    return result, service
