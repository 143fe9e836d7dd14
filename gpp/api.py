"""A few-line Python API for notebooks: train, load a checkpoint, act, policy-test, and
find the Rerun recording of a fleet run.

    import gpp

    run = gpp.learn("vrp", m=2, episodes=20_000)     # what `gpp train vrp m=2` runs
    policy = gpp.load(run.checkpoint)                 # or gpp.load("latest"), a run folder
    actions = policy.act(policy.observe(policy.reset(8, seed=0)))   # a batch of 8 states
    print(policy.table(policy.test(episodes=100)))    # vs greedy (and the optimum)
    gpp.recording()                                   # the newest `gpp up` run.rrd

``learn`` starts from the same tuned defaults as the command line (``gpp.config``), so a
notebook and `gpp train` agree; keyword arguments are learning fields (``TrainConfig``) or
problem parameters (`gpp problems NAME`), told apart by name. It writes the run folder
``runs/<id>`` (checkpoint, metrics, run.json) as `gpp train` does, unless ``out=False``.

(The function is ``gpp.learn``, not ``gpp.train``: ``gpp.train`` is the trainer module.)
No transport or UI is imported here: a notebook that only trains never loads Zenoh or Rerun.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gpp import runs as _runs
from gpp.config import (
    TEST_EPISODES,
    TEST_SEED,
    TrainConfig,
    make_config,
    run_defaults,
    with_given,
)
from gpp.params import ParamError

__all__ = ["Policy", "Run", "learn", "load", "policy_test", "recording"]

_FIELDS = {f.name for f in dataclasses.fields(TrainConfig)} - {"problem", "overrides"}


@dataclass
class Run:
    """What ``learn`` returns: where the run was written and the policy it learned."""

    folder: Path | None
    checkpoint: Path | None
    policy: Policy
    wall_time: float
    lengths: np.ndarray  # episode lengths in finishing order (the learning curve)

    @property
    def config(self) -> TrainConfig:
        return self.policy.config


class Policy:
    """A learned value table with its problem: greedy actions for batches of states."""

    def __init__(self, config: TrainConfig, q: np.ndarray, source: str = "", counts=None):
        # counts: the learner's update counts (None where it kept none), for the rows a
        # problem fits to the table (vrp-agent's learned_factored).
        self.config, self.q, self.source, self.counts = config, q, source, counts
        self._problem = None

    def __repr__(self) -> str:
        return f"Policy({self.config.learner} on {self.config.problem}, {self.source or 'memory'})"

    @property
    def problem(self):
        """The problem the table was learned on (built on first use)."""
        if self._problem is None:
            from gpp.train import make_problem

            self._problem = make_problem(self.config.problem, self.config.overrides)
        return self._problem

    def reset(self, batch: int = 1, seed: int = 0):
        """``batch`` fresh episodes (a ``gpp.problems.base.Batch``), seeded."""
        return self.problem.reset(np.random.default_rng(seed), int(batch))

    def observe(self, state) -> np.ndarray:
        """The abstract state index J of every episode in ``state``."""
        return self.problem.observe(state)

    def act(self, states, episodes=None) -> np.ndarray:
        """The greedy action of each state. ``states``: abstract state indices (ints, any
        shape of one dimension) or a problem ``Batch``. Options the problem marks invalid
        are never chosen; given the ``Batch`` (as ``states`` or ``episodes``), states the
        table never learned defer to the greedy heuristic, as in the policy test."""
        from gpp.evaluation import table_policy
        from gpp.problems.base import Batch

        if isinstance(states, Batch):
            episodes, states = states, self.observe(states)
        s = np.asarray(states)
        if s.ndim != 1 or not np.issubdtype(s.dtype, np.integer):
            raise ParamError(
                f"states must be a 1-d array of abstract state indices (got shape {s.shape}, "
                f"{s.dtype}) or a Batch from policy.reset(); see policy.observe"
            )
        n = self.q.shape[0]
        if len(s) and (s.min() < 0 or s.max() >= n):
            raise ParamError(f"states must be in [0, {n}): this problem has {n:,} states")
        if episodes is not None:
            return table_policy(self.q)(self.problem, episodes, s)
        rows = np.asarray(self.q[s])
        valid = getattr(self.problem, "valid_actions", None)
        return (np.where(valid(s), rows, -np.inf) if valid else rows).argmax(axis=1)

    def test(self, episodes: int = TEST_EPISODES, seed: int = TEST_SEED) -> list[dict]:
        """The policy test of `gpp test`: rows for learned, greedy (and optimal)."""
        return policy_test(self, episodes=episodes, seed=seed)

    def table(self, rows: list[dict]) -> str:
        """The rows as `gpp test` prints them, with the legend in this problem's units."""
        from gpp.evaluation import format_table

        return format_table(rows, self.problem.length_unit)


