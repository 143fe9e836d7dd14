"""Chain walk: the smallest problem, one agent on a line of cells walking to the right end.

It exists as the worked example of adding a problem (CONTRIBUTING.md): this file and one
``register`` call in ``gpp/problems/__init__.py``, nothing else. It is also a quick sanity
check for learners, since its optimum is known in closed form: from cell ``s`` the goal is
``L - 1 - s`` steps away, so ``Q*(s, right) = goal_reward * gamma ** (L - 2 - s)`` when
moves never slip.

Actions: 0 = left, 1 = right. With probability ``p_fail`` a move goes the other way.
Moving left from cell 0 stays put. Entering the last cell pays ``goal_reward`` and ends the
episode.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from gpp.params import build, param
from gpp.problems.base import Batch, Decision, Problem

LEFT, RIGHT = 0, 1


@dataclass(frozen=True)
class ChainParams:
    """Chain walk: one agent, a line of cells, the goal at the right end."""

    length: int = param(8, "number of cells L (the goal is the last)", lo=2, hi=10**6, integer=True)
    p_fail: float = param(0.0, "probability that a move goes the other way", lo=0, hi=1)
    goal_reward: float = param(1.0, "reward on entering the goal", lo=0, hi=100, lo_open=True)
    t_max: int = param(1000, "episode timeout in steps", lo=1, hi=10**7, integer=True)


class Chain(Problem):
    """Batch arrays: ``pos`` (B,) int64 cell, ``t`` (B,) steps, ``done`` (B, 1) bool."""

    name = "chain"
    smdp = False
    n_agents = 1
    n_tasks = 1
    n_actions = 2

    def __init__(self, params: ChainParams | Mapping[str, Any] | None = None):
        raw = asdict(params) if isinstance(params, ChainParams) else params
        self.params: ChainParams = build(ChainParams, raw)  # a built dataclass is re-checked
        self.n_states = self.params.length
        self.t_max = self.params.t_max
        self.goal = self.n_states - 1

    def reset(self, rng: np.random.Generator, batch: int) -> Batch:
        """Start cells drawn uniformly over every cell but the goal."""
        return Batch(
            {
                "pos": rng.integers(0, self.goal, size=batch).astype(np.int64),
                "t": np.zeros(batch, dtype=np.int64),
                "done": np.zeros((batch, 1), dtype=bool),
            }
        )

    def observe(self, state: Batch) -> np.ndarray:
        return state["pos"].copy()

    def decide(self, state, action, rng, gamma=1.0, budget=None) -> Decision:
        """One primitive step for every episode still running (``gamma``: a single step is
        not discounted)."""
        action = np.asarray(action, dtype=np.int64)
        slip = rng.random(len(state)) < self.params.p_fail  # drawn whatever the state
        step = np.where((action == RIGHT) ^ slip, 1, -1)
        t = state["t"]
        active = ~state["done"][:, 0] & (t < self.t_max)
        if budget is not None:
            active &= np.asarray(budget) > 0
        pos = state["pos"]
        pos[...] = np.where(active, np.clip(pos + step, 0, self.goal), pos)
        reached = active & (pos == self.goal)
        duration = active.astype(np.int64)
        t += duration
        state["done"][:, 0] |= reached
        out_of_time = t >= self.t_max
        if budget is not None:
            out_of_time |= np.asarray(budget) - duration <= 0
        return Decision(
            reward=np.where(reached, self.params.goal_reward, 0.0),
            duration=duration,
            terminated=reached,
            truncated=active & ~reached & out_of_time,
        )

    def greedy(self, state: Batch) -> np.ndarray:
        """Always right: optimal, since every cell's shortest way to the goal is rightwards."""
        return np.full(len(state), RIGHT, dtype=np.int64)

    def value_iteration(self, gamma: float = 0.99, tol: float = 1e-10, max_iter: int = 100_000):
        """Optimal Q (S, A) by value iteration; the goal is absorbing with value 0."""
        cells = np.arange(self.n_states)
        nxt = np.stack([np.maximum(cells - 1, 0), np.minimum(cells + 1, self.goal)], axis=1)
        p = self.params.p_fail
        V = np.zeros(self.n_states)
        for _ in range(max_iter):
            gain = np.where(nxt == self.goal, self.params.goal_reward, gamma * V[nxt])
            Q = np.stack(
                [
                    (1 - p) * gain[:, LEFT] + p * gain[:, RIGHT],
                    (1 - p) * gain[:, RIGHT] + p * gain[:, LEFT],
                ],
                axis=1,
            )
            Q[self.goal] = 0.0
            V_new = Q.max(axis=1)
            if np.abs(V_new - V).max() < tol:
                return Q
            V = V_new
        return Q
