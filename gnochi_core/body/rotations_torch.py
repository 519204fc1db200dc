"""Rotation conversions on torch tensors: the differentiable twin of `rotations`.

Same names, shapes and conventions as `gnochi_core.body.rotations` (axis-angle radians,
matrices act on column vectors, quaternions XYZW with w >= 0, 6D = first two matrix columns
as a (..., 3, 2) block or (..., 6) flattened C-order). Any leading batch shape; dtype and
device are kept. Small-angle branches are Taylor series selected with `torch.where`, and the
branch not taken is fed a safe value, so gradients are finite at zero angle.
"""

from __future__ import annotations

import torch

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

_SMALL_ANGLE_SQ = 1e-4
_SMALL_SIN_SQ = 1e-6


def _check(x: torch.Tensor, name: str, trailing: tuple[int, ...]) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        x = torch.as_tensor(x)
    if not x.is_floating_point():
        x = x.to(torch.get_default_dtype())
    n = len(trailing)
    if x.ndim < n or tuple(x.shape[x.ndim - n :]) != trailing:
        want = "(..., " + ", ".join(map(str, trailing)) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {tuple(x.shape)}")
    return x


def _safe_sqrt(x2: torch.Tensor, small: torch.Tensor) -> torch.Tensor:
    return torch.sqrt(torch.where(small, torch.ones_like(x2), x2))


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """axis_angle: (..., 3) radians. Returns (..., 3, 3); finite gradients at 0."""
    v = _check(axis_angle, "axis_angle", (3,))
    t2 = (v * v).sum(-1)
    small = t2 < _SMALL_ANGLE_SQ
    t = _safe_sqrt(t2, small)
    a = torch.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, torch.sin(t) / t)
    b = torch.where(
        small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, 0.5 * (torch.sin(0.5 * t) / (0.5 * t)) ** 2
    )
    c = torch.where(small, 1.0 - t2 / 2.0 + t2 * t2 / 24.0, torch.cos(t))
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    skew = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(v.shape + (3,))
    eye = torch.eye(3, dtype=v.dtype, device=v.device)
    return (
        b[..., None, None] * (v[..., :, None] * v[..., None, :])
        + a[..., None, None] * skew
        + c[..., None, None] * eye
    )


def _canonical(q: torch.Tensor) -> torch.Tensor:
    return torch.where(q[..., 3:4] < 0, -q, q)


def axis_angle_to_quat(axis_angle: torch.Tensor) -> torch.Tensor:
    """axis_angle: (..., 3) radians. Returns (..., 4) unit quaternions, XYZW, w >= 0."""
    v = _check(axis_angle, "axis_angle", (3,))
    t2 = (v * v).sum(-1)
    small = t2 < _SMALL_ANGLE_SQ
    t = _safe_sqrt(t2, small)
    half_sinc = torch.where(small, 0.5 - t2 / 48.0 + t2 * t2 / 3840.0, torch.sin(0.5 * t) / t)
    w = torch.where(small, 1.0 - t2 / 8.0 + t2 * t2 / 384.0, torch.cos(0.5 * t))
    return _canonical(torch.cat([v * half_sinc[..., None], w[..., None]], -1))


def quat_to_axis_angle(quat: torch.Tensor) -> torch.Tensor:
    """quat: (..., 4) XYZW, normalized here. Returns (..., 3) radians, angle in [0, pi]."""
    q = _check(quat, "quat", (4,))
    q = _canonical(q / torch.linalg.vector_norm(q, dim=-1, keepdim=True))
    xyz, w = q[..., :3], q[..., 3]
    s2 = (xyz * xyz).sum(-1)
    small = s2 < _SMALL_SIN_SQ
    s = _safe_sqrt(s2, small)
    ws = torch.where(small, w, torch.ones_like(w))
    f = torch.where(small, 2.0 / ws * (1.0 - s2 / (3.0 * ws * ws)), 2.0 * torch.atan2(s, w) / s)
    return xyz * f[..., None]


