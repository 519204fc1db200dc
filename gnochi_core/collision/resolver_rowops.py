"""Short-row array operations for the resolver's hot loops (pure numpy), bit for bit.

numpy 1.26 runs ``x.sum(1)``, ``x[idx] = rows`` or ``np.cross`` on (n, 3) arrays one short
row at a time, 3-6x slower than the same arithmetic down the columns. These helpers work a
column at a time and give the same bits as the calls they replace (numpy sums three numbers
in order, ``(x0 + x1) + x2``; `np.cross` is ``a1 b2 - a2 b1, ...``); the tests check it.
See also `gnochi_core.util` (``rows_min``, ``cols_min``, ``in_box``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["sum3", "put_rows", "cross3"]


def sum3(x: np.ndarray) -> np.ndarray:
    """``x.sum(1)`` of x (n, 3), bit for bit: ``(x0 + x1) + x2``."""
    out = x[:, 0] + x[:, 1]
    out += x[:, 2]
    return out


def put_rows(x: np.ndarray, idx: np.ndarray, rows: np.ndarray) -> None:
    """``x[idx] = rows`` for x (V, k) and rows (n, k), column by column (a fancy-indexed row
    assignment of short rows is 3x slower)."""
    for k in range(x.shape[1]):
        x[idx, k] = rows[:, k]


def cross3(a: np.ndarray, b: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``np.cross(a, b)`` of (..., 3) vectors (broadcast), bit for bit: numpy's own formula
    ``a1 b2 - a2 b1, ...`` without its axis juggling (3x faster on the resolver's (n, 24, 3)
    lever arms). out: an optional (..., 3) array to write into."""
    a, b = np.broadcast_arrays(a, b)
    if out is None:
        out = np.empty(a.shape, dtype=np.result_type(a, b))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    for k, (x, y, u, v) in enumerate(((a1, b2, a2, b1), (a2, b0, a0, b2), (a0, b1, a1, b0))):
        np.multiply(x, y, out=out[..., k])
        out[..., k] -= u * v
    return out
