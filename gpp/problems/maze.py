"""Maze world: the grid navigation MDP of Examples 2-5 (Section 3.5) of the thesis.

One agent moves on a ``w x w`` grid towards the goal cell (row 0, col 0), the thesis's
[1, 1]. Actions are up, right, down, left (the thesis's order) and optionally a fifth
"stay" (loiter, Example 3). With probability ``p_fail`` the chosen action is replaced by a
uniformly random one of the four moves. Moving into a wall or off the grid leaves the agent
in place. Entering the goal pays ``goal_reward`` and ends the episode; staying costs
``loiter_penalty``.

The abstract state is the cell index ``row * w + col`` (J is the identity on cells), so the
problem is small enough to solve exactly: ``transition_model`` gives the dense P and R and
``value_iteration`` the ground truth Q* that learners are scored against.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

from gpp.params import ParamError, build, param
from gpp.problems.base import Batch, Decision, Problem

UP, RIGHT, DOWN, LEFT, STAY = 0, 1, 2, 3, 4
# Row/col offsets indexed by action; STAY is the zero move.
MOVES = np.array([[-1, 0], [0, 1], [1, 0], [0, -1], [0, 0]], dtype=np.int64)
ARROWS = "^>v<o"
GOAL = (0, 0)

# The default 10x10 layout, drawn by hand after Solution 2: four rooms split by a wall
# column and two offset wall rows, joined by four one-cell passages at (2,4), (7,4),
# (5,1) and (4,7). Offsetting the wall rows means the shortest path from the lower right
# room has to move away from the goal for a while, which defeats the greedy heuristic.
ROOMS_10 = (
    "....#.....",
    "....#.....",
    "..........",
    "....#.....",
    "....###.##",
    "#.###.....",
    "....#.....",
    "..........",
    "....#.....",
    "....#.....",
)


@dataclasses.dataclass(frozen=True)
class MazeParams:
    """Parameters of the maze world (Example 2 and Example 3 of the thesis)."""

    w: int = param(10, "world size: the grid is w x w cells", lo=4, hi=50, integer=True)
    layout: str = param(
        "rooms",
        "walls: 'rooms' = four rooms joined by one-cell passages, 'open' = no walls",
        choices=("rooms", "open"),
    )
    p_fail: float = param(
        0.01, "probability that an action is replaced by a uniformly random move", lo=0, hi=1
    )
    loiter: bool = param(False, "add a fifth action 'stay' (Example 3)")
    loiter_penalty: float = param(-0.1, "reward for taking the stay action", lo=-10, hi=0)
    goal_reward: float = param(1.0, "reward on entering the goal", lo=0, hi=100, lo_open=True)
    t_max: int = param(1000, "episode timeout in steps", lo=1, hi=10**7, integer=True)

    def check(self) -> None:
        """Reject combinations the ranges alone cannot catch."""
        # Below w=5 the left rooms are one cell wide, so a "passage" would be the whole
        # wall and the rooms would merge.
        if self.layout == "rooms" and self.w < 5:
            raise ParamError(
                f"parameter 'w' = {self.w} is too small for layout 'rooms': must be >= 5 "
                "(or use layout 'open')"
            )


def rooms_walls(w: int) -> np.ndarray:
    """The wall mask (w, w) of the four-rooms layout: the hand-drawn one for w=10.

    Other sizes follow the same plan: a wall column at ``(w-1)//2``, a wall row
    at ``w//2`` on its left and at ``w//2 - 1`` on its right, each wall pierced by one
    passage halfway along the stretch it separates.
    """
    if w == 10:
        return np.array([[ch == "#" for ch in row] for row in ROOMS_10], dtype=bool)
    if w < 5:
        raise ValueError(f"the rooms layout needs w >= 5, got {w}")
    walls = np.zeros((w, w), dtype=bool)
    c, rl, rr = (w - 1) // 2, w // 2, w // 2 - 1
    walls[:, c] = True
    walls[rl, :c] = True
    walls[rr, c + 1 :] = True
    walls[rr // 2, c] = False  # top-left <-> top-right (rows both rooms share)
    walls[(rl + 1 + w - 1) // 2, c] = False  # bottom-left <-> bottom-right
    walls[rl, c // 2] = False  # top-left <-> bottom-left
    walls[rr, (c + 1 + w - 1) // 2] = False  # top-right <-> bottom-right
    return walls


class VIResult(NamedTuple):
    """Exact solution of the maze MDP."""

    V: np.ndarray  # (S,) optimal state values
    Q: np.ndarray  # (S, A) optimal action values
    policy: np.ndarray  # (S,) int64 argmax_a Q (first of any ties)
    iterations: int


class Maze(Problem):
    """The maze world as a batched, seeded simulator in the MDP view (one step per decision).

    Batch arrays: ``pos`` (B, 2) int64 (row, col), ``t`` (B,) int64 steps taken, ``done``
    (B, 1) bool, ``dist`` (B,) int64 steps that actually moved the agent.
    """

    name = "maze"
    smdp = False
    length_unit = "moves (length: steps to the goal; distance: moves that changed cell)"
    n_agents = 1
    n_tasks = 1

    def __init__(self, params: MazeParams | Mapping[str, Any] | None = None):
        if params is None or isinstance(params, Mapping):
            params = build(MazeParams, params)
        else:
            # Re-validate: a directly constructed dataclass skips the range checks.
            params = build(MazeParams, dataclasses.asdict(params))
        self.params: MazeParams = params
        w = params.w
        self.w = w
        self.n_states = w * w
        self.t_max = params.t_max  # the episode timeout policy tests use by default
        self.n_actions = 5 if params.loiter else 4
        self.goal = GOAL[0] * w + GOAL[1]
        if params.layout == "rooms":
            self._walls = rooms_walls(w)
        else:
            self._walls = np.zeros((w, w), dtype=bool)
        assert not self._walls[GOAL], "the goal must never be a wall"
        self._walls.setflags(write=False)
        free = ~self._walls.ravel()
        free[self.goal] = False
        self._starts = np.flatnonzero(free)
        self._next = self._successors()

    # -- layout ---------------------------------------------------------------------------
    @property
    def wall_mask(self) -> np.ndarray:
        """Bool (w, w): True where a cell is a wall (read-only)."""
        return self._walls

    def free_cells(self) -> np.ndarray:
        """Bool (S,): True for the non-wall cells (the goal included)."""
        return ~self._walls.ravel()

    def _move(self, pos: np.ndarray, move: np.ndarray) -> np.ndarray:
        """Cells reached from ``pos`` (N, 2) by moves ``move`` (N,): bumps stay put."""
        target = pos + MOVES[move]
        inside = ((target >= 0) & (target < self.w)).all(axis=1)
        clipped = np.clip(target, 0, self.w - 1)
        ok = inside & ~self._walls[clipped[:, 0], clipped[:, 1]]
        return np.where(ok[:, None], target, pos)

    def _successors(self) -> np.ndarray:
        """(S, 5) cell reached from each cell by each of the 5 moves (absorbing cells stay)."""
        s = np.arange(self.n_states)
        pos = np.stack([s // self.w, s % self.w], axis=1)
        nxt = np.empty((self.n_states, len(MOVES)), dtype=np.int64)
        for m in range(len(MOVES)):
            p = self._move(pos, np.full(self.n_states, m))
            nxt[:, m] = p[:, 0] * self.w + p[:, 1]
        absorbing = self._walls.ravel().copy()
        absorbing[self.goal] = True
        nxt[absorbing] = s[absorbing, None]
        return nxt

    # -- episodes -------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, batch: int) -> Batch:
        """Start cells drawn uniformly over the free cells other than the goal."""
        cell = self._starts[rng.integers(0, len(self._starts), size=batch)]
        return Batch(
            {
                "pos": np.stack([cell // self.w, cell % self.w], axis=1).astype(np.int64),
                "t": np.zeros(batch, dtype=np.int64),
                "done": np.zeros((batch, 1), dtype=bool),
                "dist": np.zeros(batch, dtype=np.int64),
            }
        )

    def observe(self, state: Batch) -> np.ndarray:
        """J: the cell index ``row * w + col`` of every episode."""
        return (state["pos"][:, 0] * self.w + state["pos"][:, 1]).astype(np.int64)

    def decide(
        self,
        state: Batch,
        action: np.ndarray,
        rng: np.random.Generator,
        gamma: float = 1.0,
        budget: np.ndarray | None = None,
    ) -> Decision:
        """Take one primitive step for every episode, in place.

        Episodes already done, timed out (t >= t_max) or with no budget left do not move
        and get zero reward and duration 0. The stay action is subject to failure like the
        moves, and its penalty is charged whatever move actually happened. ``gamma`` is
        unused: a single step is not discounted.
        """
        action = np.asarray(action, dtype=np.int64)
        n = len(state)
        if action.shape != (n,) or (n and (action.min() < 0 or action.max() >= self.n_actions)):
            raise ValueError(f"actions must be (B,) ints in [0, {self.n_actions})")
        # Always draw both, so the random stream does not depend on the state.
        fail = rng.random(n) < self.params.p_fail
        random_move = rng.integers(0, 4, size=n)
        move = np.where(fail, random_move, action)

        was_done = state["done"][:, 0].copy()
        t = state["t"]
        active = ~was_done & (t < self.params.t_max)
        if budget is not None:
            active &= np.asarray(budget) > 0
        pos = state["pos"]
        new_pos = np.where(active[:, None], self._move(pos, move), pos)
        moved = (new_pos != pos).any(axis=1)
        reached = active & (new_pos == GOAL).all(axis=1)

        reward = np.where(reached, self.params.goal_reward, 0.0)
        if self.params.loiter:
            reward += np.where(active & (action == STAY), self.params.loiter_penalty, 0.0)
        duration = active.astype(np.int64)

        pos[...] = new_pos
        t += duration
        state["dist"][...] += moved
        state["done"][:, 0] |= reached
        out_of_time = t >= self.params.t_max
        if budget is not None:
            out_of_time |= np.asarray(budget) - duration <= 0
        truncated = ~was_done & ~reached & out_of_time
        return Decision(reward=reward, duration=duration, terminated=reached, truncated=truncated)

    def greedy(self, state: Batch) -> np.ndarray:
        """The hand-coded greedy heuristic: a move that reduces Manhattan distance to the goal.

        Of up/left it takes the one along the axis with more distance left, unless that one
        is a wall and the other is not. It is NOT optimal in a walled maze: it never moves
        away from the goal, so behind a wall with no passage on the way it bumps forever.
        """
        pos = state["pos"]
        row, col = pos[:, 0], pos[:, 1]
        can_up = (row > 0) & ~self._walls[np.maximum(row - 1, 0), col]
        can_left = (col > 0) & ~self._walls[row, np.maximum(col - 1, 0)]
        prefer_up = row >= col
        choose_up = np.where(prefer_up, can_up | ~can_left, can_up & ~can_left)
        # On an edge only one move reduces distance, whatever the walls say.
        choose_up = np.where(col == 0, True, np.where(row == 0, False, choose_up))
        return np.where(choose_up, UP, LEFT).astype(np.int64)

    def episode_metrics(self, state: Batch) -> dict[str, np.ndarray]:
        """``steps`` and ``length`` (steps taken) and ``distance`` (steps that moved)."""
        t = state["t"].astype(np.float64)
        return {"steps": t, "length": t.copy(), "distance": state["dist"].astype(np.float64)}

    def describe(self) -> dict[str, object]:
        return {**super().describe(), "w": self.w, "layout": self.params.layout}

    # -- exact model and ground truth -------------------------------------------------------
    def _move_probs(self) -> np.ndarray:
        """(A, 5): probability that action a results in move m."""
        p = self.params.p_fail
        probs = np.zeros((self.n_actions, len(MOVES)))
        probs[:, :4] = p / 4
        probs[np.arange(self.n_actions), np.arange(self.n_actions)] += 1 - p
        return probs

    def _move_rewards(self) -> np.ndarray:
        """(S, A, 5): reward of action a in cell s when move m happens."""
        absorbing = np.zeros(self.n_states, dtype=bool)
        absorbing[self.goal] = True
        absorbing |= self._walls.ravel()
        r = np.where(self._next == self.goal, self.params.goal_reward, 0.0)
        r = np.repeat(r[:, None, :], self.n_actions, axis=1)
        if self.params.loiter:
            r[:, STAY, :] += self.params.loiter_penalty
        r[absorbing] = 0.0
        return r

    def transition_model(self) -> tuple[np.ndarray, np.ndarray]:
        """Dense ``P[s, a, s']`` and ``R[s, a, s']`` (both (S, A, S) float64).

        Walls and the goal are absorbing with zero reward. Memory is 16 * S^2 * A bytes
        (about 500 MB at w=50); ``value_iteration`` does not need it.
        """
        S, A = self.n_states, self.n_actions
        P = np.zeros((S, A, S))
        R = np.zeros((S, A, S))
        probs, rew = self._move_probs(), self._move_rewards()
        s_idx = np.arange(S)[:, None]
        for a in range(A):
            for m in range(len(MOVES)):
                if probs[a, m]:
                    np.add.at(P[:, a, :], (s_idx[:, 0], self._next[:, m]), probs[a, m])
                    # R is fixed by (s, a, s'): the reward depends only on s' and a.
                    R[s_idx[:, 0], a, self._next[:, m]] = rew[:, a, m]
        return P, R

    def value_iteration(
        self, gamma: float = 0.99, tol: float = 1e-10, max_iter: int = 100_000
    ) -> VIResult:
        """Optimal V, Q and policy by value iteration (Eq. 3.7) until max |dV| < tol.

        Works on the (S, 5) successor table rather than the dense model, so it is cheap
        for every allowed w.
        """
        probs, rew = self._move_probs(), self._move_rewards()
        expected_r = (rew * probs[None]).sum(axis=2)  # (S, A)
        V = np.zeros(self.n_states)
        Q = expected_r.copy()
        iterations = 0
        while iterations < max_iter:
            iterations += 1
            Q = expected_r + gamma * V[self._next] @ probs.T
            V_new = Q.max(axis=1)
            delta = np.abs(V_new - V).max()
            V = V_new
            if delta < tol:
                break
        policy = Q.argmax(axis=1).astype(np.int64)
        return VIResult(V=V, Q=Q, policy=policy, iterations=iterations)

    @staticmethod
    def optimal_actions(Q: np.ndarray, atol: float = 1e-9) -> np.ndarray:
        """Bool (S, A): every action within ``atol`` of the best in its state."""
        return Q >= Q.max(axis=1, keepdims=True) - atol

    def render(self, values: np.ndarray | None = None, policy: np.ndarray | None = None) -> str:
        """ASCII picture: walls '#', goal '*', policy arrows '^>v<o', optional values."""
        lines = []
        for r in range(self.w):
            cells = []
            for c in range(self.w):
                s = r * self.w + c
                if self._walls[r, c]:
                    mark = "#"
                elif s == self.goal:
                    mark = "*"
                elif policy is not None:
                    mark = ARROWS[int(policy[s])]
                else:
                    mark = "."
                if values is None:
                    cells.append(mark)
                elif self._walls[r, c]:
                    cells.append("#" * 6)
                else:
                    cells.append(f"{float(values[s]):5.2f}{mark}")
            lines.append((" " if values is not None else "").join(cells))
        return "\n".join(lines)
