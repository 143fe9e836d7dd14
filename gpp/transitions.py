"""Batches of transitions: the unit of experience that actors produce and learners consume.

A batch is a struct of arrays (one row per decision), never a list of Python objects, so
that it can be shipped as packed numpy buffers and applied with vectorised updates.
Rows of the same episode appear in the order they happened (``step`` increases), which is
what eligibility traces and SARSA's next-action bootstrap need.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np

# name -> dtype; the order is the wire order.
SCHEMA: dict[str, np.dtype] = {
    "episode": np.dtype(np.int64),  # episode id, unique within one actor
    "step": np.dtype(np.int32),  # decision index within the episode, from 0
    "s": np.dtype(np.int64),  # abstract state before the decision
    "a": np.dtype(np.int32),  # action (MDP view) or option (SMDP view)
    "r": np.dtype(np.float64),  # intrinsic reward, discounted inside the option
    # Duration in units of the primitive step dt, real-valued: a continuous-time option
    # ends at its event, between steps (1 for MDP actions, whole numbers when stepped).
    "k": np.dtype(np.float64),
    "s2": np.dtype(np.int64),  # abstract state after the decision
    "terminated": np.dtype(np.bool_),  # goal reached: do not bootstrap from s2
    "truncated": np.dtype(np.bool_),  # timeout: bootstrap, but the episode ends here
    "greedy": np.dtype(np.bool_),  # a was greedy w.r.t. the Q the actor acted on
}


@dataclass
class Transitions:
    """Struct-of-arrays batch; every field has the dtype given by ``SCHEMA``."""

    episode: np.ndarray
    step: np.ndarray
    s: np.ndarray
    a: np.ndarray
    r: np.ndarray
    k: np.ndarray
    s2: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    greedy: np.ndarray

    def __post_init__(self) -> None:
        n = None
        for f in fields(self):
            arr = np.ascontiguousarray(getattr(self, f.name), dtype=SCHEMA[f.name])
            if arr.ndim != 1:
                raise ValueError(f"transition field '{f.name}' must be one-dimensional")
            if n is None:
                n = len(arr)
            elif len(arr) != n:
                raise ValueError(f"transition field '{f.name}' has {len(arr)} rows, expected {n}")
            setattr(self, f.name, arr)

    def __len__(self) -> int:
        return len(self.s)

    @property
    def ended(self) -> np.ndarray:
        return self.terminated | self.truncated

    def as_dict(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in SCHEMA}

    @classmethod
    def from_dict(cls, arrays: Mapping[str, np.ndarray]) -> Transitions:
        missing = [name for name in SCHEMA if name not in arrays]
        if missing:
            raise ValueError(f"transition batch lacks field '{missing[0]}'")
        return cls(**{name: arrays[name] for name in SCHEMA})

    @classmethod
    def empty(cls) -> Transitions:
        return cls(**{name: np.empty(0, dtype) for name, dtype in SCHEMA.items()})

    @classmethod
    def concat(cls, parts: list[Transitions]) -> Transitions:
        if not parts:
            return cls.empty()
        return cls(**{n: np.concatenate([getattr(p, n) for p in parts]) for n in SCHEMA})

    def take(self, index: np.ndarray) -> Transitions:
        return Transitions(**{n: getattr(self, n)[index] for n in SCHEMA})
