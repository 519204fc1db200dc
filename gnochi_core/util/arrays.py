"""Array helpers: shape/finiteness checks and bit-exact (N, 3) row operations."""

from __future__ import annotations

import numpy as np


def check_array(name: str, x, shape: tuple, *, finite: bool = True) -> np.ndarray:
    """Return `x` as a float array after checking its trailing shape and finiteness.

    `shape` gives trailing dims; None matches any size. Raises ValueError naming `name`.
    """
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: not a numeric array ({e})") from None
    if a.ndim < len(shape) or any(
        s is not None and s != d for s, d in zip(shape, a.shape[a.ndim - len(shape) :], strict=True)
    ):
        want = "(..., " + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {a.shape}")
    if finite and not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or inf")
    return a


# ------------------------------------------------------------------ (N, 3) row helpers
# numpy 1.26 reduces a short axis of an (N, 3) array 10-50x slower than it combines three
# columns (measured: (26692, 3).min(1) 0.93 ms, the column form 0.03 ms), and runs
# ``x[idx] = rows`` or ``np.cross`` one short row at a time, 3-6x slower than the same
# arithmetic down the columns; the exact checks and the resolver do these on every call.
# These helpers work a column at a time and give the same bits as the calls they replace
# (numpy sums three numbers in order, ``(x0 + x1) + x2``; `np.cross` is ``a1 b2 - a2 b1, ...``).
def rows_min(a: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N,) the smallest of each row (``a.min(1)``)."""
    return np.minimum(np.minimum(a[:, 0], a[:, 1]), a[:, 2])


def rows_max(a: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N,) the largest of each row (``a.max(1)``)."""
    return np.maximum(np.maximum(a[:, 0], a[:, 1]), a[:, 2])


def cols_min(a: np.ndarray) -> np.ndarray:
    """(N, K) -> (K,) the smallest of each column (``a.min(0)``)."""
    return np.array([a[:, k].min() for k in range(a.shape[1])])


def cols_max(a: np.ndarray) -> np.ndarray:
    """(N, K) -> (K,) the largest of each column (``a.max(0)``)."""
    return np.array([a[:, k].max() for k in range(a.shape[1])])


def in_box(p: np.ndarray, lo, hi) -> np.ndarray:
    """(N, 3) -> (N,) bool: the points inside the closed box [lo, hi]."""
    return (
        (p[:, 0] >= lo[0])
        & (p[:, 0] <= hi[0])
        & (p[:, 1] >= lo[1])
        & (p[:, 1] <= hi[1])
        & (p[:, 2] >= lo[2])
        & (p[:, 2] <= hi[2])
    )


def row_norms(a: np.ndarray) -> np.ndarray:
    """(..., 3) -> (...) Euclidean norms (``np.linalg.norm(a, axis=-1)``, the same sums)."""
    x, y, z = a[..., 0], a[..., 1], a[..., 2]
    return np.sqrt(x * x + y * y + z * z)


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