def _config(problem: str, kwargs: Mapping[str, Any], params: Mapping[str, Any] | None):
    from gpp.problems import params_class

    names = {f.name for f in dataclasses.fields(params_class(problem))}
    base, given = run_defaults(problem), {}
    for key, value in kwargs.items():
        if key in _FIELDS and key in names:
            raise ParamError(
                f"'{key}' is both a learning field and a parameter of '{problem}': pass the "
                f"problem's as params={{'{key}': ...}}"
            )
        if key in _FIELDS:
            given[key] = value
        elif key in names:
            base["overrides"][key] = value
        else:
            raise ParamError(
                f"unknown argument '{key}': neither a learning field (gpp train --help) nor a "
                f"parameter of '{problem}' (gpp problems {problem})"
            )
    base["overrides"].update(params or {})
    return make_config(with_given(base, given))


def learn(
    problem: str = "vrp",
    *,
    out: str | os.PathLike | bool | None = None,
    params: Mapping[str, Any] | None = None,
    **kwargs: Any,
) -> Run:
    """Train in this process, as `gpp train` does; returns the ``Run``.

    ``out``: the run folder (default a new ``runs/<id>``, also made ``runs/latest``);
    ``False`` writes nothing."""
    from gpp.train import make_problem, save_checkpoint, train

    config = _config(problem, kwargs, params)
    prob = make_problem(config.problem, config.overrides)
    folder = lock = None
    if out is not False:
        # Absolute: a notebook that changes directory later still finds its run.
        folder = (Path(out) if out else _runs.ROOT / _runs.new_run_id()).absolute()
        lock = _runs.RunLock(folder).acquire("run folder")
        _runs.write_run_json(folder, kind="train", problem=problem, started=time.time())
        if not out:
            _runs.set_latest(folder)
    try:
        result = train(config, problem=prob)
        checkpoint = None
        if folder is not None:
            checkpoint = save_checkpoint(folder / "checkpoint.npz", result)
            log = {k: v.tolist() for k, v in result.log.items()}
            cfg = dataclasses.asdict(config) | {"overrides": dict(config.overrides or {})}
            (folder / "metrics.json").write_text(
                json.dumps({"config": cfg, "wall_time": result.wall_time, "log": log})
            )
            _runs.write_run_json(folder, ended=time.time(), episodes=len(result.lengths))
    finally:
        if lock is not None:
            lock.release()
    policy = Policy(config, result.snapshot.q, str(checkpoint or ""), result.learner.counts)
    policy._problem = prob
    return Run(folder, checkpoint, policy, result.wall_time, result.lengths)


def _checkpoint_path(where: str | os.PathLike) -> Path:
    """A checkpoint file, a run folder, a run name under runs/, or "latest"."""
    p = Path(where)
    if not p.exists() and not p.is_absolute() and len(p.parts) == 1:
        name = _runs.latest() if str(where) == "latest" else str(where)
        if name is None:
            raise ParamError("there is no runs/latest: train or start a run first (gpp runs)")
        p = _runs.ROOT / name
    return (p / "checkpoint.npz" if p.is_dir() else p).absolute()


def load(where: str | os.PathLike = "latest") -> Policy:
    """The policy in a checkpoint (``CheckpointError``, one line, if it cannot be read)."""
    from gpp.train import load_checkpoint

    path = _checkpoint_path(where)
    result = load_checkpoint(path)
    return Policy(result.config, result.snapshot.q, str(path), result.learner.counts)


def policy_test(
    policy: Policy | str | os.PathLike, episodes: int = TEST_EPISODES, seed: int = TEST_SEED
) -> list[dict]:
    """Learned vs greedy (vs the exact optimum where defined) on seeded test episodes."""
    from gpp.evaluation import policy_report

    if not isinstance(policy, Policy):
        policy = load(policy)
    if episodes < 1:
        raise ParamError(f"parameter 'episodes' = {episodes} is out of range: must be >= 1")
    _, rows = policy_report(policy.problem, policy.q, episodes, seed, counts=policy.counts)
    return rows


def recording(run: str | os.PathLike | None = None) -> Path:
    """The Rerun recording of a `gpp up` run: ``run`` a run name, folder, .rrd file or
    "latest"; by default the newest run under runs/ that has one (a `gpp train` in
    between records nothing). Open it with ``rerun PATH``. A resumed run has segments
    beside it (run.1.rrd, ...) that share its recording id."""
    if run is None:
        found = [r.path for r in _runs.list_runs() if (r.path / "run.rrd").is_file()]
        if not found:
            raise ParamError("no run under runs/ has a Rerun recording: start one with gpp up")
        return (found[0] / "run.rrd").absolute()
    p = Path(run)
    if not p.exists() and not p.is_absolute() and len(p.parts) == 1:
        name = _runs.latest() if str(run) == "latest" else str(run)
        if name is None:
            raise ParamError("there is no runs/latest: start a fleet first (gpp up)")
        p = _runs.ROOT / name
    rrd = p / "run.rrd" if p.is_dir() else p
    if not rrd.is_file():
        raise ParamError(f"no Rerun recording at '{rrd}' (gpp up records one unless --no-record)")
    return rrd.absolute()
