"""Rotation conversions on numpy arrays (the runtime twin of `rotations_torch`).

Conventions (shared by every module, see docs/contracts.md, "Rotations"):

- axis-angle: (..., 3) radians; direction = axis, norm = angle.
- rotation matrix: (..., 3, 3), acting on column vectors (``x' = R @ x``).
- quaternion: (..., 4), XYZW order (roma's), unit, canonical ``w >= 0``.
- 6D (Zhou et al. 2019): the first two columns of the matrix, a (..., 3, 2) block; flattened
  C-order to (..., 6) = ``[r00, r01, r10, r11, r20, r21]`` where a network wants a vector.

Every function accepts any leading batch shape and keeps float32 / float64 (integers become
float64). Small-angle branches use Taylor series so that nothing divides by zero at 0.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "axis_angle_to_quat",
    "quat_to_axis_angle",
    "quat_to_matrix",
    "matrix_to_quat",
    "matrix_to_rot6d",
    "rot6d_to_matrix",
    "rotation_between_vectors",
    "rot6d_flatten",
]

# Below these squared magnitudes a Taylor series replaces the closed form (its truncation
# error is then < 1e-16).
_SMALL_ANGLE_SQ = 1e-4
_SMALL_SIN_SQ = 1e-6


def _float(x, name: str, trailing: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(x)
    if not np.issubdtype(a.dtype, np.floating):
        a = a.astype(np.float64)
    n = len(trailing)
    if a.ndim < n or a.shape[a.ndim - n :] != trailing:
        want = "(..., " + ", ".join(map(str, trailing)) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {a.shape}")
    return a


def _eye_like(a: np.ndarray) -> np.ndarray:
    return np.eye(3, dtype=a.dtype)


def axis_angle_to_matrix(axis_angle) -> np.ndarray:
    """Rodrigues' formula.

    axis_angle: (..., 3) radians. Returns (..., 3, 3) rotation matrices.
    """
    v = _float(axis_angle, "axis_angle", (3,))
    t2 = np.sum(v * v, axis=-1)
    small = t2 < _SMALL_ANGLE_SQ
    t = np.sqrt(np.where(small, 1.0, t2))
    # R = cos(t) I + sinc(t) [v]x + (1 - cos t)/t^2 v v^T
    a = np.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, 0.5 * (np.sin(0.5 * t) / (0.5 * t)) ** 2)
    c = np.where(small, 1.0 - t2 / 2.0 + t2 * t2 / 24.0, np.cos(t))
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = np.zeros_like(x)
    skew = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(v.shape + (3,))
    out = (
        b[..., None, None] * (v[..., :, None] * v[..., None, :])
        + a[..., None, None] * skew
        + c[..., None, None] * _eye_like(v)
    )
    return out.astype(v.dtype, copy=False)


def axis_angle_to_quat(axis_angle) -> np.ndarray:
    """axis_angle: (..., 3) radians. Returns (..., 4) unit quaternions, XYZW, w >= 0."""
    v = _float(axis_angle, "axis_angle", (3,))
    t2 = np.sum(v * v, axis=-1)
    small = t2 < _SMALL_ANGLE_SQ
    t = np.sqrt(np.where(small, 1.0, t2))
    half_sinc = np.where(small, 0.5 - t2 / 48.0 + t2 * t2 / 3840.0, np.sin(0.5 * t) / t)
    w = np.where(small, 1.0 - t2 / 8.0 + t2 * t2 / 384.0, np.cos(0.5 * t))
    q = np.concatenate([v * half_sinc[..., None], w[..., None]], axis=-1)
    return _canonical(q).astype(v.dtype, copy=False)


def _canonical(q: np.ndarray) -> np.ndarray:
    return np.where(q[..., 3:4] < 0, -q, q)


def quat_to_axis_angle(quat) -> np.ndarray:
    """quat: (..., 4) XYZW, normalized here. Returns (..., 3) radians, angle in [0, pi]."""
    q = _float(quat, "quat", (4,))
    q = _canonical(q / np.linalg.norm(q, axis=-1, keepdims=True))
    xyz, w = q[..., :3], q[..., 3]
    s2 = np.sum(xyz * xyz, axis=-1)
    small = s2 < _SMALL_SIN_SQ  # then w ~ 1
    s = np.sqrt(np.where(small, 1.0, s2))
    ws = np.where(small, w, 1.0)
    # angle / sin(angle/2) = 2 atan2(s, w) / s ~ 2/w (1 - s^2 / (3 w^2)) for small s
    f = np.where(small, 2.0 / ws * (1.0 - s2 / (3.0 * ws * ws)), 2.0 * np.arctan2(s, w) / s)
    return (xyz * f[..., None]).astype(q.dtype, copy=False)


def quat_to_matrix(quat) -> np.ndarray:
    """quat: (..., 4) XYZW, normalized here. Returns (..., 3, 3)."""
    q = _float(quat, "quat", (4,))
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - z * w),
            2 * (x * z + y * w),
            2 * (x * y + z * w),
            1 - 2 * (x * x + z * z),
            2 * (y * z - x * w),
            2 * (x * z - y * w),
            2 * (y * z + x * w),
            1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return out.reshape(q.shape[:-1] + (3, 3)).astype(q.dtype, copy=False)


def matrix_to_quat(matrix) -> np.ndarray:
    """Shepperd's method: robust for every angle, including pi.

    matrix: (..., 3, 3) rotation. Returns (..., 4) unit quaternions, XYZW, w >= 0.
    """
    m = _float(matrix, "matrix", (3, 3))
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # 4x^2, 4y^2, 4z^2, 4w^2 (XYZW order)
    d = np.stack(
        [1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22, 1 + m00 + m11 + m22],
        axis=-1,
    )
    s = np.sqrt(np.maximum(d, 0.0))  # 2|q_k|
    # Row k: 4 q_k * q, computed from the entries that are well conditioned when |q_k| is largest.
    rows = np.stack(
        [
            np.stack([d[..., 0], m01 + m10, m02 + m20, m21 - m12], axis=-1),
            np.stack([m01 + m10, d[..., 1], m12 + m21, m02 - m20], axis=-1),
            np.stack([m02 + m20, m12 + m21, d[..., 2], m10 - m01], axis=-1),
            np.stack([m21 - m12, m02 - m20, m10 - m01, d[..., 3]], axis=-1),
        ],
        axis=-2,
    )
    cand = rows / (2.0 * np.maximum(s, 0.1))[..., None]
    k = np.argmax(d, axis=-1)[..., None, None]
    q = np.take_along_axis(cand, k, axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return _canonical(q).astype(m.dtype, copy=False)


def matrix_to_axis_angle(matrix) -> np.ndarray:
    """matrix: (..., 3, 3) rotation. Returns (..., 3) radians, angle in [0, pi].

    Goes through `matrix_to_quat`, so it is accurate near 0 and near pi alike.
    """
    return quat_to_axis_angle(matrix_to_quat(matrix))


def matrix_to_rot6d(matrix) -> np.ndarray:
    """matrix: (..., 3, 3). Returns (..., 3, 2): its first two columns."""
    m = _float(matrix, "matrix", (3, 3))
    return m[..., :, :2].copy()


def rot6d_flatten(rot6d) -> np.ndarray:
    """(..., 3, 2) -> (..., 6), C order: [r00, r01, r10, r11, r20, r21]."""
    x = _float(rot6d, "rot6d", (3, 2))
    return x.reshape(x.shape[:-2] + (6,))


def rot6d_to_matrix(rot6d) -> np.ndarray:
    """Gram-Schmidt (Zhou et al. 2019).

    rot6d: (..., 3, 2) block, or (..., 6) flattened C-order from one. Returns (..., 3, 3): the
    first column is the normalized first 6D column, the second is the second 6D column made
    orthogonal to it, the third their cross product.
    """
    x = np.asarray(rot6d)
    if x.ndim >= 1 and x.shape[-1] == 6:
        x = x.reshape(x.shape[:-1] + (3, 2))
    x = _float(x, "rot6d (or (..., 6))", (3, 2))
    eps = np.finfo(x.dtype).tiny
    a1, a2 = x[..., 0], x[..., 1]
    b1 = a1 / np.maximum(np.linalg.norm(a1, axis=-1, keepdims=True), eps)
    a2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = a2 / np.maximum(np.linalg.norm(a2, axis=-1, keepdims=True), eps)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def _perpendicular(a: np.ndarray) -> np.ndarray:
    """A unit vector orthogonal to each unit vector a (..., 3)."""
    e = np.zeros_like(a)
    np.put_along_axis(e, np.argmin(np.abs(a), axis=-1)[..., None], 1.0, axis=-1)
    u = np.cross(a, e)
    return u / np.linalg.norm(u, axis=-1, keepdims=True)


def rotation_between_vectors(a, b) -> np.ndarray:
    """The minimal rotation taking direction a to direction b.

    a, b: (..., 3), broadcast against each other; they need not be unit. Returns (..., 3, 3) with
    ``R @ a_hat = b_hat``. Built as two half-turns, about a then about h = (a + b)/|a + b|,
    which composes to the rotation by angle(a, b) about a x b. It stays accurate for parallel
    vectors (identity) and antiparallel ones (a half-turn about an axis orthogonal to a).
    """
    a = _float(a, "a", (3,))
    b = _float(b, "b", (3,))
    dt = np.result_type(a, b)
    a, b = np.broadcast_arrays(a.astype(dt), b.astype(dt))
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    h = a + b
    hn = np.linalg.norm(h, axis=-1, keepdims=True)
    degenerate = hn <= np.finfo(dt).eps
    h = np.where(degenerate, _perpendicular(a), h / np.where(degenerate, 1.0, hn))
    eye = np.eye(3, dtype=dt)
    half_h = 2.0 * h[..., :, None] * h[..., None, :] - eye
    half_a = 2.0 * a[..., :, None] * a[..., None, :] - eye
    return half_h @ half_a
