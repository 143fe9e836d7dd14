"""The vectorised actor loop: B concurrent episodes of a problem under a behaviour policy.

``Rollout.step()`` makes one decision in every episode and returns the batch of
transitions; it does not know where they go (a learner in the same process, or a network
sink in a distributed actor). Finished episodes are restarted at once (by the start-state
provider, e.g. the prioritized-sweeping archive, or fresh random starts) and get new
episode ids, numbered from ``episode_offset`` in the order they start; that ordinal is
also the learning-episode index e that schedules such as Eq. 4.9 see.

The episode timeout ``t_max`` counts primitive steps: each decision gets the remaining
budget (``decide(..., budget=...)``), and an episode that uses it up is truncated.
Everything random is drawn from one seeded Generator, so a seed fixes the run.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from gpp.learning.behaviour import Policy
from gpp.learning.learners import PolicySnapshot
from gpp.problems.base import Batch, Problem
from gpp.transitions import Transitions


class StartProvider(Protocol):
    """Where new episodes start (``gpp.learning.sweeping.Sweeper`` is one)."""

    def observe(self, state: Batch, s: np.ndarray) -> None: ...

    def restart(
        self, problem: Problem, state: Batch, mask: np.ndarray, rng: np.random.Generator
    ) -> None: ...


@dataclass
class EpisodeRecord:
    """One finished episode."""

    episode: int  # episode id
    length: float  # time in units of dt (primitive steps; real for continuous-time options)
    decisions: int
    ret: float  # sum of the (intrinsic) decision rewards
    terminated: bool  # reached the goal (False: timed out)
    metrics: dict[str, float] = field(default_factory=dict)


class FinishedEpisodes(Sequence[EpisodeRecord]):
    """Finished episodes as columns (one array per field of ``EpisodeRecord``).

    Sinks read the columns (``length``, ``ret``); iterating or indexing still gives
    ``EpisodeRecord`` objects, built on demand. A few hundred episodes finish per step at
    B = 1024: one Python object each was a quarter of an actor's time per step.
    """

    __slots__ = ("episode", "length", "decisions", "ret", "terminated", "metrics")

    def __init__(self, episode, length, decisions, ret, terminated, metrics=None):
        self.episode = np.asarray(episode, dtype=np.int64)
        self.length = np.asarray(length, dtype=np.float64)
        self.decisions = np.asarray(decisions, dtype=np.int64)
        self.ret = np.asarray(ret, dtype=np.float64)
        self.terminated = np.asarray(terminated, dtype=bool)
        self.metrics = {k: np.asarray(v, dtype=np.float64) for k, v in (metrics or {}).items()}

    @classmethod
    def empty(cls) -> FinishedEpisodes:
        return cls(*(np.zeros(0) for _ in range(5)))

    @classmethod
    def concat(cls, parts: Sequence[FinishedEpisodes]) -> FinishedEpisodes:
        if not parts:
            return cls.empty()
        if len(parts) == 1:
            return parts[0]
        cols = [np.concatenate([getattr(p, n) for p in parts]) for n in cls.__slots__[:5]]
        keys = parts[0].metrics.keys()
        return cls(*cols, {k: np.concatenate([p.metrics[k] for p in parts]) for k in keys})

    def __len__(self) -> int:
        return len(self.episode)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        return EpisodeRecord(
            episode=int(self.episode[i]),
            length=float(self.length[i]),
            decisions=int(self.decisions[i]),
            ret=float(self.ret[i]),
            terminated=bool(self.terminated[i]),
            metrics={k: float(v[i]) for k, v in self.metrics.items()},
        )

    def __iter__(self) -> Iterator[EpisodeRecord]:
        return (self[i] for i in range(len(self)))


class Rollout:
    """B concurrent episodes; ``step()`` -> Transitions, ``set_snapshot()`` to update Q."""

    def __init__(
        self,
        problem: Problem,
        policy: Policy,
        *,
        batch: int = 16,
        seed: int = 0,
        t_max: int = 1000,
        gamma: float = 0.99,
        start: StartProvider | None = None,
        snapshot: PolicySnapshot | None = None,
        episode_offset: int = 0,
    ):
        if batch < 1 or t_max < 1:
            raise ValueError("batch and t_max must be >= 1")
        self.problem, self.policy, self.start = problem, policy, start
        self.B, self.t_max, self.gamma = int(batch), int(t_max), float(gamma)
        self.rng = np.random.default_rng(seed)
        if snapshot is None:
            q = np.zeros((problem.n_states, problem.n_actions))
            snapshot = PolicySnapshot(-1, q, {})
        self.snapshot = snapshot
        self.state = problem.reset(self.rng, self.B)
        # The abstract state of ``state`` as the last step left it: each step's s2 (with
        # restarted rows re-observed) is the next step's s, so J runs once per step, not
        # twice. Recomputed whenever ``state`` is another object than the one observed.
        self._s: np.ndarray | None = None
        self._s_of: Batch | None = None
        self._next_id = int(episode_offset)
        self.episode = np.arange(self._next_id, self._next_id + self.B, dtype=np.int64)
        self._next_id += self.B
        self.steps = np.zeros(self.B, dtype=np.int64)  # decisions so far
        self.prim = np.zeros(self.B, dtype=np.float64)  # time so far (dt units)
        self.ret = np.zeros(self.B)
        self.finished: list[FinishedEpisodes] = []
        self.episodes_finished = 0
        self.decisions = 0

    @property
    def episodes_started(self) -> int:
        return self._next_id

    def set_snapshot(self, snapshot: PolicySnapshot) -> None:
        """Act on ``snapshot`` from the next step on (older versions are ignored)."""
        if snapshot.version >= self.snapshot.version:
            self.snapshot = snapshot

    def step(self) -> Transitions:
        """One decision in every episode; finished episodes are recorded and restarted."""
        p, state = self.problem, self.state
        s = self._s if self._s_of is state else p.observe(state)
        if self.start is not None:
            self.start.observe(state, s)
        choice = self.policy.act(self.snapshot.q, s, state, self.episode, self.rng)
        dec, s2, terminated, truncated = self._decide(state, choice.action)
        out = Transitions(
            episode=self.episode.copy(),
            step=self.steps.copy(),
            s=s,
            a=choice.action,
            r=dec.reward,
            k=dec.duration,
            s2=s2,
            terminated=terminated,
            truncated=truncated,
            greedy=choice.greedy,
        )
        self._advance(state, dec, s2, terminated, truncated)
        return out

    def _decide(self, state: Batch, action: np.ndarray):
        """Run ``action`` in every episode: (decision, next states, terminated, truncated)."""
        p = self.problem
        dec = p.decide(state, action, self.rng, self.gamma, self.t_max - self.prim)
        s2 = p.observe(state)
        self.prim += dec.duration
        terminated = np.asarray(dec.terminated, dtype=bool)
        truncated = (
            np.asarray(dec.truncated, dtype=bool) | (self.prim >= self.t_max)
        ) & ~terminated
        return dec, s2, terminated, truncated

    def _advance(self, state: Batch, dec, s2: np.ndarray, terminated, truncated) -> None:
        """Count the step; record and restart the episodes that ended."""
        self.steps += 1
        self.ret += dec.reward
        self.decisions += self.B
        ended = terminated | truncated
        if ended.any():
            self._finish(ended, terminated)
            # Restarted rows are observed on their own: the others' s2 is the next s.
            idx = np.flatnonzero(ended)
            s2 = s2.copy()
            s2[idx] = self.problem.observe(state.take(idx))
        self._s, self._s_of = s2, state

    def _finish(self, ended: np.ndarray, terminated: np.ndarray) -> None:
        metrics = self.problem.episode_metrics(self.state)
        idx = np.flatnonzero(ended)
        self.finished.append(
            FinishedEpisodes(
                self.episode[idx],
                self.prim[idx],
                self.steps[idx],
                self.ret[idx],
                terminated[idx],
                {k: np.asarray(v)[idx] for k, v in metrics.items()},
            )
        )
        self.episodes_finished += int(ended.sum())
        if self.start is not None:
            self.start.restart(self.problem, self.state, ended, self.rng)
        else:
            self.problem.reset_where(self.state, ended, self.rng)
        n = int(ended.sum())
        self.episode[ended] = np.arange(self._next_id, self._next_id + n)
        self._next_id += n
        self.steps[ended] = 0
        self.prim[ended] = 0
        self.ret[ended] = 0.0

    def pop_finished(self) -> FinishedEpisodes:
        """The episodes finished since the last call, in the order they finished."""
        out, self.finished = self.finished, []
        return FinishedEpisodes.concat(out)


def evaluate_greedy(
    problem: Problem,
    q: np.ndarray,
    *,
    episodes: int = 100,
    t_max: int = 1000,
    seed: int = 0,
    gamma: float = 1.0,
) -> np.ndarray:
    """Lengths (primitive steps) of test episodes 0..episodes-1 under the greedy policy.

    Only the first ``episodes`` episodes started count (not the first to finish, which
    would favour short ones).
    """
    from gpp.learning.behaviour import EpsilonGreedy

    policy = EpsilonGreedy(problem.n_actions, greedy_prob=1.0)
    ro = Rollout(
        problem,
        policy,
        batch=min(episodes, 256),
        seed=seed,
        t_max=t_max,
        gamma=gamma,
        snapshot=PolicySnapshot(0, q, {}),
    )
    lengths = np.full(episodes, -1.0)
    while (lengths < 0).any():
        ro.step()
        for r in ro.pop_finished():
            if r.episode < episodes:
                lengths[r.episode] = r.length
    return lengths
