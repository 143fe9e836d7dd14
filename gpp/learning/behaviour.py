"""Behaviour policies: how actors choose decisions from a Q snapshot.

Convention (Section 3.5.3, 4.9.2): the thesis's epsilon is the probability of the GREEDY
action, not of exploring. To avoid confusion the API calls it ``greedy_prob``: with
probability ``greedy_prob`` the policy takes ``argmax_a Q(s, a)`` (ties to the lowest
index), otherwise a uniformly random decision (which may happen to be the greedy one).
``greedy_prob = 1`` is the greedy policy, ``greedy_prob = 0`` the random one.

Schedules of greedy_prob over learning episodes e = 0..E:

* constant: ``greedy_prob``;
* linear (Eq. 4.9 with the offset its figures use, [eps_min, eps_max] = [0.2, 0.8]):
  ``eps_min + (eps_max - eps_min) * min(e, E) / E``;
* decay: the exploration probability decays geometrically,
  ``1 - (1 - greedy_prob) * epsilon_d ** e`` (epsilon_d = 1 keeps it constant).

pi_3 (Eq. 4.17-4.19): with P(Q) (the linear schedule) the learned greedy action; else with
probability eta the hand-coded heuristic's action (``problem.greedy(state)``); else a
uniformly random action. So P(G) = (1 - P(Q)) eta and P(R) = (1 - P(Q)) (1 - eta).

Every policy returns ``Choice``: the actions, the per-row ``greedy`` flag (the action
equals the learned argmax, whatever class chose it) and the class used per row
(``KIND_Q``, ``KIND_HEURISTIC``, ``KIND_RANDOM``). Randomness comes only from the numpy
Generator passed in, and each call draws the same amount whatever the outcome.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from gpp import kernels
from gpp.problems.base import Batch, Problem

KIND_Q, KIND_HEURISTIC, KIND_RANDOM = 0, 1, 2


@dataclass
class Choice:
    """Decisions for a batch of episodes."""

    action: np.ndarray  # (B,) int64
    greedy: np.ndarray  # (B,) bool: action == argmax_a Q(s, a)
    kind: np.ndarray  # (B,) int8: KIND_Q / KIND_HEURISTIC / KIND_RANDOM


def greedy_actions(q: np.ndarray, s: np.ndarray) -> np.ndarray:
    """argmax_a q[s, a], ties to the lowest index."""
    # ``take`` gathers rows at a third of the cost of fancy indexing (a snapshot of a
    # sparse table is no ndarray: it has only indexing).
    rows = q.take(s, axis=0) if isinstance(q, np.ndarray) else q[s]
    return rows.argmax(axis=1).astype(np.int64)


def linear_schedule(e: np.ndarray | int, E: int, eps_min: float, eps_max: float) -> np.ndarray:
    """Eq. 4.9 with offset: ``eps_min + (eps_max - eps_min) * min(e, E) / E``."""
    frac = np.minimum(np.asarray(e, dtype=np.float64), E) / max(E, 1)
    return eps_min + (eps_max - eps_min) * frac


def decay_schedule(e: np.ndarray | int, greedy_prob: float, epsilon_d: float) -> np.ndarray:
    """``1 - (1 - greedy_prob) * epsilon_d ** e``: exploration shrinks geometrically."""
    return 1.0 - (1.0 - greedy_prob) * np.power(epsilon_d, np.asarray(e, dtype=np.float64))


class Policy(Protocol):
    """What an actor calls once per decision for the whole batch."""

    def act(
        self,
        q: np.ndarray,
        s: np.ndarray,
        state: Batch,
        episode: np.ndarray,
        rng: np.random.Generator,
    ) -> Choice: ...

    def greedy_prob(self, episode: np.ndarray) -> np.ndarray: ...

    def steer(self, greedy_prob: float | None, eta: float | None) -> bool:
        """Hold exploration where the operator puts it; False if this policy has none."""
        ...


class EpsilonGreedy:
    """greedy_prob-greedy with a schedule: 'constant', 'linear' or 'decay' (see module doc).

    ``episode`` passed to ``act`` is each row's learning-episode index e.
    """

    def __init__(
        self,
        n_actions: int,
        *,
        schedule: str = "constant",
        greedy_prob: float = 0.8,
        epsilon_min: float = 0.2,
        epsilon_max: float = 0.8,
        epsilon_d: float = 1.0,
        episodes: int = 1,
    ):
        if schedule not in ("constant", "linear", "decay"):
            raise ValueError(f"schedule {schedule!r} must be constant, linear or decay")
        self.n_actions = int(n_actions)
        self.schedule = schedule
        self.p, self.eps_min, self.eps_max = greedy_prob, epsilon_min, epsilon_max
        self.epsilon_d, self.episodes = epsilon_d, int(episodes)

    def greedy_prob(self, episode: np.ndarray) -> np.ndarray:
        """Probability of the greedy action for rows at learning episodes ``episode``."""
        e = np.asarray(episode, dtype=np.float64)
        if self.schedule == "linear":
            return linear_schedule(e, self.episodes, self.eps_min, self.eps_max)
        if self.schedule == "decay":
            return decay_schedule(e, self.p, self.epsilon_d)
        return np.full(e.shape, float(self.p))

    def steer(self, greedy_prob: float | None, eta: float | None) -> bool:
        # The schedule becomes constant; egreedy has no heuristic share, so eta is moot.
        if greedy_prob is not None:
            self.schedule, self.p = "constant", greedy_prob
        return True

    def act(self, q, s, state, episode, rng) -> Choice:
        n = len(s)
        u = rng.random(n)
        rand = rng.integers(0, self.n_actions, size=n)
        best = greedy_actions(q, s)
        use_q = u < self.greedy_prob(episode)
        action = np.where(use_q, best, rand)
        kind = np.where(use_q, KIND_Q, KIND_RANDOM).astype(np.int8)
        return Choice(action, action == best, kind)


class Pi3:
    """The 3-part hybrid policy pi_3 of Eq. 4.17-4.19 (learned / heuristic / random)."""

    def __init__(
        self,
        problem: Problem,
        *,
        epsilon_min: float = 0.2,
        epsilon_max: float = 0.8,
        eta: float = 0.5,
        episodes: int = 1,
    ):
        self.problem = problem
        self.n_actions = problem.n_actions
        self.eps_min, self.eps_max, self.eta = epsilon_min, epsilon_max, eta
        self.episodes = int(episodes)

    def greedy_prob(self, episode: np.ndarray) -> np.ndarray:
        """P(Q), Eq. 4.17 (with the eps_min offset)."""
        return linear_schedule(episode, self.episodes, self.eps_min, self.eps_max)

    def class_probs(self, episode: int) -> tuple[float, float, float]:
        """(P(Q), P(G), P(R)) at learning episode ``episode`` (Eq. 4.17-4.19)."""
        pq = float(self.greedy_prob(np.array(episode)))
        return pq, (1 - pq) * self.eta, (1 - pq) * (1 - self.eta)

    def steer(self, greedy_prob: float | None, eta: float | None) -> bool:
        if greedy_prob is not None:  # P(Q) of Eq. 4.17 held at greedy_prob
            self.eps_min = self.eps_max = greedy_prob
        if eta is not None:
            self.eta = eta
        return True

    def act(self, q, s, state, episode, rng) -> Choice:
        n = len(s)
        u = rng.random(n)
        rand = rng.integers(0, self.n_actions, size=n)
        if isinstance(q, np.ndarray) and q.dtype == np.float64 and q.flags.c_contiguous:
            return self._act_compiled(q, s, state, episode, u, rand)
        return self._act_numpy(q, s, state, episode, u, rand)

    def _act_compiled(self, q, s, state, episode, u, rand) -> Choice:
        """``_act_numpy``'s numbers in one compiled pass (gpp.kernels.pi3_rows), for a
        dense table: the numpy path was a fifth of an actor's CPU per decision at vrp
        2x3, B = 1,024 (docs/benchmarks/profile_actor.md)."""
        n = len(s)
        action, best, kind = np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.int8)
        kernels.pi3_rows(
            q, np.asarray(s, np.int64), u, rand, np.asarray(episode, np.int64), self.episodes,
            float(self.eps_min), float(self.eps_max), float(self.eta), action, best, kind,
        )  # fmt: skip
        return self._seed(action, best, kind, kind == KIND_HEURISTIC, state)

    def _act_numpy(self, q, s, state, episode, u, rand) -> Choice:
        n = len(s)
        best = greedy_actions(q, s)
        pq = self.greedy_prob(episode)
        use_q = u < pq
        use_h = ~use_q & (u < pq + (1 - pq) * self.eta)
        action = np.where(use_q, best, rand)
        kind = np.full(n, KIND_RANDOM, np.int8)
        kind[use_h] = KIND_HEURISTIC
        kind[use_q] = KIND_Q
        return self._seed(action, best, kind, use_h, state)

    def _seed(self, action, best, kind, use_h, state) -> Choice:
        # The heuristic only for the rows it seeds ((1 - P(Q)) eta of them): it costs as
        # much as the state mapping, and rows not seeded would throw its answer away.
        seed = np.flatnonzero(use_h)
        if seed.size == len(action):
            action = np.asarray(self.problem.greedy(state), dtype=np.int64)
        elif seed.size:
            action[seed] = self.problem.greedy(state.take(seed))
        return Choice(action, action == best, kind)


def make_policy(
    kind: str,
    problem: Problem,
    *,
    greedy_prob: float = 0.8,
    epsilon_min: float = 0.2,
    epsilon_max: float = 0.8,
    epsilon_d: float = 1.0,
    eta: float = 0.5,
    episodes: int = 1,
) -> Policy:
    """The behaviour policy for config value ``kind`` in {egreedy, linear, decay, pi3}."""
    if kind == "pi3":
        return Pi3(
            problem, epsilon_min=epsilon_min, epsilon_max=epsilon_max, eta=eta, episodes=episodes
        )
    schedule = {"egreedy": "constant", "linear": "linear", "decay": "decay"}.get(kind)
    if schedule is None:
        raise ValueError(f"unknown policy '{kind}': must be one of egreedy, linear, decay, pi3")
    return EpsilonGreedy(
        problem.n_actions,
        schedule=schedule,
        greedy_prob=greedy_prob,
        epsilon_min=epsilon_min,
        epsilon_max=epsilon_max,
        epsilon_d=epsilon_d,
        episodes=episodes,
    )
