"""Learner checkpoints: ``gpp.train.save_checkpoint`` files plus the service's own state.

The file is an ordinary trainer checkpoint (``gpp test`` and ``gpp.train.load_checkpoint``
read it; the same members, ``gpp.train.checkpoint_arrays``); the de-duplication state,
actor table and counters ride in its metadata under ``extra["service"]``, so one atomic
``os.replace`` covers the tables and the dedup state together (a crash can never pair new
tables with old sequence numbers). The file is put on disk by a child process
(``checkpoint_child.py``), so that a slow disk can be given up on (``CheckpointWriter``).

Writing can fail (disk full, read-only, removed directory): the service reports it in one
line, counts it and keeps learning; ``preflight`` says so at start-up already, and removes
temporary files that killed writers left behind.
"""

from __future__ import annotations

import copy
import io
import os
import shutil
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from gpp.learning.learners import Learner, PolicySnapshot
from gpp.learning.sparse import SparseQ
from gpp.problems.base import Problem
from gpp.train import (
    CheckpointError,
    TrainConfig,
    TrainResult,
    checkpoint_arrays,
    checkpoint_episodes,
    load_checkpoint,
    refuse_less_trained,
)

__all__ = [
    "CheckpointError",
    "CheckpointWriter",
    "checkpoint_path",
    "freeze",
    "load",
    "preflight",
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
    state = frozen.state_dict()
    if "q" in state:
        q = state["q"]
    else:  # a sparse table: its stored entries, as the snapshot actors get
        q = SparseQ(frozen.n_states, frozen.n_actions, learner.table.init,
                    state["q.keys"], state["q.values"])  # fmt: skip
    return TrainResult(
        config=config,
        learner=frozen,  # type: ignore[arg-type]
        snapshot=PolicySnapshot(frozen.version, q, {}),
        lengths=np.array(lengths, dtype=np.float64),
        returns=np.array(returns, dtype=np.float64),
        log={k: np.array(v) for k, v in (log or {}).items()},
        updates_per_second=updates_per_second,
        wall_time=wall_time,
        extra={"service": copy.deepcopy(service)},
    )


def load(path: Path, problem: Problem) -> tuple[TrainResult, dict[str, Any]]:
    """The trainer result and the service state (empty for a plain trainer checkpoint)."""
    result = load_checkpoint(path, problem)
    service = dict(result.extra.get("service", {})) if isinstance(result.extra, dict) else {}
    return result, service


def preflight(directory: Path, need_bytes: int, episodes: int) -> list[str]:
    """What the learner checks in its own process at start-up, one line per problem: the
    free space (``need_bytes``, the uncompressed state: an upper bound of one checkpoint,
    which exists next to the old one while it is written) and whether the checkpoint
    already there has trained more than ``episodes`` (then it is kept). Both only read.
    Creating the directory, removing stale temporary files and the probe write are the
    probe process's (``CheckpointWriter.preflight``)."""
    directory = Path(directory)
    problems = []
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


CHILD = Path(__file__).with_name("checkpoint_child.py")


def child_header(size: int) -> bytes:
    """What the writer process reads before the file: its length, so that it can tell a
    whole file from the part a learner that died mid-send got into the pipe
    (checkpoint_child.py)."""
    return struct.pack("<Q", size)


SLOW_S = 10.0  # a write running longer is reported and counted (--checkpoint-slow-s)
PROBE_WAIT_S = 1.0  # the start waits this long for the probe, then goes on without it
STOP_S = 5.0  # at a stop, the learner waits at most this long for its checkpoint


class CheckpointWriter:
    """The learner's periodic and final checkpoints into one directory.

    A failure (disk full, read-only, a more-trained checkpoint in the way) is reported in
    one line and counted, never raised: the run is worth more than one checkpoint, and the
    next attempt may succeed. The state is frozen by the caller on the loop's thread; a
    writer thread compresses it and hands the bytes to a ``checkpoint_child`` process that
    writes, fsyncs and renames (one write at a time; a period that finds the previous write
    still running is skipped, counted as ``busy``).

    A slow disk is bounded twice: a write running longer than ``slow_s`` is said once and
    counted (``slow``) while learning goes on, and ``save``/``wait_idle`` with a deadline
    give up on a write still running then (``abandoned``): the child is killed before its
    rename, its temporary file removed, and the previous checkpoint stays as it was.
    """

    def __init__(self, directory: Path, slow_s: float = SLOW_S):
        self.path = checkpoint_path(directory)
        self.slow_s = slow_s
        # written, failed, withheld, busy, slow, abandoned
        self.counts: Counter[str] = Counter()
        self.last: str | None = None  # path of the last write, None if it failed
        self.outcome: str | None = None  # of the last write that ended: written, failed, ...
        # Episodes of the checkpoint on disk, known without reading it (see checkpoint_child)
        self.held: int | None = None
        self._said: set[str] = set()
        self._lock = threading.Lock()
        self._done = threading.Event()
        self._done.set()
        self._gen = 0  # bumped by an abandon: that write's thread then records nothing
        self._proc: subprocess.Popen | None = None
        self._started = 0.0
        self._slow_said = False
        self._probe: subprocess.Popen | None = None  # the start-up probe, until it ends
        self._probe_started = 0.0
        self._probe_slow_said = False

    def preflight(self, need_bytes: int, episodes: int, wait_s: float = PROBE_WAIT_S) -> None:
        """Say at start-up what will go wrong with checkpoints (the run starts anyway).

        The file-system calls that write (create the directory, remove stale temporary
        files, a 1-byte write and fsync) run in a probe process, waited for at most
        ``wait_s``: on a healthy disk it ends in tens of milliseconds and its findings
        are said here; on a slow one the learner starts without it, ``poll`` says so
        after ``slow_s`` and reports its findings whenever it ends, and ``close`` leaves
        it behind (told to stop) instead of waiting."""
        directory = self.path.parent
        self._probe = subprocess.Popen(
            [sys.executable, "-I", "-S", str(CHILD), "--probe", str(directory), str(os.getpid())],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        self._probe_started = time.monotonic()
        try:
            self._probe.wait(wait_s)
        except subprocess.TimeoutExpired:
            pass
        self._poll_probe()
        for line in preflight(directory, need_bytes, episodes):
            print(f"learner: {line}", file=sys.stderr, flush=True)
        self.held = checkpoint_episodes(self.path)

    def _poll_probe(self) -> None:
        probe = self._probe
        if probe is None or probe.poll() is None:
            return
        self._probe = None
        directory = self.path.parent
        for line in probe.stdout.read().decode(errors="replace").splitlines():
            what, _, rest = line.partition(" ")
            if what == "removed":
                said = f"removed '{rest}', a temporary file a killed writer left behind"
            else:
                said = f"checkpoint directory '{directory}' {rest}"
            print(f"learner: {said}", file=sys.stderr, flush=True)
        probe.stdout.close()
        if self._probe_slow_said:
            took = time.monotonic() - self._probe_started
            print(f"learner: checkpoint directory '{directory}' took its probe write after "
                  f"{took:.1f} s", file=sys.stderr, flush=True)  # fmt: skip

    @property
    def stuck(self) -> bool:
        """Whether this disk failed to finish a write in its bound (the start's probe or a
        checkpoint): then even a rename or a close there may block."""
        return self.outcome == "abandoned" or self._probe is not None

    def close(self) -> None:
        """At the learner's end: a probe still blocked is told to stop, not waited for
        (the kernel also tells it when the learner exits)."""
        if self._probe is not None and self._probe.poll() is None:
            self._probe.terminate()

    def running(self) -> bool:
        return not self._done.is_set()

    def writing_s(self) -> float | None:
        """How long the write under way has run (None: none is)."""
        return time.monotonic() - self._started if self.running() else None

    def poll(self) -> None:
        """Called from the learning loop: say a write (or the start's probe) that has run
        past ``slow_s``."""
        if self._probe is not None:
            self._poll_probe()
        if self._probe is not None and not self._probe_slow_said:
            took = time.monotonic() - self._probe_started
            if took > self.slow_s:
                self._probe_slow_said = True
                self.counts["slow"] += 1
                print(
                    f"learner: checkpoint directory '{self.path.parent}' has not taken a "
                    f"1-byte write and fsync in {took:.1f} s (a slow or stuck disk; bound "
                    f"--checkpoint-slow-s {self.slow_s:g} s): learning goes on, and each "
                    "checkpoint write is bounded as ever",
                    file=sys.stderr,
                    flush=True,
                )
        took = self.writing_s()
        if took is None or self._slow_said or took <= self.slow_s:
            return
        self._slow_said = True
        self.counts["slow"] += 1
        print(
            f"learner: checkpoint write still running after {took:.1f} s (bound "
            f"--checkpoint-slow-s {self.slow_s:g} s; slow {self.counts['slow']}); learning "
            f"continues and '{self.path}' stays the previous checkpoint until it ends",
            file=sys.stderr,
            flush=True,
        )

    def save(
        self,
        result: TrainResult,
        episodes: int,
        wait: bool = True,
        deadline: float | None = None,
        why: str = "",
    ) -> Path | None:
        """Start a write (the caller has made sure none runs); ``wait``: until it ends or
        until ``deadline`` (``time.monotonic()``; None: no bound), then abandon it."""
        self._done.clear()
        self._started, self._slow_said = time.monotonic(), False
        gen = self._gen
        threading.Thread(target=self._write, args=(gen, result, episodes), daemon=True).start()
        if not wait or not self.wait_idle(deadline, why):
            return None
        return self.path if self.outcome == "written" else None

    def wait_idle(self, deadline: float | None, why: str = "") -> bool:
        """Wait for the write under way until ``deadline``; False: it was abandoned."""
        left = None if deadline is None else max(0.0, deadline - time.monotonic())
        if self._done.wait(left):
            return True
        self._abandon(why)
        return False

    def _abandon(self, why: str) -> None:
        with self._lock:
            if self._done.is_set():  # it ended just now
                return
            self._gen += 1
            proc, self._proc = self._proc, None
            took = time.monotonic() - self._started
            self._done.set()
        if proc is not None:
            # It acts on it when its blocked call returns, before the rename, and removes
            # its temporary file; the learner touches nothing on that disk (it may hang).
            proc.terminate()
        self.counts["abandoned"] += 1
        self.outcome, self.last = "abandoned", None
        kept = (
            f"'{self.path}' holds the previous checkpoint ({self.held:,} episodes), intact"
            if self.held is not None
            else f"there is no earlier checkpoint at '{self.path}'"
        )
        print(
            f"learner: checkpoint write still running after {took:.1f} s{why}: abandoned; {kept}",
            file=sys.stderr,
            flush=True,
        )

    def _write(self, gen: int, result: TrainResult, episodes: int) -> None:
        try:
            refuse_less_trained(self.path, episodes, self.held)  # read at start, not now
            buf = io.BytesIO()
            np.savez_compressed(buf, **checkpoint_arrays(result, episodes))
            with self._lock:
                if gen != self._gen:
                    return
                proc = self._proc = subprocess.Popen(
                    [sys.executable, "-I", "-S", str(CHILD), str(self.path), str(os.getpid())],
                    stdin=subprocess.PIPE,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.PIPE,
                    start_new_session=True,  # a Ctrl-C to the terminal must not cut it
                )
            try:
                proc.stdin.write(child_header(buf.getbuffer().nbytes))
                proc.stdin.write(buf.getbuffer())
                proc.stdin.close()
            except BrokenPipeError:  # killed, or it failed to open its file: see stderr
                pass
            err = proc.stderr.read().decode(errors="replace").strip()
            if proc.wait() != 0:
                raise OSError(err or f"the writer process exited {proc.returncode}")
        except CheckpointError as exc:
            self._end(gen, "withheld", str(exc))
        except OSError as exc:
            why = exc.strerror or exc
            self._end(gen, "failed", f"checkpoint not written to '{self.path}': {why}")
        except Exception as exc:  # on the writer thread nothing else would report it
            self._end(gen, "failed", f"checkpoint not written to '{self.path}': {exc!r}")
        else:
            self._end(gen, "written", episodes=episodes)

    def _end(self, gen: int, key: str, line: str = "", episodes: int = 0) -> None:
        with self._lock:
            if gen != self._gen:  # abandoned: counted and said by _abandon
                return
            self._proc = None
            took = time.monotonic() - self._started
            if key == "written":
                self.counts["written"] += 1
                self.last, self.held = str(self.path), episodes
            else:
                self._failed(key, line)
            self.outcome = key
            self._done.set()
        if key == "written" and self._slow_said:
            print(f"learner: slow checkpoint write ended: written after {took:.1f} s", flush=True)

    def _failed(self, key: str, line: str) -> None:
        """One line per kind of checkpoint trouble, then every 10th occurrence."""
        self.last = None
        self.counts[key] += 1
        n = self.counts[key]
        if key not in self._said or n % 10 == 0:
            self._said.add(key)
            print(f"learner: {line} ({key} {n}); learning continues", file=sys.stderr, flush=True)
