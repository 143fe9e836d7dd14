"""Agent, task and environment models (Table 4.4) as batched numpy functions.

A fleet problem is composed from one model of each kind:

  agent  line  velocity-constrained point mass flying straight at its target (Section 4.8)
         grid  moves along one axis per step (Manhattan streets)
         uav   constant speed with a bounded turn rate; it cannot stop, so it circles at
               the loiter velocity v_L when unallocated (the thesis's "noloiter" vehicle)
         taxi  ground vehicle on a street grid whose speed follows time-of-day traffic
  task   static | wandering (random walk at task velocity v_T)
  env    static | windy (a per-episode wind plus gusts that push airborne agents)

Every function draws a fixed amount of randomness per call, whatever the state, so a seed
fixes the episodes bit for bit.
"""

from __future__ import annotations

import numpy as np

AGENTS = ("line", "grid", "uav", "taxi")
TASKS = ("static", "wandering")
ENVS = ("static", "windy")
AIRBORNE = ("line", "uav")
# A uav target this close to its turning circle counts as inside it (rounding only).
INSIDE_MARGIN = 1.02

# Compass moves used by the MDP view: up, right, down, left (Example 2's action order).
COMPASS = np.array([[0.0, 1.0], [1.0, 0.0], [0.0, -1.0], [-1.0, 0.0]])


def traffic_speed_factor(hour: np.ndarray) -> np.ndarray:
    """Mean speed as a fraction of free-flow speed by hour of day (0..24).

    Two rush-hour dips (8-9 h and the thesis's 16-20 h peak) and free flow at night; a
    smooth profile so that costs change continuously through the day.
    """
    morning = 0.45 * np.exp(-0.5 * ((hour - 8.5) / 1.2) ** 2)
    evening = 0.55 * np.exp(-0.5 * ((hour - 18.0) / 1.6) ** 2)
    return np.clip(1.0 - morning - evening, 0.1, 1.0)


