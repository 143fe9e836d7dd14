"""Reductions over a short axis (agents, tasks, actions) of batch arrays.

numpy reduces a short inner axis of a (B, n, m) array one tiny row at a time: at B = 1024,
``x.any(axis=1)`` over n = 2 took 67 us and ``np.logical_or(x[:, 0], x[:, 1])`` 15 us;
``x.min(axis=(1, 2))`` over 6 entries 41 us against 7 us for a chain of ``np.minimum``.
``fold`` is that chain, for min, max, and, or (exact, so the values are the reduction's;
not for sums, which numpy groups differently).
"""

from __future__ import annotations

import math

import numpy as np


def fold(ufunc: np.ufunc, a: np.ndarray, axis: int | tuple[int, ...]) -> np.ndarray:
    """``ufunc.reduce(a, axis)`` as a chain of elementwise calls over the axis' entries.

    ``axis`` may be a tuple of adjacent axes (they are folded as one, in row-major order).
    """
    a = np.asarray(a)
    if isinstance(axis, tuple):
        lo, hi = min(axis), max(axis)
        if sorted(axis) != list(range(lo, hi + 1)):
            raise ValueError(f"fold over non-adjacent axes {axis}")
        size = math.prod(a.shape[lo : hi + 1])  # not -1: a batch may have no rows
        a = a.reshape(a.shape[:lo] + (size,) + a.shape[hi + 1 :])
        axis = lo
    n = a.shape[axis]
    if n < 2:
        return ufunc.reduce(a, axis=axis)  # the empty case raises as the reduction does
    pre = (slice(None),) * axis  # plain indexing: np.moveaxis costs a call per fold
    out = ufunc(a[pre + (0,)], a[pre + (1,)])
    for i in range(2, n):
        ufunc(out, a[pre + (i,)], out=out)
    return out
