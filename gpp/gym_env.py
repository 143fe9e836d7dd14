"""Gymnasium adapter: any gpp problem as a ``gymnasium.Env`` (optional extra ``gym``).

The observation is the abstract state id (``Discrete(n_states)``), the action a primitive
joint action or an option (``Discrete(n_actions)``). In the SMDP view one ``step`` runs a
whole option; ``info["duration"]`` is its length k in units of the primitive step dt
(real: continuous-time options end between steps), so SMDP-aware libraries can discount
by gamma**k. ``terminated`` (goal) and ``truncated`` (timeout)
are kept apart, as Gymnasium asks.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from gpp.config import DEFAULT_PROBLEM
from gpp.problems import make, names


class GppEnv(gymnasium.Env):
    """One episode of a gpp problem behind the Gymnasium API."""

    metadata = {"render_modes": ["ansi"]}

    def __init__(
        self, problem: str = DEFAULT_PROBLEM, gamma: float = 1.0, render_mode=None, **params
    ):
        self.problem = make(problem, **params)
        self.gamma = gamma
        self.render_mode = render_mode
        self.observation_space = spaces.Discrete(self.problem.n_states)
        self.action_space = spaces.Discrete(self.problem.n_actions)
        self._state = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._state = self.problem.reset(self.np_random, 1)
        return int(self.problem.observe(self._state)[0]), self._info(np.zeros(1, np.int64))

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        d = self.problem.decide(
            self._state, np.array([int(action)]), self.np_random, gamma=self.gamma
        )
        obs = int(self.problem.observe(self._state)[0])
        return (
            obs,
            float(d.reward[0]),
            bool(d.terminated[0]),
            bool(d.truncated[0]),
            self._info(d.duration),
        )

    def _info(self, duration: np.ndarray) -> dict[str, Any]:
        metrics = self.problem.episode_metrics(self._state)
        # Real in continuous time: options end at their event, between dt steps.
        return {"duration": float(duration[0]), **{k: float(v[0]) for k, v in metrics.items()}}

    def render(self):
        if self.render_mode == "ansi":
            s = int(self.problem.observe(self._state)[0])
            metrics = self.problem.episode_metrics(self._state)
            return f"{self.problem.name} state {s}: {metrics}"
        return None


def register_envs() -> None:
    """Register ``gpp/<name>-v0`` for every registered problem with Gymnasium."""
    for name in names():
        env_id = f"gpp/{name}-v0"
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point=GppEnv, kwargs={"problem": name})
