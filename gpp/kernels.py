"""Compiled kernels of the actor's hot paths, one pass over the batch each.

``jump``: the closed-form vrp option (``Vrp.jump_option``); ``greedy_match``: the greedy
allocation heuristic (``FleetProblem.greedy_allocation``); ``cost_levels``: the absolute
and relative cost levels of J (``gpp.costs.discretise``). In numpy each was tens of
array operations on (B, n, m) arrays of a few entries, numpy's per-call cost times the
row loop inside; here every row is done in registers. The arithmetic is the numpy
formulation's, operation for operation and in the same order (+ - * / sqrt and libm's
pow, no fast-math, so no reassociation or fused multiply-add), and ties and NaN go the
way numpy's went, so seeded runs are bit for bit those of the numpy code these replaced
(tests/test_fast_paths.py). ``cache=True``: a second start loads the machine code from
__pycache__ instead of compiling it (docs/benchmarks/numba.md has the start-up cost).

numba itself is imported at the first call of any kernel, not at import: importing it and
setting up its CPU target costs 0.6-0.8 s of CPU per process, which a command that never
simulates (``gpp --help``, a refused parameter, the console, the recorder) need not pay.
"""

from __future__ import annotations

import math

import numpy as np

_RAW: dict[str, object] = {}  # name -> the Python function, compiled at the first call


class _Kernel:
    """A kernel's name in this module until the first call compiles (or loads) them all."""

    __slots__ = ("name", "fn")

    def __init__(self, fn):
        self.name, self.fn = fn.__name__, None
        _RAW[self.name] = fn

    def __call__(self, *args):
        if self.fn is None:
            _compile_all()
        return self.fn(*args)