def quat_to_matrix(quat: torch.Tensor) -> torch.Tensor:
    """quat: (..., 4) XYZW, normalized here. Returns (..., 3, 3)."""
    q = _check(quat, "quat", (4,))
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    x, y, z, w = q.unbind(-1)
    out = torch.stack(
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
        -1,
    )
    return out.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(matrix: torch.Tensor) -> torch.Tensor:
    """Shepperd's method. matrix: (..., 3, 3). Returns (..., 4) XYZW, w >= 0."""
    m = _check(matrix, "matrix", (3, 3))
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    d = torch.stack(
        [1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22, 1 + m00 + m11 + m22], -1
    )
    # sqrt with a zero gradient where d <= 0 (those rows are never the one selected)
    pos = d > 0.01
    s = torch.where(pos, torch.sqrt(torch.where(pos, d, torch.ones_like(d))), torch.zeros_like(d))
    rows = torch.stack(
        [
            torch.stack([d[..., 0], m01 + m10, m02 + m20, m21 - m12], -1),
            torch.stack([m01 + m10, d[..., 1], m12 + m21, m02 - m20], -1),
            torch.stack([m02 + m20, m12 + m21, d[..., 2], m10 - m01], -1),
            torch.stack([m21 - m12, m02 - m20, m10 - m01, d[..., 3]], -1),
        ],
        -2,
    )
    cand = rows / (2.0 * s.clamp(min=0.1))[..., None]
    k = d.argmax(-1)[..., None, None].expand(d.shape[:-1] + (1, 4))
    q = torch.gather(cand, -2, k)[..., 0, :]
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return _canonical(q)


def matrix_to_axis_angle(matrix: torch.Tensor) -> torch.Tensor:
    """matrix: (..., 3, 3). Returns (..., 3) radians, angle in [0, pi] (via quaternions)."""
    return quat_to_axis_angle(matrix_to_quat(matrix))


def matrix_to_rot6d(matrix: torch.Tensor) -> torch.Tensor:
    """matrix: (..., 3, 3). Returns (..., 3, 2): its first two columns."""
    return _check(matrix, "matrix", (3, 3))[..., :, :2]


def rot6d_flatten(rot6d: torch.Tensor) -> torch.Tensor:
    """(..., 3, 2) -> (..., 6), C order: [r00, r01, r10, r11, r20, r21]."""
    x = _check(rot6d, "rot6d", (3, 2))
    return x.reshape(x.shape[:-2] + (6,))


def rot6d_to_matrix(rot6d: torch.Tensor) -> torch.Tensor:
    """Gram-Schmidt. rot6d: (..., 3, 2) or (..., 6) flattened C-order. Returns (..., 3, 3)."""
    x = rot6d if isinstance(rot6d, torch.Tensor) else torch.as_tensor(rot6d)
    if x.ndim >= 1 and x.shape[-1] == 6:
        x = x.reshape(x.shape[:-1] + (3, 2))
    x = _check(x, "rot6d (or (..., 6))", (3, 2))
    eps = torch.finfo(x.dtype).eps
    a1, a2 = x[..., 0], x[..., 1]
    b1 = a1 / torch.linalg.vector_norm(a1, dim=-1, keepdim=True).clamp(min=eps)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / torch.linalg.vector_norm(a2, dim=-1, keepdim=True).clamp(min=eps)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], -1)


def _perpendicular(a: torch.Tensor) -> torch.Tensor:
    e = torch.zeros_like(a).scatter_(-1, a.abs().argmin(-1, keepdim=True), 1.0)
    u = torch.linalg.cross(a, e, dim=-1)
    return u / torch.linalg.vector_norm(u, dim=-1, keepdim=True)


def rotation_between_vectors(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Minimal rotation taking direction a to direction b (see `rotations.rotation_between_vectors`).

    a, b: (..., 3), broadcast; need not be unit. Returns (..., 3, 3) with R @ a_hat = b_hat.
    """
    a = _check(a, "a", (3,))
    b = _check(b, "b", (3,))
    dt = torch.promote_types(a.dtype, b.dtype)
    a, b = torch.broadcast_tensors(a.to(dt), b.to(dt))
    a = a / torch.linalg.vector_norm(a, dim=-1, keepdim=True)
    b = b / torch.linalg.vector_norm(b, dim=-1, keepdim=True)
    h = a + b
    hn = torch.linalg.vector_norm(h, dim=-1, keepdim=True)
    degenerate = hn <= torch.finfo(dt).eps
    h = torch.where(
        degenerate, _perpendicular(a), h / torch.where(degenerate, torch.ones_like(hn), hn)
    )
    eye = torch.eye(3, dtype=dt, device=a.device)
    half_h = 2.0 * h[..., :, None] * h[..., None, :] - eye
    half_a = 2.0 * a[..., :, None] * a[..., None, :] - eye
    return half_h @ half_a
