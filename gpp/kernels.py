"""Compiled kernels of the actor's hot paths, one pass over the batch each.

``jump``: the closed-form vrp option (``Vrp.jump_option``); ``option_steps``: a vrp or
taxi option run primitive step by primitive step where there is no closed form (wind,
action failure, wandering tasks, grid and uav agents, every taxi option;
``FleetProblem._step_loop`` in numpy, which taxi's traffic-bound cabs and nyc speeds
keep); ``greedy_match``: the greedy allocation heuristic
(``FleetProblem.greedy_allocation``); ``cost_levels``: the absolute and relative cost
levels of J (``gpp.costs.discretise``); ``agent_views``, ``agent_candidates``,
``agent_decider`` and ``schedule_rows``: the agent-centric view of vrp-agent
(``gpp.problems.agent_view``), which a lookahead's rollouts read at every simulated
decision. In numpy each was tens of array operations on
(B, n, m) arrays of a few entries, numpy's per-call cost times the row loop inside; here
every row is done in registers. The arithmetic is the numpy formulation's, operation for
operation and in the same order (+ - * / sqrt and libm's pow, no fast-math, so no
reassociation or fused multiply-add), and ties and NaN go the way numpy's went, so seeded
runs are bit for bit those of the numpy code these replaced (tests/test_fast_paths.py;
``option_steps`` also draws the numpy loop's random numbers in its order,
tests/test_option_steps.py). ``cache=True``: a second start loads the machine code from
__pycache__ instead of compiling it (docs/benchmarks/numba.md has the start-up cost).

numba itself is imported at the first call of any kernel, not at import: importing it and
setting up its CPU target costs 0.6-0.8 s of CPU per process, which a command that never
simulates (``gpp --help``, a refused parameter, the console, the recorder) need not pay.
"""

from __future__ import annotations

import math

import numpy as np

from gpp import dynamics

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


def cached() -> bool:
    """Whether numba's cache on disk has an index for every kernel, so that ``warm`` loads
    machine code (0.7 s of CPU) instead of compiling it (26 s cold, 2026-12-24): a
    process that may warm up front but must not compile everything where it would compile
    only what it uses (a fresh container's actor) asks this first. An index may be stale
    after an edit of this module (then ``warm`` recompiles); numba's cache layout is
    private, so anything unexpected in it answers False."""
    import os

    if any(isinstance(k, _Kernel) and k.fn is None for k in globals().values()):
        _compile_all()  # dispatchers only: nothing is compiled or loaded until a call
    try:
        return all(os.path.exists(globals()[name]._cache._cache_file._index_path) for name in _RAW)
    except AttributeError:
        return False


def ready(*names: str) -> bool:
    """Whether kernels ``names`` have machine code in this process (loaded by ``warm`` or
    an earlier call), so that calling them compiles nothing: a caller with a numpy path
    of the same floats (the learner's update) takes the kernels only then."""
    return all(
        not isinstance(k := globals()[name], _Kernel) and bool(k.overloads) for name in names
    )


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


