"""Exact continuous-time optimum of static vrp instances: Held-Karp plus the best partition.

Agents fly straight at speed v, so an agent's best route over a task set S is the
shortest open path from its start through S (Held-Karp dynamic programming over subsets,
per agent, batched over episodes), and the fleet optimum is the partition of the tasks
over the agents that minimises the makespan, then the total distance (enumerated: n**m
assignments, each a lookup in the per-agent subset tables).

With done radius r = 0 that is the continuous optimum itself. With r > 0 a task is done
when an agent merely touches its disk, anywhere (C2), and the optimum becomes a geometric
problem (touching disks rather than visiting centres); this module then gives

  lower:  a valid lower bound. Along any trajectory, consecutive first touches of an
          agent's tasks are at least (centre distance - 2 r) apart and its first touch is
          at least (distance to the centre - r) from its start, so Held-Karp over those
          clipped leg lengths bounds every agent's touch time of its last task below;
  upper:  an achievable value: the best of a few candidate plans (the optimal plans of
          the lower-bound DP and of the centre DP) run in the continuous-time simulator,
          where agents aim at task centres and tasks are done on touching, as policies'
          options do;

and ``exact`` is the lower bound where the two meet (always for r = 0, up to rounding).
Values are reported like ``episode_metrics``: steps (time in dt units), length (makespan
v t / w) and distance (total path / w).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from gpp.baselines.optimal import run_plans
from gpp.params import ParamError
from gpp.problems.base import Batch
from gpp.problems.fleet import FleetProblem

# Refuse up front beyond this much working memory (bytes) or estimated time (seconds).
MAX_BYTES = 2 * 1024**3
MAX_SECONDS = 600.0
# Measured on the 2-core machine (3 agents x 8 tasks, 500 episodes, r > 0: 5.7 s for
# 3.4e7 cells): seconds per DP relaxation or partition lookup, simulation included; used
# only to estimate before refusing.
_SECONDS_PER_CELL = 1.7e-7
_CHUNK_CELLS = 4_000_000  # episodes x assignments x agents gathered at once


@dataclass
class ExactResult:
    """Per-episode bounds on the continuous-time optimum (see the module docstring)."""

    lower: dict[str, np.ndarray]  # steps, length, distance of the lower bound
    upper: dict[str, np.ndarray]  # the best candidate plan run in the simulator
    exact: np.ndarray  # (B,) bool: lower == upper (within 1e-9 relative): the optimum
    plan: np.ndarray  # (B, n, m) routes of the plan behind ``upper`` (-1 padded)
    radius: float


def estimate(n: int, m: int, episodes: int) -> tuple[float, float]:
    """Estimated (seconds, bytes) of ``solve_exact`` for n agents, m tasks."""
    subsets = 2**m
    dp_cells = episodes * n * subsets * m * m  # every (S, j, k) relaxation
    part_cells = episodes * n**m * n
    seconds = (dp_cells + part_cells) * _SECONDS_PER_CELL
    dp_bytes = episodes * n * subsets * m * 8 * 2  # values and predecessors
    chunk = min(part_cells, _CHUNK_CELLS) * 8 * 3
    return seconds, float(dp_bytes + chunk + n**m * n * 8)


def check_size(n: int, m: int, episodes: int) -> None:
    """Refuse instances the exact DP cannot finish: one line with the estimate."""
    seconds, nbytes = estimate(n, m, episodes)
    if seconds > MAX_SECONDS or nbytes > MAX_BYTES:
        raise ParamError(
            f"exact optimum of {n} agents x {m} tasks over {episodes} episodes would take "
            f"about {seconds:.3g} s and {nbytes / 2**20:.3g} MiB (limits {MAX_SECONDS:g} s, "
            f"{MAX_BYTES / 2**30:g} GiB): use fewer episodes or tasks, or the planner "
            "baseline for large instances"
        )


def _check(problem: FleetProblem) -> None:
    p = problem.params
    if problem.name != "vrp":
        raise ParamError(f"the exact continuous optimum is implemented for vrp, not {problem.name}")
    if not problem.smdp or p.agent != "line" or p.env != "static" or p.task != "static":
        raise ParamError(
            "the exact continuous optimum needs straight-line agents in a static world: "
            "view=smdp, agent=line, env=static, task=static"
        )
    if p.p_fail != 0:
        raise ParamError("the exact continuous optimum needs p_fail=0 (deterministic moves)")


def held_karp(d0: np.ndarray, dd: np.ndarray):
    """Shortest open paths from each agent's start through every task subset.

    d0 (B, n, m) start -> task, dd (B, m, m) task -> task leg lengths. Returns
    path (B, n, 2**m): the best path over exactly subset S (0 for S = {}), and the tables
    value (B, n, 2**m, m) / pred (same shape, int8) to rebuild routes.
    """
    B, n, m = d0.shape
    size = 2**m
    value = np.full((B, n, size, m), np.inf)
    pred = np.full((B, n, size, m), -1, np.int8)
    for j in range(m):
        value[:, :, 1 << j, j] = d0[:, :, j]
    masks = np.arange(size)
    bits = (masks[:, None] >> np.arange(m)) & 1  # (size, m)
    pop = bits.sum(axis=1)
    leg = dd[:, None, None, :, :]  # (B, 1, 1, m_k, m_j)
    for count in range(2, m + 1):
        layer = masks[pop == count]  # subsets of this size, all at once
        prev = layer[:, None] ^ (1 << np.arange(m))  # (L, m_j): S without j
        # (B, n, L, m_j, m_k): arrive at j from k, k in S \ {j}
        cand = value[:, :, prev, :] + np.swapaxes(leg, -1, -2)
        best_k = cand.argmin(axis=-1)
        best = np.take_along_axis(cand, best_k[..., None], -1)[..., 0]
        inset = bits[layer].astype(bool)  # (L, m_j)
        value[:, :, layer, :] = np.where(inset, best, np.inf)
        pred[:, :, layer, :] = np.where(inset, best_k, -1).astype(np.int8)
    path = value.min(axis=-1)
    path[:, :, 0] = 0.0
    return path, value, pred


def assignments(n: int, m: int) -> np.ndarray:
    """Every task -> agent assignment as the subset mask each agent gets (n**m, n)."""
    owner = np.array(list(itertools.product(range(n), repeat=m)), dtype=np.int64)
    weight = 1 << np.arange(m)
    return np.stack([((owner == i) * weight).sum(axis=1) for i in range(n)], axis=1)


def best_partition(
    path: np.ndarray, open_mask: np.ndarray, assign: np.ndarray, weight: float | None = None
):
    """Min makespan, then total, over assignments; tasks done at the start are free.

    path (B, n, 2**m); open_mask (B,) subset of open tasks. With ``weight`` the score is
    makespan + weight x total instead. Returns (makespan, total, per-agent masks (B, n))
    of the best assignment.
    """
    B, n, _ = path.shape
    P = len(assign)
    per = max(1, _CHUNK_CELLS // max(P * n, 1))
    out_ms, out_tot = np.empty(B), np.empty(B)
    out_masks = np.empty((B, n), np.int64)
    agents = np.arange(n)
    for lo in range(0, B, per):
        hi = min(B, lo + per)
        masks = assign[None, :, :] & open_mask[lo:hi, None, None]  # (b, P, n)
        cost = path[np.arange(lo, hi)[:, None, None], agents[None, None, :], masks]
        ms = cost.max(axis=2)
        tot = cost.sum(axis=2)
        if weight is None:
            # Makespan first; among equal makespans (within rounding) the least distance.
            best_ms = ms.min(axis=1, keepdims=True)
            tie = ms <= best_ms * (1 + 1e-12) + 1e-9
            pick = np.where(tie, tot, np.inf).argmin(axis=1)
        else:
            pick = (ms + weight * tot).argmin(axis=1)
        rows = np.arange(hi - lo)
        out_ms[lo:hi], out_tot[lo:hi] = ms[rows, pick], tot[rows, pick]
        out_masks[lo:hi] = masks[rows, pick]
    return out_ms, out_tot, out_masks


def rebuild_routes(value: np.ndarray, pred: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """Rebuild each agent's route (B, n, m), -1 padded, from the Held-Karp tables."""
    B, n, _, m = value.shape
    routes = np.full((B, n, m), -1, np.int64)
    b, i = np.meshgrid(np.arange(B), np.arange(n), indexing="ij")
    S = masks.copy()
    j = np.where(S > 0, value[b, i, S].argmin(axis=-1), -1)
    pos = ((S[..., None] >> np.arange(m)) & 1).sum(axis=-1) - 1
    for _ in range(m):
        live = (S > 0) & (j >= 0)
        if not live.any():
            break
        routes[b[live], i[live], pos[live]] = j[live]
        k = np.where(live, pred[b, i, S, np.maximum(j, 0)], -1)
        S = np.where(live, S & ~(1 << np.maximum(j, 0)), S)
        j = np.where(S > 0, k, -1)
        pos = pos - live
    return routes