def _compile_all() -> None:
    from numba import njit

    # Every module global is rebound to its dispatcher before any is compiled, so a kernel
    # that calls another (jump calls _max0) resolves it as compiled code, not as the proxy.
    compiled = {name: njit(cache=True, nogil=True)(fn) for name, fn in _RAW.items()}
    for name, dispatcher in compiled.items():
        proxy = globals()[name]
        globals()[name] = dispatcher
        if isinstance(proxy, _Kernel):
            proxy.fn = dispatcher  # for callers that imported the proxy by name


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def _max0(x):
    # np.maximum(x, 0.0) exactly: NaN propagates, and -0.0 gives +0.0 (numpy's loop
    # returns its second operand on a tie).
    return x if x > 0.0 or x != x else 0.0


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def jump(
    pos,
    task,
    done,
    alloc,
    dist,
    t,
    hour,
    limit,
    penalty,
    step,
    radius,
    gamma,
    hours_per_k,
    r_goal,
    continuous,
):
    """Run every row's option to its end; returns the new (pos, done, dist, t, hour) and
    (reward, k, goal). Inputs are not written."""
    B, n, _ = pos.shape
    m = task.shape[1]
    new_pos = np.empty_like(pos)
    new_done = np.empty_like(done)
    new_dist = np.empty_like(dist)
    new_t = np.empty_like(t)
    new_hour = np.empty_like(hour)
    reward = np.empty(B)
    k_out = np.empty(B)
    goal = np.empty(B, np.bool_)
    r2 = radius * radius
    n_hit = np.empty((n, m))
    length = np.empty(n)
    ux = np.empty(n)
    uy = np.empty(n)
    tx = np.empty(n)
    ty = np.empty(n)
    for b in range(B):
        first = np.inf
        idle = True
        for i in range(n):
            a = alloc[b, i]
            has = a > 0
            idle = idle and not has
            px, py = pos[b, i, 0], pos[b, i, 1]
            if has:
                tx[i], ty[i] = task[b, a - 1, 0], task[b, a - 1, 1]
            else:
                tx[i], ty[i] = px, py
            dx, dy = tx[i] - px, ty[i] - py
            length[i] = math.sqrt(dx * dx + dy * dy)
            inv = 1.0 / max(length[i], 1e-300)
            ux[i], uy[i] = dx * inv, dy * inv
            for j in range(m):
                rx = task[b, j, 0] - px
                ry = task[b, j, 1] - py
                along = rx * ux[i] + ry * uy[i]
                perp2 = rx * rx + ry * ry - along * along
                half = np.sqrt(r2 - perp2)  # NaN off the chord, as in numpy
                entry = _max0(along - half)
                hits = (perp2 <= r2) and (along + half >= 0.0) and (entry <= length[i])
                if continuous and has and a == j + 1:
                    # An agent's own target is entered at length - r exactly.
                    entry = _max0(length[i] - radius)
                    hits = True
                hits = hits and has and not done[b, j]
                if not hits:
                    nh = np.inf
                elif continuous:
                    nh = entry / step
                else:
                    nh = max(np.ceil(entry / step), 1.0)
                n_hit[i, j] = nh
                if nh < first:
                    first = nh
        k = 1.0 if idle else min(first, limit[b])
        if not continuous:
            k = float(np.int64(k))
        all_done = True
        for i in range(n):
            has = alloc[b, i] > 0
            trav = min(k * step, length[i]) * (1.0 if has else 0.0)
            if has and trav >= length[i]:
                new_pos[b, i, 0], new_pos[b, i, 1] = tx[i], ty[i]
            else:
                new_pos[b, i, 0] = pos[b, i, 0] + ux[i] * trav
                new_pos[b, i, 1] = pos[b, i, 1] + uy[i] * trav
            new_dist[b, i] = dist[b, i] + trav
        for j in range(m):
            d = done[b, j]
            for i in range(n):
                d = d or n_hit[i, j] <= k
            new_done[b, j] = d
            all_done = all_done and d
        new_t[b] = t[b] + k
        new_hour[b] = (hour[b] + k * hours_per_k) % 24.0
        goal[b] = all_done
        total = k if gamma == 1.0 else (1.0 - gamma**k) / (1.0 - gamma)
        if continuous:
            lump = gamma**k * r_goal if all_done else 0.0
        else:
            lump = gamma ** (k - 1.0) * (r_goal - penalty[b]) if all_done else 0.0
        reward[b] = penalty[b] * total + lump
        k_out[b] = k
    return new_pos, new_done, new_dist, new_t, new_hour, reward, k_out, goal


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def greedy_match(cost, alloc, free_tasks):
    """Each free agent to the cheapest available task, cheapest pair first (B, n).

    Busy agents (alloc > 0) keep their task, which no other agent may take; a pair is
    taken only at a finite cost. Ties go to the lowest flat (agent, task) index and a NaN
    cost stops the row, as ``argmin`` over the masked row did.
    """
    B, n, m = cost.shape
    out = alloc.copy()
    free_agent = np.empty(n, np.bool_)
    free_task = np.empty(m, np.bool_)
    for b in range(B):
        for j in range(m):
            free_task[j] = free_tasks[b, j]
        for i in range(n):
            free_agent[i] = alloc[b, i] <= 0
            if not free_agent[i]:
                free_task[alloc[b, i] - 1] = False
        for _ in range(min(n, m)):
            best = -1
            best_v = np.inf
            for f in range(n * m):
                i, j = f // m, f % m
                v = cost[b, i, j] if free_agent[i] and free_task[j] else np.inf
                if v != v:  # argmin stops at the first NaN
                    best, best_v = f, v
                    break
                if best < 0 or v < best_v:
                    best, best_v = f, v
            if not np.isfinite(best_v):
                break  # nothing left to match in this row (or a NaN: argmin's answer)
            i, j = best // m, best % m
            out[b, i] = j + 1
            free_agent[i] = False
            free_task[j] = False
    return out


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def cost_levels(cost, done, ref, top, relative):
    """The absolute/relative cost levels of ``gpp.costs.discretise`` (B, n, m) int64.

    ``ref`` (broadcast to cost's shape) is the absolute scale's reference, already raised
    to 1e-12; ``relative`` takes each row's largest open finite cost instead. Non-finite
    costs (and overflowing quotients) get the top level, -inf quotients level 1.
    """
    B, n, m = cost.shape
    out = np.empty((B, n, m), np.int64)
    for b in range(B):
        if relative:
            r = 0.0
            for f in range(n * m):
                i, j = f // m, f % m
                c = cost[b, i, j]
                v = c if not done[b, j] and np.isfinite(c) else 0.0
                r = v if f == 0 or not r > v else r  # np.maximum's tie: its 2nd operand
            r = r if r > 1e-12 else 1e-12
        for i in range(n):
            for j in range(m):
                if done[b, j]:
                    out[b, i, j] = 0
                    continue
                c = cost[b, i, j]
                x = np.floor(
                    (c if np.isfinite(c) else np.inf) / (r if relative else ref[b, i, j]) * top
                )
                if x != x or x == np.inf:
                    x = top - 1.0
                out[b, i, j] = np.int64(1.0 + min(max(x, 0.0), top - 1.0))
    return out


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def allocate(joint, k, free, keep, alloc, active):
    """The allocation (B, n) a joint option id sets: agent i gets digit i of ``joint`` in
    base ``k`` (0 none, j + 1 task j) where task j is free, else none; agents in ``keep``
    and rows not ``active`` keep ``alloc``."""
    B, n = alloc.shape
    out = np.empty_like(alloc)
    for b in range(B):
        for i in range(n):
            place = 1
            for _ in range(n - 1 - i):
                place *= k
            a = (joint[b] // place) % k
            if not active[b] or keep[b, i]:
                out[b, i] = alloc[b, i]
            else:
                out[b, i] = a if a > 0 and free[b, a - 1] else 0
    return out


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def release(alloc, done):
    """``alloc`` with agents whose task is done set free (0)."""
    B, n = alloc.shape
    out = np.empty_like(alloc)
    for b in range(B):
        for i in range(n):
            a = alloc[b, i]
            out[b, i] = a if a > 0 and not done[b, a - 1] else 0
    return out


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def start_done(pos, task, radius):
    """Tasks done at the start (B, m): within ``radius`` of an agent, the distances of
    ``gpp.dynamics.point_distance``; and the rows where every task is (B,)."""
    B, n, _ = pos.shape
    m = task.shape[1]
    done = np.empty((B, m), np.bool_)
    goal = np.empty(B, np.bool_)
    for b in range(B):
        all_done = True
        for j in range(m):
            d = False
            for i in range(n):
                rx = task[b, j, 0] - pos[b, i, 0]
                ry = task[b, j, 1] - pos[b, i, 1]
                d = d or np.sqrt(rx * rx + ry * ry) <= radius
            done[b, j] = d
            all_done = all_done and d
        goal[b] = all_done
    return done, goal


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def pair_distance(pos, task, manhattan):
    """Distance (B, n, m) from each agent (B, n, 2) to each task (B, m, 2): Euclidean, or
    Manhattan for street-grid agents."""
    B, n, _ = pos.shape
    m = task.shape[1]
    out = np.empty((B, n, m))
    for b in range(B):
        for i in range(n):
            for j in range(m):
                dx = task[b, j, 0] - pos[b, i, 0]
                dy = task[b, j, 1] - pos[b, i, 1]
                out[b, i, j] = abs(dx) + abs(dy) if manhattan else np.sqrt(dx * dx + dy * dy)
    return out


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def hash_find(table, keys, bits):
    """Slot of each key in the linear-probing table ``table`` (int64, -1 = empty, size
    2**bits, Fibonacci hash: the top ``bits`` bits of key * 0x9E3779B97F4A7C15), -1
    where a key is absent (gpp.learning.sparse.PackedHash)."""
    out = np.empty(keys.size, np.int64)
    mask = table.size - 1
    golden = np.uint64(0x9E3779B97F4A7C15)
    shift = np.uint64(64 - bits)
    for i in range(keys.size):
        k = keys[i]
        slot = np.int64((np.uint64(k) * golden) >> shift)
        while True:
            here = table[slot]
            if here == k:
                out[i] = slot
                break
            if here == -1:
                out[i] = -1
                break
            slot = (slot + 1) & mask
    return out


def warm() -> None:
    """Load (or, the first time on a machine, compile) every kernel for the array types the
    problems pass, on one-row inputs: a process that must not pay that inside a timed
    section (the estimate's probe, a test suite) calls this first. About 0.6 s with
    numba's cache, 6-8 s without (docs/benchmarks/numba.md)."""
    pos, task = np.zeros((1, 1, 2)), np.ones((1, 1, 2))
    done, alloc = np.zeros((1, 1), np.bool_), np.ones((1, 1), np.int64)
    one, flag = np.ones(1), np.ones(1, np.bool_)
    dist = np.zeros((1, 1))
    jump(pos, task, done, alloc, dist, one, one, one, one, 1.0, 0.1, 0.9, 0.1, 1.0, True)
    greedy_match(np.ones((1, 1, 1)), alloc, ~done)
    # The reference as discretise passes it: a read-only broadcast of a numpy scalar
    # (over two rows: a one-element broadcast counts as contiguous, another type).
    ref = np.broadcast_to(np.maximum(np.asarray(1.0), 1e-12), (2, 1, 1))
    cost_levels(np.ones((2, 1, 1)), np.zeros((2, 1), np.bool_), ref, 2.0, True)
    allocate(np.zeros(1, np.int64), 2, ~done, done, alloc, flag)
    release(alloc, done)
    start_done(pos, task, 0.1)
    hash_find(np.full(16, -1, np.int64), np.zeros(1, np.int64), 4)
    pair_distance(pos, task, False)
