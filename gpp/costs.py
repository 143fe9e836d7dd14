"""The cost matrix C(x) of Eq. 4.1-4.4 and its discretisation, the map J: X -> S.

Costs are assembled from three components, each split into spatial, temporal and
parameter parts (Table 4.1): joint agent-task costs J_ij, agent costs J_i and task costs
J_j. Constraints are folded in as costs (Section 4.4.2), e.g. an agent that cannot carry a
task's weight gets an infinite joint parameter cost.

J discretises C at resolution c: level 0 means the task is done (so the goal is the
all-zero state), levels 1..c-1 are cost bins. Many full states share one level pattern,
which is what keeps the tables small.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gpp.kernels import cost_levels

SCALES = ("absolute", "relative", "rank", "order")


@dataclass
class CostParts:
    """Cost components for a batch: joint (B, n, m), agent (B, n) and task (B, m) parts."""

    joint_spatial: np.ndarray
    joint_temporal: np.ndarray | float = 0.0
    joint_parameter: np.ndarray | float = 0.0
    agent: dict[str, np.ndarray | float] = field(default_factory=dict)  # S(i), T(i), P(i)
    task: dict[str, np.ndarray | float] = field(default_factory=dict)  # S(j), T(j), P(j)

    def matrix(self) -> np.ndarray:
        """C_ij = J_ij + J_i + J_j (Eq. 4.1), float64 (B, n, m)."""
        c = self.joint_spatial
        # Absent parts are the scalar 0.0: adding it is two passes over the batch that
        # change no cost (at most the sign of a zero, which no level or argmin sees).
        for part in (self.joint_temporal, self.joint_parameter):
            if isinstance(part, np.ndarray) or part != 0.0:
                c = c + part
        for part in self.agent.values():
            c = c + (part[..., None] if isinstance(part, np.ndarray) else part)
        for part in self.task.values():
            c = c + (part[:, None, :] if isinstance(part, np.ndarray) else part)
        return np.asarray(c, dtype=np.float64)


def discretise(
    cost: np.ndarray,
    done: np.ndarray,
    levels: int,
    scale: str = "absolute",
    reference: float | np.ndarray = 1.0,
) -> np.ndarray:
    """Cost levels (B, n, m) int64: 0 for done tasks, 1..levels-1 for open ones.

    scale:
      absolute  bins of width reference/(levels-1) (reference: the largest possible cost);
                the thesis's fixed-resolution grid.
      relative  bins of the cost divided by the largest open cost of the same episode, so
                the pattern says how pairs compare, whatever the world size.
      rank      level 1 for each task's cheapest agent, 2 for the next, ... (capped): the
                pattern an allocation rule needs, independent of absolute distances.
      order     level 1 + the rank of the entry among all open entries of the episode
                (capped): the full ordering of the cost matrix.
    Infinite costs (infeasible pairs) always get the top level.
    """
    top = levels - 1
    open_ = ~done[:, None, :]
    if scale == "order":
        # rank of each entry among all open entries of its episode (ties share a rank)
        flat = np.where(open_, cost, np.inf).reshape(len(cost), -1)
        rank = (flat[:, :, None] > flat[:, None, :]).sum(axis=2).reshape(cost.shape)
        lv = 1 + np.minimum(rank, top - 1)
    elif scale == "rank":
        masked = np.where(open_, cost, np.inf)
        # rank of each agent within its task's column (ties share the lower rank)
        rank = (masked[:, :, None, :] > masked[:, None, :, :]).sum(axis=2)
        lv = 1 + np.minimum(rank, top - 1)
    else:
        ref = 0.0 if scale == "relative" else np.asarray(reference, dtype=np.float64)
        ref = np.broadcast_to(np.maximum(ref, 1e-12), cost.shape)
        return cost_levels(cost, done, ref, float(top), scale == "relative")
    return np.where(open_, lv, 0).astype(np.int64)


def frobenius(levels_or_costs: np.ndarray) -> np.ndarray:
    """||J||_F over the last two axes (Eq. 5.6)."""
    a = np.asarray(levels_or_costs, dtype=np.float64)
    return np.sqrt((a * a).sum(axis=(-2, -1)))
