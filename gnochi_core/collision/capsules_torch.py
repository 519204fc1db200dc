"""Differentiable twin of `capsules`: posing and the capsule distance matrix on torch tensors.

D (..., Na, Nb) = segment-to-segment distance minus both radii (negative = overlap), the same
numbers as `capsules.capsule_distance_matrix` (tests check 1e-9 in float64).

Gradients: the closest-point parameters s, t are found without gradient (the same clamped
closed form as the numpy path), then the distance is evaluated explicitly,
``|p1 + s d1 - p2 - t d2|``. By the envelope theorem that is the exact gradient of the
minimum distance wherever the closest pair is unique, and a valid subgradient where it is
not (overlapping parallel segments). Touching segments (distance 0) get a zero gradient
from `torch.linalg.vector_norm`, not NaN.
"""

from __future__ import annotations

import torch

__all__ = ["pose_capsules", "capsule_distance_matrix"]

_EPS = 1e-12


def pose_capsules(capsules: torch.Tensor, G: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """World segments (..., 24, 2, 3) and radii (24,) from capsules (24, 7) and FK G (..., 24, 4, 4)."""
    if capsules.shape != (24, 7):
        raise ValueError(f"capsules must be (24, 7), got {tuple(capsules.shape)}")
    if G.shape[-3:] != (24, 4, 4):
        raise ValueError(f"G must be (..., 24, 4, 4), got {tuple(G.shape)}")
    caps = capsules.to(G.dtype)
    ends = caps[:, :6].reshape(24, 2, 3)
    R, t = G[..., :3, :3], G[..., :3, 3]
    seg = torch.einsum("...jkl,jml->...jmk", R, ends) + t[..., None, :]
    return seg, caps[:, 6]


def _closest_params(p1, d1, p2, d2):
    """s (..., Na, Nb), t: parameters of the closest points, clamped (no gradient)."""
    r = p1[..., :, None, :] - p2[..., None, :, :]
    a = (d1 * d1).sum(-1)[..., :, None]
    e = (d2 * d2).sum(-1)[..., None, :]
    b = torch.einsum("...ik,...jk->...ij", d1, d2)
    c = (d1[..., :, None, :] * r).sum(-1)
    f = (d2[..., None, :, :] * r).sum(-1)
    den = torch.clamp(a * e - b * b, min=1e-30)
    s = torch.clamp((b * f - c * e) / den, 0.0, 1.0)
    t = torch.clamp((b * s + f) / torch.clamp(e, min=_EPS), 0.0, 1.0)
    s = torch.clamp((b * t - c) / torch.clamp(a, min=_EPS), 0.0, 1.0)
    return s, t


def capsule_distance_matrix(
    seg_a: torch.Tensor, rad_a: torch.Tensor, seg_b: torch.Tensor, rad_b: torch.Tensor
) -> torch.Tensor:
    """D (..., Na, Nb): segment distance minus radii. seg_*: (..., N, 2, 3); rad_*: (N,) or (..., N).

    Leading batch shapes broadcast; differentiable in all four inputs."""
    for name, s in (("seg_a", seg_a), ("seg_b", seg_b)):
        if s.ndim < 3 or tuple(s.shape[-2:]) != (2, 3):
            raise ValueError(f"{name} must be (..., N, 2, 3) segments, got {tuple(s.shape)}")
    p1, d1 = seg_a[..., 0, :], seg_a[..., 1, :] - seg_a[..., 0, :]
    p2, d2 = seg_b[..., 0, :], seg_b[..., 1, :] - seg_b[..., 0, :]
    with torch.no_grad():
        # centre on a shared point first, as the numpy path does, for float32 precision
        o = 0.5 * (p1[..., :1, :] + p2[..., :1, :])
        s, t = _closest_params(p1 - o, d1, p2 - o, d2)
    diff = (
        p1[..., :, None, :]
        + s[..., None] * d1[..., :, None, :]
        - p2[..., None, :, :]
        - t[..., None] * d2[..., None, :, :]
    )
    dist = torch.linalg.vector_norm(diff, dim=-1)  # its gradient at 0 is 0, not NaN
    return dist - rad_a[..., :, None] - rad_b[..., None, :]