# splitmix64's constants (gpp.keyed_noise): the keyed draws of ``option_steps``.
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLD = np.uint64(0x9E3779B97F4A7C15)
_TAU = 2 * np.pi  # as numpy's ``rng.random(...) * (2 * np.pi)`` groups it
_INSIDE_MARGIN = dynamics.INSIDE_MARGIN  # a uav's turning-circle test (a compile-time constant)


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def _mix(x):
    # gpp.keyed_noise._mix on one uint64 (numba's unsigned arithmetic wraps, as numpy's).
    x = (x ^ (x >> np.uint64(30))) * _M1
    x = (x ^ (x >> np.uint64(27))) * _M2
    return x ^ (x >> np.uint64(31))


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def _keyed(base, call, col):
    # KeyedNoise.random: element ``col`` of the row's ``call``-th draw of this step.
    c = (np.uint64(col) + (np.uint64(call) << np.uint64(32))) * _GOLD
    return np.float64(_mix(base ^ c) >> np.uint64(11)) * 2.0**-53


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def _keyed_normal(base, call, col):
    # KeyedNoise.standard_normal: Box-Muller over draws ``call`` and ``call + 1``.
    u1 = 1.0 - _keyed(base, call, col)
    u2 = _keyed(base, call + 1, col)
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(_TAU * u2)


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def _entry(x0, y0, x1, y1, qx, qy, radius):
    # gpp.problems.fleet.segment_entry_fraction for one segment and one point.
    dx, dy = x1 - x0, y1 - y0
    rx, ry = x0 - qx, y0 - qy
    a = dx * dx + dy * dy
    b = rx * dx + ry * dy
    c = rx * rx + ry * ry - radius * radius
    if c <= 0.0:
        return 0.0
    disc = b * b - a * c
    if not (a > 0.0 and disc >= 0.0):
        return np.inf
    f = (-b - np.sqrt(disc)) / a
    return f if 0.0 <= f <= 1.0 else np.inf


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def _near(x0, y0, x1, y1, qx, qy):
    # gpp.dynamics.segment_point_distance for one segment and one point.
    dx, dy = x1 - x0, y1 - y0
    rx, ry = qx - x0, qy - y0
    t = (rx * dx + ry * dy) / max(dx * dx + dy * dy, 1e-300)
    t = min(max(t, 0.0), 1.0)
    cx, cy = rx - t * dx, ry - t * dy
    return np.sqrt(cx * cx + cy * cy)


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def _penalty(alloc, done, b, r_nloiter, r_ndualalloc):
    # Vrp.constraint_reward for row b: R_nloiter when an agent is idle while an open task
    # has nobody, R_ndualalloc when two agents share an open task.
    n, m = alloc.shape[1], done.shape[1]
    unserved = dual = False
    idle = False
    for i in range(n):
        a = alloc[b, i]
        idle = idle or not (a > 0 and not done[b, a - 1])
    for j in range(m):
        count = 0
        for i in range(n):
            if alloc[b, i] == j + 1:
                count += 1
        if not done[b, j]:
            unserved = unserved or count == 0
            dual = dual or count > 1
    return (r_nloiter if idle and unserved else 0.0) + (r_ndualalloc if dual else 0.0)


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def _fare_penalty(alloc, status, carrying, b, r_nloiter, r_ndualalloc):
    # Taxi.constraint_reward for row b: on waiting fares; a carrier is not idle.
    n, m = alloc.shape[1], status.shape[1]
    idle = False
    for i in range(n):
        idle = idle or (alloc[b, i] == 0 and not carrying[i])
    unserved = dual = False
    for j in range(m):
        if status[b, j] != 0:
            continue
        count = 0
        for i in range(n):
            if alloc[b, i] == j + 1:
                count += 1
        unserved = unserved or count == 0
        dual = dual or count > 1
    return (r_nloiter if idle and unserved else 0.0) + (r_ndualalloc if dual else 0.0)


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def _fares_step(
    b, x0, y0, x1, y1, task, dest, status, carrier, load, done, weight, may, close,
    close_d, delivered, picker, gap, r,
):  # fmt: skip
    # Taxi.update_tasks for row b, the cabs moving x0, y0 -> x1, y1: deliveries by the
    # carrier (C4), then pickups by an empty cab with room allocated to the waiting fare,
    # at most one fare per cab and one cab per fare, nearest pair first (C2). Returns
    # whether any cab delivered or picked up (the option ends).
    n, m = load.shape[1], status.shape[1]
    any_pick = False
    for j in range(m):
        delivered[j] = False
        picker[j] = -1
        for i in range(n):
            gap[i, j] = np.inf
            if not close[i, j] and not close_d[i, j]:
                continue
            if close_d[i, j] and status[b, j] == 1 and carrier[b, j] == i:
                d = _near(x0[i], y0[i], x1[i], y1[i], dest[b, j, 0], dest[b, j, 1])
                delivered[j] = delivered[j] or d <= r
            if may[i, j]:
                d = _near(x0[i], y0[i], x1[i], y1[i], task[b, j, 0], task[b, j, 1])
                if d <= r:
                    gap[i, j] = d
                    any_pick = True
    if any_pick:
        for _ in range(min(n, m)):
            best, best_v = 0, gap[0, 0]
            for f in range(1, n * m):
                if gap[f // m, f % m] < best_v:
                    best, best_v = f, gap[f // m, f % m]
            if not best_v < np.inf:
                break
            bi, bj = best // m, best % m
            picker[bj] = bi
            for j in range(m):
                gap[bi, j] = np.inf
            for i in range(n):
                gap[i, bj] = np.inf
    event = False
    for i in range(n):
        gone = 0.0
        got = 0.0
        for j in range(m):
            if status[b, j] == 1 and carrier[b, j] == i and delivered[j]:
                gone += weight[j]
                event = True
            if picker[j] == i:
                got += weight[j]
                event = True
        w = load[b, i] - gone
        w = w + got
        load[b, i] = 0.0 if abs(w) < 1e-12 else w
    for j in range(m):
        if delivered[j]:
            status[b, j] = 2
            done[b, j] = True
        elif picker[j] >= 0:
            status[b, j] = 1
            carrier[b, j] = picker[j]
    return event


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def option_steps(
    pos,
    heading,
    task,
    done,
    alloc,
    dist,
    t,
    hour,
    wind,
    active,
    limit,
    keyed,
    key,
    last,
    sub,
    rng,
    dest,
    status,
    carrier,
    load,
    weight,
    cap,
    geometry,
    physics,
    rewards,
):
    """Run each active row's vrp or taxi option primitive step by primitive step until it ends:
    ``FleetProblem._step_loop`` over ``_primitive`` for line, grid and uav agents at a
    constant speed, compiled.

    Writes pos, heading, task, done, dist, t, hour and the noise counters last, sub in
    place, and for taxi the fares' status, carrier and the cabs' load; returns (reward, k,
    goal). geometry = (step v dt, done radius, world w, agents 0 line / 1 grid / 2 uav,
    continuous 1/0, taxi 1/0); physics = (p_fail, windy 1/0, gust, dt, wandering 1/0,
    v_T, uav turn rate, loiter speed v_L, speed v); rewards =
    (gamma, R_goal, R_nloiter, R_ndualalloc, penalties on 1/0, taxi R_t). Taxi rows
    follow gpp.problems.taxi (targets, event_fraction, update_tasks, step_reward):
    dest, status (0 waiting, 1 carried, 2 delivered), carrier, load, and the fares'
    weight and cabs' capacity; vrp passes stand-ins it never reads.

    The noise is the numpy loop's, number for number. From a generator: at every step
    the loop's draws for its whole sub-batch, in its order (action failure u and
    direction, gusts, wander; each row after row), over the same shrinking sub-batch of
    running rows (halved whenever half of it has stopped); deterministic variants draw
    them too. From keys: each row's own draws (gpp.keyed_noise.KeyedNoise: calls 1-2
    failure, 3-4 gusts, then the wander). The arithmetic is the numpy step's, operation
    for operation.
    """
    B, n, _ = pos.shape
    m = task.shape[1]
    step, radius, world = geometry[0], geometry[1], geometry[2]
    grid, uav = geometry[3] == 1.0, geometry[3] == 2.0
    continuous, taxi = geometry[4] > 0.0, geometry[5] > 0.0
    p_fail, windy, gust, dt = physics[0], physics[1] > 0.0, physics[2], physics[3]
    wander, v_task = physics[4] > 0.0, physics[5]
    turn_rate, v_loiter = physics[6], physics[7]  # physics[8], v, is in step = v dt
    # A uav's turn limit per step and the circle its discrete turns trace
    # (dynamics.move_agents): the same for every agent and step of the call.
    max_turn = turn_rate * dt
    half = min(max_turn / 2, np.pi / 2)  # read only where |turn| > max_turn, so < pi
    r_turn = step / (2 * np.sin(half)) if uav else 0.0
    gamma, r_goal, r_nloiter, r_ndual = rewards[0], rewards[1], rewards[2], rewards[3]
    penalties, r_time = rewards[4] > 0.0, rewards[5]
    slack = 1e-6 if continuous else 0.0
    wander_call = 5 if windy else 3
    reward = np.zeros(B)  # the option's discounted reward so far, per row
    k_out = np.zeros(B)  # its duration so far
    goal = np.zeros(B, np.bool_)
    disc = np.ones(B)
    idle = np.zeros(B, np.bool_)
    left = np.zeros(B, np.int64)
    idx = np.empty(B, np.int64)  # the sub-batch: rows whose option may still run
    S = 0
    for b in range(B):
        if active[b]:
            idx[S] = b
            S += 1
            any_alloc = False
            for i in range(n):
                any_alloc = any_alloc or alloc[b, i] > 0
            idle[b] = not any_alloc
            # A bound on the steps, so that no row can hold this (GIL-free,
            # uninterruptible) loop forever: an option takes at most ceil(limit) whole
            # steps plus cut ones, and a cut step ends it unless rounding hid its event.
            left[b] = np.int64(np.ceil(limit[b])) + 64
    run = np.ones(B, np.bool_)
    fail_us = np.zeros((B, n))
    fail_dirs = np.zeros((B, n))
    gusts = np.zeros((B, n, 2))
    wanders = np.zeros((B, m))
    x0 = np.empty(n)
    y0 = np.empty(n)
    x1 = np.empty(n)
    y1 = np.empty(n)
    part = np.empty(n)
    h1 = np.empty(n)
    moved = np.empty(n)  # each agent's distance this step
    close = np.empty((n, m), np.bool_)
    close_d = np.empty((n, m), np.bool_)  # taxi: near a destination
    may = np.empty((n, m), np.bool_)  # taxi: cab i may pick fare j up
    carrying = np.zeros(n, np.bool_)
    own = np.zeros(n, np.int64)
    delivered = np.zeros(m, np.bool_)
    picker = np.zeros(m, np.int64)
    pair_gap = np.empty((n, m))
    while S > 0:
        if not keyed:
            for r in range(S):
                for i in range(n):
                    fail_us[r, i] = rng.random()
            for r in range(S):
                for i in range(n):
                    fail_dirs[r, i] = rng.random() * _TAU
            if windy:
                for r in range(S):
                    for i in range(n):
                        for c in range(2):
                            gusts[r, i, c] = rng.standard_normal()
            if wander:
                for r in range(S):
                    for j in range(m):
                        wanders[r, j] = rng.random() * _TAU
        n_run = 0
        for r in range(S):
            if not run[r]:
                continue
            b = idx[r]
            base = np.uint64(0)
            if keyed:
                here = np.int64(np.floor(t[b] + 1e-9))
                sub[b] = sub[b] + 1 if here == last[b] else 0
                last[b] = here
                base = _mix(key[b] ^ (np.uint64(here) * _M1) ^ (np.uint64(sub[b]) * _M2))
            if taxi:  # Taxi._carry: who carries what (the first fare, as argmax)
                for i in range(n):
                    carrying[i] = False
                    own[i] = 0
                for j in range(m):
                    if status[b, j] == 1 and not carrying[carrier[b, j]]:
                        carrying[carrier[b, j]] = True
                        own[carrier[b, j]] = j
                pen = 0.0
                if penalties:
                    pen = _fare_penalty(alloc, status, carrying, b, r_nloiter, r_ndual)
            else:
                pen = _penalty(alloc, done, b, r_nloiter, r_ndual) if penalties else 0.0
            was_done = True
            for j in range(m):
                was_done = was_done and done[b, j]
            # dynamics.move_agents (line or grid), the wind's push, the world's edge.
            for i in range(n):
                a = alloc[b, i]
                has = a > 0
                px, py = pos[b, i, 0], pos[b, i, 1]
                x0[i], y0[i] = px, py
                tx, ty = (task[b, a - 1, 0], task[b, a - 1, 1]) if has else (px, py)
                if taxi:  # Taxi.targets: a carrier heads for its fare's destination (C3)
                    ja = max(a - 1, 0)
                    has = carrying[i] or (a > 0 and status[b, ja] == 0)
                    if carrying[i]:
                        tx, ty = dest[b, own[i], 0], dest[b, own[i], 1]
                    elif has:
                        tx, ty = task[b, ja, 0], task[b, ja, 1]
                    else:
                        tx, ty = px, py
                dx, dy = tx - px, ty - py
                hd = heading[b, i]
                if grid:
                    use_x = abs(dx) >= abs(dy)
                    gap = dx if use_x else dy
                    length = min(abs(gap), step)
                    sign = 1.0 if gap > 0.0 else (-1.0 if gap < 0.0 else 0.0)
                    mx = sign * length if use_x else 0.0
                    my = 0.0 if use_x else sign * length
                    if length > 0.0:
                        # np.arctan2(my, mx) of an axis move, exactly: atan2 of (+0, x < 0)
                        # is the double nearest pi, of (y, +0) the one nearest +-pi/2.
                        if use_x:
                            hd = 0.0 if mx > 0.0 else np.pi
                        else:
                            hd = np.pi / 2 if my > 0.0 else -np.pi / 2
                elif uav:
                    # Bounded turn rate; it cannot stop, so it circles when unallocated.
                    # The libm calls (20-30 ns each, the most of a step) are made only where
                    # their result is used; the floats are those of computing them all.
                    turn = max_turn
                    if has:
                        x = np.arctan2(dy, dx) - hd
                        turn = np.arctan2(np.sin(x), np.cos(x))  # np.angle(np.exp(1j * x))
                        if abs(turn) > max_turn:
                            # A target inside the turning circle on its side cannot be
                            # reached by turning towards it: fly straight until it is out.
                            # The circle the discrete turns trace (r_turn, above). Only a
                            # turn beyond the step's limit asks.
                            normal = hd + (1.0 if turn > 0.0 else -1.0) * (np.pi / 2 + half)
                            cx = px + r_turn * np.cos(normal) - tx
                            cy = py + r_turn * np.sin(normal) - ty
                            if np.hypot(cx, cy) < _INSIDE_MARGIN * r_turn:
                                turn = 0.0
                            else:
                                turn = min(max(turn, -max_turn), max_turn)
                    hd = hd + turn
                    v = step if has else v_loiter * dt
                    # hypot(dx, dy) <= v needs both gaps within v: else no hypot.
                    if has and abs(turn) < max_turn and abs(dx) <= v and abs(dy) <= v:
                        d = np.hypot(dx, dy)
                        if d <= v:
                            v = d  # close enough to reach the target this step: go there
                    mx, my = np.cos(hd) * v, np.sin(hd) * v
                else:
                    d = np.sqrt(dx * dx + dy * dy)
                    scale = min(step / max(d, 1e-300), 1.0)
                    mx, my = dx * scale, dy * scale
                if p_fail > 0.0:
                    fail_u = _keyed(base, 1, i) if keyed else fail_us[r, i]
                    fail_dir = _keyed(base, 2, i) * _TAU if keyed else fail_dirs[r, i]
                    if fail_u < p_fail and (has or uav):
                        mx, my = np.cos(fail_dir) * step, np.sin(fail_dir) * step
                        hd = fail_dir
                if not has and not uav:
                    mx, my = 0.0, 0.0
                qx, qy = px + mx, py + my
                if windy and not grid:  # ground vehicles feel no wind
                    g0 = _keyed_normal(base, 3, 2 * i) if keyed else gusts[r, i, 0]
                    g1 = _keyed_normal(base, 3, 2 * i + 1) if keyed else gusts[r, i, 1]
                    qx = qx + (wind[b, 0] + gust * g0) * dt
                    qy = qy + (wind[b, 1] + gust * g1) * dt
                if uav:  # aircraft may overfly the edge while they turn back
                    x1[i], y1[i] = qx, qy
                else:
                    x1[i] = min(max(qx, 0.0), world)
                    y1[i] = min(max(qy, 0.0), world)
                h1[i] = hd
                # Tasks farther from p0 than the done radius plus the step's length cannot
                # be reached on any part of the step (a margin covers rounding): no event
                # search for them. Most pairs are far, and the search is most of the cost.
                sx, sy = x1[i] - px, y1[i] - py
                reach = radius + slack + np.sqrt(sx * sx + sy * sy)
                reach2 = reach * reach * (1.0 + 1e-9) + 1e-9
                for j in range(m):
                    rx, ry = task[b, j, 0] - px, task[b, j, 1] - py
                    close[i, j] = rx * rx + ry * ry <= reach2
                    if taxi:
                        rx, ry = dest[b, j, 0] - px, dest[b, j, 1] - py
                        close_d[i, j] = rx * rx + ry * ry <= reach2
                        # Taxi.update_tasks' ``eligible`` but for the distance, on the
                        # state the step began with: near, empty, room, allocated to j
                        # waiting (only near pairs are ever looked at).
                        may[i, j] = (
                            close[i, j]
                            and load[b, i] + weight[j] <= cap[i] + 1e-12
                            and not carrying[i]
                            and status[b, j] == 0
                            and alloc[b, i] == j + 1
                        )
                if continuous:
                    # hypot(u, v) >= max(|u|, |v|): where either gap passes 1e-9 the agent
                    # has not arrived, and neither hypot below is needed (the same bits).
                    ax, ay = x1[i] - tx, y1[i] - ty
                    arrived = has and abs(ax) <= 1e-9 and abs(ay) <= 1e-9
                    arrived = arrived and np.hypot(ax, ay) <= 1e-9
                    part[i] = 1.0
                    if arrived:
                        span = np.hypot(x1[i] - px, y1[i] - py)
                        part[i] = span / max(max(span, step), 1e-300)
            # Continuous time: the step ends at its first event (an agent entering an
            # open task's done radius), located on each agent's straight path.
            frac = 1.0
            if continuous:
                first = np.inf
                for i in range(n):
                    f = np.inf
                    for j in range(m):
                        if taxi:
                            # Taxi.event_fraction: the carrier at its fare's destination,
                            # an allocated empty cab with room at its waiting fare.
                            if close_d[i, j] and status[b, j] == 1 and carrier[b, j] == i:
                                e = _entry(
                                    x0[i], y0[i], x1[i], y1[i], dest[b, j, 0], dest[b, j, 1], radius
                                )
                                f = min(f, e)
                            if may[i, j]:
                                e = _entry(
                                    x0[i], y0[i], x1[i], y1[i], task[b, j, 0], task[b, j, 1], radius
                                )
                                f = min(f, e)
                        elif close[i, j] and not done[b, j]:
                            e = _entry(
                                x0[i], y0[i], x1[i], y1[i], task[b, j, 0], task[b, j, 1], radius
                            )
                            f = min(f, e)
                    if f < np.inf:
                        first = min(first, f * part[i])
                frac = min(min(first, 1.0), min(limit[b] - k_out[b], 1.0))
                for i in range(n):
                    along = frac / max(part[i], 1e-300) if part[i] > 0 else 1.0
                    along = min(along, 1.0)
                    x1[i] = x0[i] + along * (x1[i] - x0[i])
                    y1[i] = y0[i] + along * (y1[i] - y0[i])
                    h = heading[b, i]
                    if h1[i] != h:  # (else the turn is 0.0 and the heading stays, exactly)
                        turn = (h1[i] - h + np.pi) % (2 * np.pi) - np.pi
                        h1[i] = h + frac * turn
            event = False
            if taxi:
                event = _fares_step(
                    b, x0, y0, x1, y1, task, dest, status, carrier, load, done, weight, may,
                    close, close_d, delivered, picker, pair_gap,
                    radius + slack,
                )  # fmt: skip
            # Vrp.update_tasks: any agent's path through an open task's radius does it.
            for j in range(m):
                if taxi:
                    break
                if done[b, j]:
                    continue  # (a done task has no event to give)
                hit = False
                for i in range(n):
                    if close[i, j]:
                        d = _near(x0[i], y0[i], x1[i], y1[i], task[b, j, 0], task[b, j, 1])
                        hit = hit or d <= radius + slack
                if hit:
                    done[b, j] = True
                    event = True
            if wander:  # dynamics.wander_tasks, open tasks only (a done task stays)
                for j in range(m):
                    if done[b, j]:
                        continue
                    angle = _keyed(base, wander_call, j) * _TAU if keyed else wanders[r, j]
                    qx, qy = task[b, j, 0], task[b, j, 1]
                    tx = world - abs(world - abs(qx + np.cos(angle) * (v_task * dt)))
                    ty = world - abs(world - abs(qy + np.sin(angle) * (v_task * dt)))
                    if continuous:
                        tx, ty = qx + frac * (tx - qx), qy + frac * (ty - qy)
                    task[b, j, 0], task[b, j, 1] = tx, ty
            for i in range(n):
                # hypot(0, 0) is 0.0: an agent that stood still (idle, or at its task)
                # needs no call (libm's hypot is about ten times a sqrt here).
                gx, gy = x1[i] - x0[i], y1[i] - y0[i]
                moved[i] = np.hypot(gx, gy) if gx != 0.0 or gy != 0.0 else 0.0
                dist[b, i] = dist[b, i] + moved[i]
                pos[b, i, 0], pos[b, i, 1] = x1[i], y1[i]
                heading[b, i] = h1[i]
            t0 = t[b]
            t[b] = t0 + frac
            h = hour[b] + frac * (dt / 3600.0)
            hour[b] = h if 0.0 <= h < 24.0 else h % 24.0  # (% is the identity there)
            all_done = True
            for j in range(m):
                all_done = all_done and done[b, j]
            goal_now = all_done and not was_done
            lump = r_goal if goal_now else 0.0
            if taxi:  # Taxi.step_reward: R_t per second of every cab moving or allocated
                count = 0
                for i in range(n):
                    if alloc[b, i] > 0 or moved[i] > 0.0:
                        count += 1
                plain = r_time * (dt * count)
                lump = plain + lump
                plain = plain + 0.0
            else:
                plain = 0.0
            if continuous:
                # gamma**1.0 is gamma exactly, and a zero rate or lump adds 0.0 whatever
                # it is multiplied by: pow only where it can change a bit.
                rate = plain + pen  # step_reward without the goal, plus the penalty
                lump = lump - rate + pen
                rew = 0.0
                if rate != 0.0:
                    total = frac if gamma == 1.0 else (1.0 - gamma**frac) / (1.0 - gamma)
                    rew = rate * total
                if lump != 0.0:
                    rew = rew + lump * (gamma if frac == 1.0 else gamma**frac)
                took = t[b] - t0
                reward[b] += disc[b] * rew
                disc[b] = disc[b] * (gamma if took == 1.0 else gamma**took)
                k_out[b] += took
            else:
                took = 1.0
                reward[b] += disc[b] * (lump + (0.0 if goal_now else pen))
                disc[b] = disc[b] * gamma
                k_out[b] += 1.0
            goal[b] = goal[b] or goal_now
            left[b] -= 1
            # 1e-9 of a step: fractional durations need not add up to the limit exactly.
            stop = goal_now or event or idle[b] or k_out[b] >= limit[b] - 1e-9
            if stop or (continuous and took <= 0.0) or left[b] <= 0:
                run[r] = False
            else:
                n_run += 1
        if n_run == 0 or n_run * 2 <= S:  # the numpy loop's shrink, at the same steps
            w = 0
            for r in range(S):
                if run[r]:
                    idx[w] = idx[r]
                    w += 1
            S = w
            for r in range(S):
                run[r] = True
    return reward, k_out, goal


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
def _home(k, bits, group):
    # Fibonacci hashing: the top ``bits`` bits of k * 2**64 / golden ratio (mod 2**64).
    # With group > 1, of k // group, plus k % group: a state's ``group`` actions (keys
    # s * A + a) start at consecutive slots, so reading its row touches a few cache lines
    # instead of A scattered ones (gpp.learning.sparse, "Layout").
    if group == 1:
        return np.int64((np.uint64(k) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(64 - bits))
    s = k // group
    h = np.int64((np.uint64(s) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(64 - bits))
    return (h + (k - s * group)) & ((np.int64(1) << bits) - 1)


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def hash_find(table, keys, bits, group):
    """Slot of each key in the linear-probing table ``table`` (int64, -1 = empty, size
    2**bits, home slot ``_home``: Fibonacci hashing of key // group, plus key % group),
    -1 where a key is absent (gpp.learning.sparse.PackedHash)."""
    out = np.empty(keys.size, np.int64)
    mask = table.size - 1
    for i in range(keys.size):
        k = keys[i]
        slot = _home(k, bits, group)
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


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def hash_rows(table, vals, states, A, bits, init, out):
    """Every action's value of each state in ``states`` (``out``: len(states) x A) from a
    table grouped by A (``hash_find``'s layout with group = A: action a of state s homes
    at s's slot plus a), ``init`` where absent: one home per state, no division, and the
    row's probes walk adjacent slots (gpp.learning.sparse.SparseTable.rows)."""
    mask = table.size - 1
    for i in range(states.size):
        s = states[i]
        h = np.int64((np.uint64(s) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(64 - bits))
        for a in range(A):
            k = s * A + a
            slot = (h + a) & mask
            while True:
                here = table[slot]
                if here == k:
                    out[i, a] = vals[slot]
                    break
                if here == -1:
                    out[i, a] = init
                    break
                slot = (slot + 1) & mask


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def _row_argmax(q, row):
    # numpy's argmax of q[row]: the first maximum, or the first NaN if there is one.
    b, v = 0, q[row, 0]
    if v == v:
        for j in range(1, q.shape[1]):
            x = q[row, j]
            if x != x:
                return j
            if x > v:
                v, b = x, j
    return b


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def pi3_rows(q, s, u, rand, episode, E, eps_min, eps_max, eta, action, best, kind):
    """pi_3 (``gpp.learning.behaviour.Pi3``) on a dense table, row by row as its numpy
    path computes it: the learned argmax (``greedy_actions``: the first maximum, the first
    NaN if any), P(Q) of Eq. 4.17 (``linear_schedule``), then the class of each row from
    its uniform ``u``: the argmax (kind 0), the heuristic (kind 1; ``action`` holds the
    random one until the caller fills those rows) or the random action ``rand`` (kind 2)."""
    top, div = float(E), float(max(E, 1))
    for i in range(s.size):
        b = _row_argmax(q, s[i])
        best[i] = b
        pq = eps_min + (eps_max - eps_min) * (min(float(episode[i]), top) / div)
        if u[i] < pq:
            action[i], kind[i] = b, 0
        else:
            action[i], kind[i] = rand[i], 1 if u[i] < pq + (1 - pq) * eta else 2


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def hash_place(table, vals, keys, values, bits, group):
    """Put distinct ``keys`` known to be absent into ``table`` (``hash_find``'s linear
    probing and hash) with their ``values``, one key after another: each takes the first
    empty slot from its hash on. numpy's rounds (every key at once, collisions retried)
    were most of an actor's join with a 10M-entry keyframe (docs/benchmarks/
    adoption_large.md)."""
    mask = table.size - 1
    for i in range(keys.size):
        k = keys[i]
        slot = _home(k, bits, group)
        while table[slot] != -1:
            slot = (slot + 1) & mask
        table[slot] = k
        vals[slot] = values[i]


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def smdp_targets(q, counts, s, a, r, s2, gk, term, alpha, alpha_d, bits, fw, packed):
    """The first half of one SMDP-Q wave on a dense table with dense visit counts, as the
    numpy path of ``gpp.learning.learners.SMDPQ`` computes it: ``fw[:, 0]`` the TD errors
    ``r + gk max Q(s2) - Q(s, a)`` (``gk`` = gamma**k) against the table before the
    wave, ``fw[:, 4]`` the step sizes ``alpha / (1 + alpha_d n(s, a))``, and ``packed``
    each row's flat key shifted left by ``bits`` with its row number below, distinct
    values whose sorted order is ``stable_order``'s (numpy sorts them: its vectorised sort
    took a third of the time of numba's). Nothing else is written."""
    A = q.shape[1]
    for i in range(s.size):
        boot = 0.0
        if not term[i]:
            # DenseTable.max: the entry at the first maximum, the first NaN if any.
            boot = gk[i] * q[s2[i], _row_argmax(q, s2[i])]
        key = s[i] * A + a[i]
        fw[i, 0] = (r[i] + boot) - q[s[i], a[i]]
        fw[i, 4] = alpha / (1.0 + alpha_d * counts[key])
        packed[i] = (key << bits) | i


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def smdp_groups(packed, bits, fw, iw):
    """The second half: the sorted ``packed`` rows grouped by key. Per distinct key ``d``:
    ``iw[d, 0]`` the key, ``iw[d, 1]`` its rows, ``fw[d, 1]`` the sum of beta * delta over
    them in row order (``np.bincount``'s order). Per key hit more than once ``g``:
    ``fw[g, 2]`` the sum of its betas; per row of such keys ``t``, in key order,
    ``fw[t, 3]`` its beta and ``iw[t, 2]`` its ``g``, for the caller's logarithms (numpy's
    log1p and expm1, whose last bits libm's do not share). Returns (distinct keys, keys
    hit more than once, their rows)."""
    n, low = packed.size, (np.int64(1) << bits) - 1
    m = g = t = 0
    i = 0
    while i < n:
        key = packed[i] >> bits
        j, v = i, 0.0
        while j < n and (packed[j] >> bits) == key:
            row = packed[j] & low
            v += fw[row, 4] * fw[row, 0]
            j += 1
        iw[m, 0], iw[m, 1], fw[m, 1] = key, j - i, v
        if j - i > 1:
            b0 = 0.0
            for u in range(i, j):
                beta = fw[packed[u] & low, 4]
                b0 += beta
                fw[t, 3], iw[t, 2] = beta, g
                t += 1
            fw[g, 2] = b0
            g += 1
        m += 1
        i = j
    return m, g, t


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def _digitize(x, edges):
    # np.digitize(x, edges) for increasing edges: how many edges are <= x; NaN sorts after
    # every edge, as searchsorted puts it.
    if x != x:
        return edges.size
    k = 0
    for e in range(edges.size):
        if edges[e] <= x:
            k += 1
    return k


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def _floor9(x):
    # np.maximum(x, 1e-9): NaN propagates.
    return x if x >= 1e-9 or x != x else 1e-9


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def _min_nan(a, b):
    # np.minimum (and the .min reduction): NaN propagates.
    if a != a or b != b:
        return np.nan
    return a if a <= b else b


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def _max_nan(a, b):
    if a != a or b != b:
        return np.nan
    return a if a >= b else b


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def _row_unclaimed(alloc, done, b, unclaimed):
    """Row ``b``'s open tasks nobody is allocated to, into ``unclaimed`` (m,)."""
    for j in range(done.shape[1]):
        unclaimed[j] = not done[b, j]
    for i in range(alloc.shape[1]):
        if alloc[b, i] > 0:
            unclaimed[alloc[b, i] - 1] = False


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def _row_candidates(cost, greedy, alloc, done, agent, b, K, unclaimed, cand):
    """One row of ``AgentView.candidates`` into ``cand`` (K,), ``unclaimed`` (m,) filled."""
    m = done.shape[1]
    _row_unclaimed(alloc, done, b, unclaimed)
    if agent[b] < 0:
        for k in range(K):
            cand[k] = -2
        return
    ag = agent[b]
    g = greedy[b, ag] - 1
    cand[0] = g if g >= 0 else -1
    # The K - 1 cheapest other unclaimed tasks, ties to the lower index (a stable argsort);
    # an infinite cost is no candidate.
    for k in range(1, K):
        best, best_v = -1, np.inf
        for j in range(m):
            if not unclaimed[j] or j == g:
                continue
            taken = False
            for q in range(1, k):
                taken = taken or cand[q] == j
            v = cost[b, ag, j]
            if not taken and v < best_v:
                best, best_v = j, v
        cand[k] = best if best >= 0 else -2


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def agent_candidates(cost, greedy, alloc, done, agent, K):
    """``AgentView.candidates`` (B, K): slot 0 the greedy task (-1 idle), then the agent's
    other unclaimed open tasks nearest first (-2 missing), all -2 where ``agent`` < 0."""
    B, m = done.shape
    out = np.empty((B, K), np.int64)
    unclaimed = np.empty(m, np.bool_)
    for b in range(B):
        _row_candidates(cost, greedy, alloc, done, agent, b, K, unclaimed, out[b])
    return out


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def _row_schedule(cost, hop, alloc, unclaimed, b, ag, t, take, mine, ready, reach, left):
    """Makespan of the greedy list schedule that starts with ``ag`` at task ``t``
    (``AgentView.schedule_makespan``, one row and slot; scratch ready (n,), reach (n, m),
    left (m,))."""
    n, m = alloc.shape[1], unclaimed.size
    for i in range(n):
        if alloc[b, i] > 0:
            own_task = alloc[b, i] - 1
            ready[i] = cost[b, i, own_task]
            for j in range(m):
                reach[i, j] = hop[b, own_task, j]
        else:
            ready[i] = 0.0
            for j in range(m):
                reach[i, j] = cost[b, i, j]
    ready[ag] = mine if take else 0.0
    for j in range(m):
        reach[ag, j] = hop[b, t, j] if take else cost[b, ag, j]
    todo = 0
    for j in range(m):
        left[j] = unclaimed[j] and not (take and j == t)
        todo += left[j]
    for _ in range(todo):
        # argmin over the (agent, task) pairs of the finish time: the first minimum, or
        # the first NaN.
        who, task, best_v = 0, 0, np.inf
        found = False
        for f in range(n * m):
            i, j = f // m, f % m
            v = ready[i] + reach[i, j] if left[j] else np.inf
            if v != v:
                who, task, best_v = i, j, v
                break
            if not found or v < best_v:
                who, task, best_v, found = i, j, v, True
        ready[who] = best_v
        for j in range(m):
            reach[who, j] = hop[b, task, j]
        left[task] = False
    est = ready[0]
    for i in range(1, n):
        est = _max_nan(est, ready[i])
    return est


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def schedule_rows(cost, hop, alloc, done, agent, cand, mine):
    """``AgentView.schedule_makespan`` (B, K) for agent ``agent`` at each candidate."""
    B, n, m = cost.shape
    K = cand.shape[1]
    out = np.empty((B, K))
    unclaimed = np.empty(m, np.bool_)
    ready, reach, left = np.empty(n), np.empty((n, m)), np.empty(m, np.bool_)
    for b in range(B):
        _row_unclaimed(alloc, done, b, unclaimed)
        for k in range(K):
            take = cand[b, k] >= 0
            t = cand[b, k] if take else 0
            out[b, k] = _row_schedule(
                cost, hop, alloc, unclaimed, b, agent[b], t, take, mine[b, k], ready, reach, left
            )
    return out


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def agent_views(
    cost, hop, greedy, alloc, decided, done, agent, K, span, first_edges, ratio_edges,
    iso_edges, margin_edges, use_margin, mode, b_first_edges, b_ratio_edges, open_cap,
    others_cap, slot_place,
):  # fmt: skip
    """``AgentView.agent_view``: (canonical state id (B,), candidates (B, K)).

    cost (B, n, m) agent -> task and hop (B, m, m) task -> task travel times; greedy the
    greedy allocation (B, n); mode 0 no makespan level, 1 the bottleneck, 2 the order
    (list schedule) view. The levels are computed as the numpy formulation computed them
    (tests/test_agent_view_kernel.py holds it and compares every view).
    """
    B, n, m = cost.shape
    rank_levels = 3
    second_levels = rank_levels if not use_margin else margin_edges.size + 1
    iso_levels = iso_edges.size + 1
    b_levels = 1 if mode == 0 else max(b_first_edges.size, b_ratio_edges.size) + 1
    s_out = np.empty(B, np.int64)
    c_out = np.empty((B, K), np.int64)
    unclaimed = np.empty(m, np.bool_)
    arrive = np.empty((n, m))
    mine = np.empty(K)
    est = np.empty(K)
    code = np.empty(K, np.int64)
    best = np.empty(m)
    ready, reach, left = np.empty(n), np.empty((n, m)), np.empty(m, np.bool_)
    for b in range(B):
        cand = c_out[b]
        _row_candidates(cost, greedy, alloc, done, agent, b, K, unclaimed, cand)
        ag = max(agent[b], 0)
        # Arrival estimate of every agent at every task: a free agent flies straight, a
        # busy one finishes its own task first; the deciding agent flies straight.
        for i in range(n):
            busy = alloc[b, i] > 0 and i != ag
            own_task = max(alloc[b, i] - 1, 0)
            own = cost[b, i, own_task]
            for j in range(m):
                arrive[i, j] = own + hop[b, own_task, j] if busy else cost[b, i, j]
        for k in range(K):
            mine[k] = cost[b, ag, max(cand[k], 0)]
        c0 = mine[0]
        has0 = cand[0] >= 0
        for k in range(K):
            t = max(cand[k], 0)
            if has0 and k > 0:
                lvl = _digitize(mine[k] / _floor9(c0), ratio_edges)
            else:
                lvl = _digitize(mine[k] / span, first_edges)
            if not use_margin:
                ahead = 0
                for i in range(n):
                    ahead += arrive[i, t] < mine[k]
                second = min(ahead, rank_levels - 1)
            else:
                lo = np.inf
                for i in range(n):
                    lo = _min_nan(lo, np.inf if i == ag else arrive[i, t])
                margin = lo / _floor9(mine[k])
                second = _digitize(margin if np.isfinite(margin) else 1e9, margin_edges)
            # Isolation: travel time from the candidate to its nearest other open task.
            iso = np.inf
            for j in range(m):
                if not done[b, j] and j != t:
                    iso = _min_nan(iso, hop[b, t, j])
            rel = iso / _floor9(mine[k])
            isl = _digitize(rel if np.isfinite(rel) else 1e9, iso_edges)
            code[k] = 2 + (lvl * second_levels + second) * iso_levels + isl
        if mode != 0:
            if mode == 2:
                for k in range(K):
                    take = cand[k] >= 0
                    t = cand[k] if take else 0
                    est[k] = _row_schedule(
                        cost, hop, alloc, unclaimed, b, ag, t, take, mine[k], ready, reach, left
                    )
                first = est[0]
                own0 = mine[0]
            else:
                # The bottleneck: the latest other open task if the others take them.
                for j in range(m):
                    lo = np.inf
                    for i in range(n):
                        lo = _min_nan(lo, np.inf if i == ag else arrive[i, j])
                    best[j] = lo if np.isfinite(lo) else 1e9 * span
                for k in range(K):
                    take = cand[k] >= 0
                    bott = 0.0
                    for j in range(m):
                        v = best[j] if unclaimed[j] and not (take and j == cand[k]) else 0.0
                        bott = _max_nan(bott, v) if j > 0 else v
                    own = mine[k] if take else 0.0
                    est[k] = _max_nan(own, bott)
                    if k == 0:
                        first = bott
                        own0 = own
            for k in range(K):
                if k == 0:
                    span_lvl = _digitize(first / _floor9(own0), b_first_edges)
                else:
                    span_lvl = _digitize(est[k] / _floor9(est[0]), b_ratio_edges)
                code[k] = (code[k] - 2) * b_levels + 2 + span_lvl
        n_open = 0
        for j in range(m):
            n_open += unclaimed[j]
        n_open = min(n_open, open_cap) - 1
        free = 0
        for i in range(n):
            free += alloc[b, i] == 0 and not decided[b, i]
        others = min(free - 1, others_cap - 1)
        s = 0
        for k in range(K):
            c = 1 if cand[k] == -1 else (0 if cand[k] == -2 else code[k])
            s += c * slot_place[k]
        s_out[b] = s * (open_cap * others_cap) + max(n_open, 0) * others_cap + max(others, 0)
    return s_out, c_out


@_Kernel  # compiled with cache=True, nogil=True by _compile_all
def agent_decider(alloc, decided, done):
    """``AgentView.decider``: the lowest-index free agent that has not decided yet, where
    an open task is left that nobody is allocated to; -1 where none (B,)."""
    B, n = alloc.shape
    m = done.shape[1]
    out = np.full(B, -1, np.int64)
    unclaimed = np.empty(m, np.bool_)
    for b in range(B):
        who = -1
        for i in range(n):
            if alloc[b, i] == 0 and not decided[b, i]:
                who = i
                break
        if who < 0:
            continue
        _row_unclaimed(alloc, done, b, unclaimed)
        if unclaimed.any():
            out[b] = who
    return out


def warm_update() -> None:
    """Load (or compile) the learner's update kernels alone, ``smdp_targets`` and
    ``smdp_groups``, as ``warm`` does for every kernel: a learner needs no simulator
    kernel to learn."""
    i64, one = np.zeros(1, np.int64), np.ones(1)
    fw, iw = np.zeros((1, 5)), np.zeros((1, 3), np.int64)
    flag = np.ones(1, np.bool_)
    smdp_targets(np.zeros((1, 1)), i64, i64, i64, one, i64, one, flag, 0.1, 0.0, 1, fw, i64)
    smdp_groups(i64, 1, fw, iw)


def warm() -> None:
    """Load (or, the first time on a machine, compile) every kernel for the array types the
    problems pass, on one-row inputs: a process that must not pay that inside a timed
    section (the estimate's probe, a test suite) calls this first. About 1 s of CPU
    with numba's cache, 20-26 s without (2026-12-24, docs/benchmarks/numba.md)."""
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
    hash_find(np.full(16, -1, np.int64), np.zeros(1, np.int64), 4, 1)
    hash_place(np.full(16, -1, np.int64), np.zeros(16), np.zeros(1, np.int64), np.ones(1), 4, 1)
    empty16 = np.full(16, -1, np.int64)
    hash_rows(empty16, np.zeros(16), np.zeros(1, np.int64), 1, 4, 0.0, np.ones((1, 1)))
    z, i8 = np.zeros(1, np.int64), np.zeros(1, np.int8)
    pi3_rows(dist, z, one, z, z, 1, 0.2, 0.8, 0.5, z.copy(), z.copy(), i8)
    warm_update()
    counter = np.zeros(1, np.int64)
    option_steps(
        pos.copy(), dist.copy(), task.copy(), done.copy(), alloc, dist.copy(), one.copy(),
        one.copy(),
        np.zeros((1, 2)), flag, one, False, np.zeros(1, np.uint64), counter, counter,
        np.random.default_rng(0), task.copy(), alloc.copy(), alloc.copy(), dist.copy(),
        np.ones(1), np.ones(1), np.array([1.0, 1.0, 1.0, 0.0, 1.0, 0.0]), np.zeros(9),
        np.ones(6),
    )  # fmt: skip
    pair_distance(pos, task, False)
    # The agent-centric view, as AgentView passes its arrays (one agent, one task).
    cost, agent, edges = np.ones((1, 1, 1)), np.zeros(1, np.int64), np.ones(1)
    agent_decider(alloc, done, done)
    agent_candidates(cost, alloc, alloc, done, agent, 3)
    cand = np.zeros((1, 3), np.int64)
    schedule_rows(cost, cost, alloc, done, agent, cand, np.ones((1, 3)))
    place = np.ones(3, np.int64)
    for mode in (0, 1, 2):
        agent_views(
            cost, cost, alloc, alloc, done, done, agent, 3, 1.0, edges, edges, edges, edges,
            True, mode, edges, edges, 4, 3, place,
        )  # fmt: skip