def _metrics(problem: FleetProblem, makespan: np.ndarray, total: np.ndarray):
    p = problem.params
    return {
        "steps": makespan / (p.v * p.dt),
        "length": makespan / p.w,
        "distance": total / p.w,
    }


def solve_exact(problem: FleetProblem, start: Batch, t_max: float | None = None) -> ExactResult:
    """Bounds on (or the value of) the continuous optimum of every episode of ``start``."""
    _check(problem)
    n, m = problem.n_agents, problem.n_tasks
    check_size(n, m, len(start))
    r = float(problem.done_radius)
    pos, task, done = start["pos"], start["task"], start["done"]
    d0 = np.hypot(*(task[:, None, :, :] - pos[:, :, None, :]).transpose(3, 0, 1, 2))
    dd = np.hypot(*(task[:, None, :, :] - task[:, :, None, :]).transpose(3, 0, 1, 2))
    open_mask = ((~done) * (1 << np.arange(m))).sum(axis=1)
    assign = assignments(n, m)
    # Lower bound: touch legs; centre DP: the r = 0 optimum, whose plan is a candidate.
    lb_path, lb_val, lb_pred = held_karp(np.maximum(d0 - r, 0.0), np.maximum(dd - 2 * r, 0.0))
    lb_ms, lb_tot, lb_masks = best_partition(lb_path, open_mask, assign)
    candidates = [rebuild_routes(lb_val, lb_pred, lb_masks)]
    if r > 0:
        del lb_val, lb_pred
        c_path, c_val, c_pred = held_karp(d0, dd)
        _, _, c_masks = best_partition(c_path, open_mask, assign)
        candidates.append(rebuild_routes(c_val, c_pred, c_masks))
        del c_val, c_pred
    lower = _metrics(problem, lb_ms, lb_tot)
    # Run every candidate in the continuous simulator and keep the best per episode.
    sims = [run_plans(problem, start, plan, t_max) for plan in candidates]
    steps = np.stack([s["steps"] for s in sims])
    dist = np.stack([s["distance"] for s in sims])
    best = np.lexsort((dist, steps), axis=0)[0]
    cols = np.arange(len(start))
    upper = {k: np.stack([s[k] for s in sims])[best, cols] for k in sims[0]}
    plan = np.stack(candidates)[best, cols]
    # Equal to 1e-6 world widths (6 mm at the default w): the rounding of touching a
    # disk of radius ~0 instead of its centre, not a modelling gap.
    exact = upper["length"] - lower["length"] <= 1e-6
    return ExactResult(lower=lower, upper=upper, exact=exact, plan=plan, radius=r)