def move_agents(
    kind: str,
    pos: np.ndarray,
    heading: np.ndarray,
    target: np.ndarray,
    has_target: np.ndarray,
    speed: np.ndarray | float,
    loiter_speed: float,
    dt: float,
    p_fail: float,
    turn_rate: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """One primitive step for every agent: returns (new position, new heading).

    pos, target (B, n, 2); heading (B, n) radians; has_target (B, n) bool; speed is the
    cruise speed (scalar or (B, n)). With probability p_fail an agent moves in a random
    direction instead (action outcome uncertainty).
    """
    fail_u = rng.random(pos.shape[:2])
    fail_dir = rng.random(pos.shape[:2]) * (2 * np.pi)
    step = np.broadcast_to(np.asarray(speed, dtype=np.float64) * dt, pos.shape[:2])
    delta = target - pos
    if kind == "grid" or kind == "taxi":
        # Move along the axis with the larger remaining gap: Manhattan routing.
        use_x = np.abs(delta[..., 0]) >= np.abs(delta[..., 1])
        axis_gap = np.where(use_x, delta[..., 0], delta[..., 1])
        length = np.minimum(np.abs(axis_gap), step)
        move = np.zeros_like(pos)
        move[..., 0] = np.where(use_x, np.sign(axis_gap) * length, 0.0)
        move[..., 1] = np.where(use_x, 0.0, np.sign(axis_gap) * length)
        new_heading = np.where(length > 0, np.arctan2(move[..., 1], move[..., 0]), heading)
    elif kind == "uav":
        desired = np.arctan2(delta[..., 1], delta[..., 0])
        turn = np.angle(np.exp(1j * (desired - heading)))
        max_turn = turn_rate * dt
        dist = np.hypot(delta[..., 0], delta[..., 1])
        # A target inside the turning circle on its side cannot be reached by turning
        # towards it (pure pursuit would orbit it forever): fly straight until it is out.
        # The circle is the one the discrete turns trace (turn max_turn, then move a step):
        # radius step / (2 sin(max_turn / 2)), its centre half a turn ahead of the normal.
        # Tested against the continuous circle (radius v / turn_rate, at the normal) with a
        # 10% margin, targets between the two were taken for inside, then outside, step
        # after step: 2-3% of approaches orbited their target for good (tests/test_uav.py).
        half = min(max_turn / 2, np.pi / 2)  # used only where |turn| > max_turn, so < pi
        r_turn = step / (2 * np.sin(half))
        normal = heading + np.sign(turn) * (np.pi / 2 + half)
        cx = pos[..., 0] + r_turn * np.cos(normal) - target[..., 0]
        cy = pos[..., 1] + r_turn * np.sin(normal) - target[..., 1]
        inside = (np.hypot(cx, cy) < INSIDE_MARGIN * r_turn) & (np.abs(turn) > max_turn)
        turn = np.where(inside, 0.0, np.clip(turn, -max_turn, max_turn))
        turn = np.where(has_target, turn, max_turn)
        new_heading = heading + turn
        v = np.where(has_target, step, loiter_speed * dt)
        # Close enough to reach the target this step along the new heading: go there.
        aligned = has_target & (np.abs(turn) < max_turn) & (dist <= v)
        v = np.where(aligned, dist, v)
        move = np.stack([np.cos(new_heading) * v, np.sin(new_heading) * v], axis=-1)
    else:  # line
        dist = np.sqrt(delta[..., 0] ** 2 + delta[..., 1] ** 2)
        scale = np.minimum(step / np.maximum(dist, 1e-300), 1.0)
        move = delta * scale[..., None]
        # Heading only matters to uav agents; keep it cheap here.
        new_heading = heading
    if p_fail > 0:
        fail = (fail_u < p_fail) & (has_target | (kind == "uav"))
        rand_move = np.stack([np.cos(fail_dir), np.sin(fail_dir)], axis=-1) * step[..., None]
        move = np.where(fail[..., None], rand_move, move)
        new_heading = np.where(fail, fail_dir, new_heading)
    if kind != "uav":
        move = np.where(has_target[..., None], move, 0.0)
    return pos + move, new_heading


def wind_push(
    kind: str, wind: np.ndarray, gust: float, dt: float, shape: tuple, rng: np.random.Generator
) -> np.ndarray:
    """Displacement (B, n, 2) the wind adds this step; zero for ground vehicles."""
    noise = rng.standard_normal(shape + (2,))
    if kind not in AIRBORNE:
        return np.zeros(shape + (2,))
    return (wind[:, None, :] + gust * noise) * dt


def wander_tasks(
    task_pos: np.ndarray, speed: float, dt: float, world: float, rng: np.random.Generator
) -> np.ndarray:
    """Random-walk every task at ``speed``, reflected at the world's edges."""
    angle = rng.random(task_pos.shape[:2]) * (2 * np.pi)
    step = np.stack([np.cos(angle), np.sin(angle)], axis=-1) * (speed * dt)
    moved = task_pos + step
    moved = np.abs(moved)  # reflect at 0
    return world - np.abs(world - moved)  # reflect at w


def point_distance(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Distance from each agent p (B, n, 2) to each point q (B, m, 2), (B, n, m): the same
    floats as ``segment_point_distance(p, p, q)`` (a segment of length 0), at less cost."""
    rx = q[:, None, :, 0] - p[..., 0:1]
    ry = q[:, None, :, 1] - p[..., 1:2]
    return np.sqrt(rx * rx + ry * ry)


def segment_point_distance(p0: np.ndarray, p1: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Distance from each agent's path segment p0->p1 (B, n, 2) to each point q (B, m, 2).

    Task completion (C2) counts an agent passing through the done radius during a step,
    not only ending a step inside it; otherwise coarse steps would jump over tasks.
    """
    # Written per coordinate: reductions over a length-2 axis cost more than the arithmetic.
    x0, y0 = p0[..., 0:1], p0[..., 1:2]  # (B, n, 1)
    dx, dy = p1[..., 0:1] - x0, p1[..., 1:2] - y0
    rx = q[:, None, :, 0] - x0  # (B, n, m)
    ry = q[:, None, :, 1] - y0
    dd = dx * dx + dy * dy
    t = (rx * dx + ry * dy) / np.maximum(dd, 1e-300)
    np.clip(t, 0.0, 1.0, out=t)
    cx = rx - t * dx
    cy = ry - t * dy
    return np.sqrt(cx * cx + cy * cy)
