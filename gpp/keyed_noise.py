"""Noise keyed by episode row and time: common random numbers that survive batching.

A lookahead compares the actions of one state by simulating each to the end. With a
shared ``np.random.Generator`` the simulator draws for its whole (shrinking) batch at
every primitive step, so two actions' futures use the same numbers only while their
batches shrink alike; after that they are independent and the comparison carries the
full noise of both (docs/results/scaling.md measured a 0-10% narrower spread).

Here a row's draws are a hash of (its key, the integer step its time falls in, how many
steps it already took in that integer step, which draw of the step, which element):
rows that share a key see the same wind gust, the same action failure and the same
task wander at the same time, wherever they sit in a batch and whatever the other rows
do. The simulator uses it for a batch that carries a ``noise_key`` column
(``fleet.FleetProblem._primitive``); the real environment never does.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the problems package imports this module
    from gpp.problems.base import Batch

KEY = "noise_key"
_LAST, _SUB = "noise_step", "noise_sub"
_M1, _M2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)
_GOLD = np.uint64(0x9E3779B97F4A7C15)


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser: a bijection on uint64 that spreads every input bit."""
    with np.errstate(over="ignore"):  # wrapping is the point
        x = (x ^ (x >> np.uint64(30))) * _M1
        x = (x ^ (x >> np.uint64(27))) * _M2
        return x ^ (x >> np.uint64(31))


def set_keys(state: Batch, keys: np.ndarray) -> None:
    """Key every row of ``state`` (B,) uint64: rows with equal keys draw alike."""
    state[KEY] = np.asarray(keys, np.uint64).copy()
    state[_LAST] = np.full(len(state), -1, np.int64)
    state[_SUB] = np.zeros(len(state), np.int64)


def without_keys(state: Batch) -> Batch:
    """``state`` with its keys removed (in place): its draws come from a generator again.
    A lookahead that simulates a keyed episode without common numbers of its own must
    not replay the episode's own future noise (a policy test that keys its episodes so
    that every policy meets the same failures, scripts/taxi_compare.py --common-noise)."""
    for name in (KEY, _LAST, _SUB):
        state.arrays.pop(name, None)
    return state


def row_keys(seed: int, *parts: int, rows: int) -> np.ndarray:
    """Keys (rows,) uint64 from a seed and any integers (a decision count, a future)."""
    with np.errstate(over="ignore"):
        h = _mix(np.uint64(seed & 0xFFFFFFFFFFFFFFFF) ^ _GOLD)
        for p in parts:
            h = _mix(h ^ (np.uint64(p & 0xFFFFFFFFFFFFFFFF) * _GOLD))
        return _mix(h ^ np.arange(rows, dtype=np.uint64) * _GOLD)


class KeyedNoise:
    """Generator-like draws for one primitive step of a keyed batch (random,
    standard_normal: the two the simulator uses)."""

    def __init__(self, state: Batch, live: np.ndarray | None = None):
        step = np.floor(state["t"] + 1e-9).astype(np.int64)
        same = step == state[_LAST]
        # A step cut at an event and the rest of it are two draws of the same integer step.
        # Rows that do not move this step (their option ended, the batch has not shrunk
        # yet) keep their counters: alone in a batch they would not have been stepped.
        live = np.ones(len(step), bool) if live is None else live
        state[_SUB] = np.where(live, np.where(same, state[_SUB] + 1, 0), state[_SUB])
        state[_LAST] = np.where(live, step, state[_LAST])
        with np.errstate(over="ignore"):
            sub = state[_SUB].astype(np.uint64) * _M2
            base = state[KEY] ^ (step.astype(np.uint64) * _M1) ^ sub
        self._base = _mix(base)
        self._calls = 0

    def _bits(self, shape: tuple) -> np.ndarray:
        B = shape[0]
        if B != len(self._base):
            raise ValueError(f"keyed noise for {len(self._base)} rows asked for {B}")
        self._calls += 1
        per_row = int(np.prod(shape[1:], dtype=np.int64))
        col = np.arange(per_row, dtype=np.uint64) + np.uint64(self._calls << 32)
        with np.errstate(over="ignore"):
            x = _mix(self._base[:, None] ^ (col[None, :] * _GOLD))
        return x.reshape(shape)

    def random(self, shape) -> np.ndarray:
        shape = (shape,) if np.isscalar(shape) else tuple(shape)
        return (self._bits(shape) >> np.uint64(11)).astype(np.float64) * 2.0**-53

    def standard_normal(self, shape) -> np.ndarray:
        shape = (shape,) if np.isscalar(shape) else tuple(shape)
        u1 = 1.0 - self.random(shape)  # (0, 1]: the log is finite
        u2 = self.random(shape)
        return np.sqrt(-2.0 * np.log(u1)) * np.cos(2 * np.pi * u2)


def counters(state: Batch) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(key, last integer step, draws in it) of a keyed batch, for a compiled simulator
    that draws the same numbers (gpp.kernels.option_steps) and advances the counters in
    place; None when it has no keys."""
    if KEY not in state.arrays:
        return None
    return state[KEY], state[_LAST], state[_SUB]


def noise_for(state: Batch, rng, live: np.ndarray | None = None):
    """The draws for this step of ``state`` (rows ``live`` move): keyed when it carries
    keys, else ``rng``."""
    return KeyedNoise(state, live) if KEY in state.arrays else rng
