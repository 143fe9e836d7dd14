"""Reward shaping applied by the learner to a batch's intrinsic reward before each update.

Three sources, all computed from per-state arrays so that the learner does not need the
problem object (a distributed learner can build them once at start):

* subgoal shaping (Eq. 4.15-4.16): ``F = bonus`` per task completed between s and s2,
  counted with ``tasks_done``. Not potential-based, so it may change the optimal policy.
* designer potential (Eq. 4.11, and its SMDP form): ``F = gamma**k * Phi(s2) - Phi(s)``.
* human reward R_H (Eq. 5.2-5.5): the simulated human of Eq. 5.4-5.6,
  ``R_H = ||J(s)||_F - gamma * ||J(s2)||_F`` taken literally (one factor gamma even for
  options, and no special case for the goal), and/or potential *advice* given at run time
  (``gpp.learning.human``), which is used in its exact potential form.
  The human part enters through Eq. 5.3: ``R = (1 - w) R_I + w R_H``.

The shaped reward is ``R = (1 - w) R_I + w R_H + F_subgoal + F_potential`` when a human
source is active, and ``R_I + F_subgoal + F_potential`` otherwise.

Terminal convention: in the potential forms, ``Phi(s2)`` is taken as 0 when the
transition *terminated* (not when it was only truncated). Then along any episode the
shaping terms telescope to ``-Phi(s0)``, a constant that does not depend on the actions
taken, which is what keeps the optimal policy unchanged in episodic tasks; with a
non-zero Phi at the goal, the sum would depend on when the goal is reached.
"""

from __future__ import annotations

import numpy as np

from gpp.transitions import Transitions


def potential_shaping(
    phi: np.ndarray,
    s: np.ndarray,
    s2: np.ndarray,
    k: np.ndarray,
    terminated: np.ndarray,
    gamma: float,
) -> np.ndarray:
    """``F = gamma**k * Phi(s2) - Phi(s)`` with ``Phi(s2) = 0`` on termination (Eq. 4.11)."""
    nxt = np.where(terminated, 0.0, phi[s2])
    return np.power(gamma, k) * nxt - phi[s]


def subgoal_shaping(
    tasks_done: np.ndarray, s: np.ndarray, s2: np.ndarray, bonus: float = 0.5
) -> np.ndarray:
    """``F = bonus`` per task completed between s and s2 (Eq. 4.15); never negative."""
    gained = tasks_done[s2].astype(np.int64) - tasks_done[s].astype(np.int64)
    return bonus * np.maximum(gained, 0)


def frobenius_potential(costs: np.ndarray) -> np.ndarray:
    """``Phi(s) = -||J(s)||_F`` (Eq. 5.4, 5.6) of cost matrices ``costs`` (S, n, m)."""
    costs = np.asarray(costs, dtype=np.float64)
    return -np.sqrt((costs.reshape(len(costs), -1) ** 2).sum(axis=1))


def human_sim_reward(norm: np.ndarray, s: np.ndarray, s2: np.ndarray, gamma: float) -> np.ndarray:
    """The simulated human of Eq. 5.5: ``R_H = ||J(s)||_F - gamma * ||J(s2)||_F``."""
    return norm[s] - gamma * norm[s2]


def weighted_reward(r_i: np.ndarray, r_h: np.ndarray, w: float) -> np.ndarray:
    """Eq. 5.3: ``(1 - w) R_I + w R_H`` with w in [0, 1]."""
    return (1.0 - w) * r_i + w * r_h


def state_table(fn, n_states: int, chunk: int = 65536) -> np.ndarray:
    """Evaluate a per-state function over all abstract states, in chunks (bounded memory)."""
    parts = [fn(np.arange(i, min(i + chunk, n_states))) for i in range(0, n_states, chunk)]
    return np.concatenate(parts)


class Shaper:
    """Turns a batch's intrinsic reward into the reward the learner updates with.

    All arrays are indexed by abstract state. ``human_norm`` is ``||J(s)||_F`` for the
    simulated human; ``advice`` (set through ``set_advice``) is a run-time human potential.
    """

    def __init__(
        self,
        gamma: float,
        *,
        tasks_done: np.ndarray | None = None,
        bonus: float = 0.5,
        potential: np.ndarray | None = None,
        human_norm: np.ndarray | None = None,
        w: float = 0.0,
    ):
        self.gamma = float(gamma)
        self.tasks_done = tasks_done
        self.bonus = float(bonus)
        self.potential = None if potential is None else np.asarray(potential, np.float64)
        self.human_norm = None if human_norm is None else np.asarray(human_norm, np.float64)
        self.w = float(w)
        self.advice: np.ndarray | None = None

    @property
    def active(self) -> bool:
        """True if shaping changes anything at all."""
        return (
            self.tasks_done is not None
            or self.potential is not None
            or self.human_norm is not None
            or self.advice is not None
        )

    def set_advice(self, phi: np.ndarray | None, w: float) -> None:
        """Install (or with None remove) a human potential; ``w`` becomes the human weight.

        There is one human weight w (Eq. 5.3) for all human sources, so advice given with
        a weight also re-weights the simulated human if both are active.
        """
        self.advice = None if phi is None else np.asarray(phi, dtype=np.float64)
        self.w = float(w)

    def shape(self, batch: Transitions) -> np.ndarray:
        """The shaped reward of every row (a new array; the batch is not modified)."""
        r = batch.r
        if not self.active:
            return r
        s, s2 = batch.s, batch.s2
        human = None
        if self.human_norm is not None:
            human = human_sim_reward(self.human_norm, s, s2, self.gamma)
        if self.advice is not None:
            adv = potential_shaping(self.advice, s, s2, batch.k, batch.terminated, self.gamma)
            human = adv if human is None else human + adv
        out = r.copy() if human is None else weighted_reward(r, human, self.w)
        if self.tasks_done is not None:
            out += subgoal_shaping(self.tasks_done, s, s2, self.bonus)
        if self.potential is not None:
            out += potential_shaping(self.potential, s, s2, batch.k, batch.terminated, self.gamma)
        return out

    def state_dict(self) -> dict[str, np.ndarray]:
        out = {"w": np.float64(self.w)}
        if self.advice is not None:
            out["advice"] = self.advice.copy()
        return out

    def load_state_dict(self, d: dict[str, np.ndarray]) -> None:
        self.w = float(d["w"])
        self.advice = np.array(d["advice"], dtype=np.float64) if "advice" in d else None


def make_shaper(
    kind: str,
    problem,
    gamma: float,
    *,
    w: float = 0.0,
    bonus: float = 0.5,
    potential: np.ndarray | None = None,
) -> Shaper:
    """The shaper for config value ``kind`` in {'none', 'subgoal', 'potential', 'human_sim'}.

    'potential' uses ``potential`` if given, else ``Phi = -||J(s)||_F`` from
    ``problem.decode_costs`` (the potential-based twin of the simulated human).
    """
    n = problem.n_states
    if kind == "none":
        return Shaper(gamma)
    if kind == "subgoal":
        return Shaper(gamma, tasks_done=state_table(problem.tasks_done, n), bonus=bonus)
    if kind == "potential":
        if potential is None:
            potential = frobenius_potential(state_table(problem.decode_costs, n))
        return Shaper(gamma, potential=potential)
    if kind == "human_sim":
        norm = -frobenius_potential(state_table(problem.decode_costs, n))
        return Shaper(gamma, human_norm=norm, w=w)
    raise ValueError(
        f"unknown shaping '{kind}': must be one of none, subgoal, potential, human_sim"
    )
