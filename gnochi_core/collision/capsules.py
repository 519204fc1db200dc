"""Capsule proxies: 24 per body, one rigidly attached to each joint frame (paper §4.3).

A capsule is a segment [a, b] plus a radius. They are fitted once per body asset, stored in
`BodyData.capsules` as (24, 7) rows `[a_xyz, b_xyz, radius]` in the joint's frame (at rest the
joint frame is world-aligned and sits on the rest joint), and posed by the FK transforms G.

The distance matrix between bodies A and B is D (..., 24, 24): segment-to-segment distance minus
both radii; negative means overlap. The fast path works on dot products gathered with matmuls
(a, e per segment; b, c, f per pair), then one clamped closed-form step (Ericson, Real-Time
Collision Detection §5.1.9). `capsule_distance_reference` is the slow, obvious loop.
"""

from __future__ import annotations

import numpy as np

from ..body.skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS

_EPS = 1e-12


# Limb joints whose capsule runs along the bone to this child; the others use the principal axis.
_LIMB_CHILD = {
    "left_hip": "left_knee", "right_hip": "right_knee", "left_knee": "left_ankle",
    "right_knee": "right_ankle", "left_ankle": "left_foot", "right_ankle": "right_foot",
    "left_shoulder": "left_elbow", "right_shoulder": "right_elbow", "left_elbow": "left_wrist",
    "right_elbow": "right_wrist", "left_wrist": "left_hand", "right_wrist": "right_hand",
    "neck": "head",
}  # fmt: skip


def fit_capsules(data, min_weight: float = 0.5, radius_quantile: float = 0.75) -> np.ndarray:
    """(24, 7) capsules fitted to each joint's dominant-weight vertices at rest.

    The axis is the principal direction of the part's vertices; the segment spans their extent
    along it, shortened by the radius at each end; the radius is a quantile of the vertices'
    distance to the axis (a capsule a little inside the surface, as the paper's tolerance D_T
    absorbs the rest).
    """
    v = data.v_template
    joints = data.J_regressor @ v
    dom = data.weights.argmax(1)
    out = np.zeros((NUM_JOINTS, 7))
    for j in range(NUM_JOINTS):
        sel = (dom == j) & (data.weights[:, j] >= min_weight)
        pts = v[sel] if sel.sum() >= 8 else v[dom == j]
        if len(pts) < 4:
            raise ValueError(f"joint {j} has only {len(pts)} dominant vertices; cannot fit a capsule")
        c = pts.mean(0)
        child = _LIMB_CHILD.get(JOINT_NAMES[j])
        if child is not None:
            u = joints[JOINT_INDEX[child]] - joints[j]
            u = u / np.linalg.norm(u)
        else:
            u = np.linalg.svd(pts - c, full_matrices=False)[2][0]
        t = (pts - c) @ u
        radial = np.linalg.norm((pts - c) - t[:, None] * u, axis=1)
        r = float(np.quantile(radial, radius_quantile))
        lo, hi = np.quantile(t, 0.02), np.quantile(t, 0.98)
        if hi - lo > 2 * r:
            a, b = c + (lo + r) * u, c + (hi - r) * u
        else:
            a = b = c + 0.5 * (lo + hi) * u
        out[j, :3], out[j, 3:6], out[j, 6] = a - joints[j], b - joints[j], r
    return out


def pose_capsules(capsules: np.ndarray, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World segments (..., 24, 2, 3) and radii (24,) from capsules (24, 7) and FK G (..., 24, 4, 4)."""
    ends = capsules[:, :6].reshape(NUM_JOINTS, 2, 3)
    R, t = G[..., :3, :3], G[..., :3, 3]
    seg = np.einsum("...jkl,jml->...jmk", R, ends) + t[..., None, :]
    return seg, capsules[:, 6]


def capsule_distance_matrix(
    seg_a: np.ndarray, rad_a: np.ndarray, seg_b: np.ndarray, rad_b: np.ndarray
) -> np.ndarray:
    """D (..., Na, Nb): segment distance minus radii. seg_*: (..., N, 2, 3), rad_*: (N,) or (..., N).

    Batched over any leading shape; robust for parallel and zero-length segments.
    """
    p1, d1 = seg_a[..., 0, :], seg_a[..., 1, :] - seg_a[..., 0, :]
    p2, d2 = seg_b[..., 0, :], seg_b[..., 1, :] - seg_b[..., 0, :]
    # centre both bodies on a common point so the expanded squares keep their precision
    o = 0.5 * (p1.mean(-2, keepdims=True) + p2.mean(-2, keepdims=True))
    p1, p2 = p1 - o, p2 - o
    mT = np.swapaxes
    a = np.einsum("...i,...i->...", d1, d1)[..., :, None]
    e = np.einsum("...i,...i->...", d2, d2)[..., None, :]
    b = d1 @ mT(d2, -1, -2)
    d1p1 = np.einsum("...i,...i->...", d1, p1)[..., :, None]
    d2p2 = np.einsum("...i,...i->...", d2, p2)[..., None, :]
    c = d1p1 - d1 @ mT(p2, -1, -2)  # d1 . (p1 - p2)
    f = p1 @ mT(d2, -1, -2) - d2p2  # d2 . (p1 - p2)
    rr = (
        np.einsum("...i,...i->...", p1, p1)[..., :, None]
        + np.einsum("...i,...i->...", p2, p2)[..., None, :]
        - 2.0 * (p1 @ mT(p2, -1, -2))
    )
    denom = a * e - b * b
    s = np.where(denom > _EPS * np.maximum(a * e, _EPS), (b * f - c * e) / np.maximum(denom, _EPS), 0.0)
    np.clip(s, 0.0, 1.0, out=s)
    t = (b * s + f) / np.maximum(e, _EPS)
    np.clip(t, 0.0, 1.0, out=t)
    s = (b * t - c) / np.maximum(a, _EPS)
    np.clip(s, 0.0, 1.0, out=s)
    d2_ = rr + a * s * s + e * t * t + 2.0 * (s * c - t * f - s * t * b)
    dist = np.sqrt(np.maximum(d2_, 0.0))
    return dist - np.asarray(rad_a)[..., :, None] - np.asarray(rad_b)[..., None, :]


def capsule_distance_reference(seg_a, rad_a, seg_b, rad_b, samples: int = 400) -> np.ndarray:
    """Slow reference: dense samples on both axes, nearest pair, minus radii. (Na, Nb)."""
    u = np.linspace(0.0, 1.0, samples)
    pa = seg_a[:, 0, None, :] + u[None, :, None] * (seg_a[:, 1] - seg_a[:, 0])[:, None, :]
    pb = seg_b[:, 0, None, :] + u[None, :, None] * (seg_b[:, 1] - seg_b[:, 0])[:, None, :]
    out = np.empty((len(seg_a), len(seg_b)))
    for i in range(len(seg_a)):
        for j in range(len(seg_b)):
            d = np.linalg.norm(pa[i][:, None, :] - pb[j][None, :, :], axis=-1).min()
            out[i, j] = d - rad_a[i] - rad_b[j]
    return out


def capsule_tolerance(distances: np.ndarray, quantile: float = 5.0) -> np.ndarray:
    """D_T (24, 24): per capsule pair, the value below which `quantile`% of real distances fall.

    distances: (N, 24, 24) from collision-free training pairs (the paper's "95th percentile" of
    penetration). Pairs that are never close keep a large negative-free tolerance: D_T is
    clipped to <= 0 so CapFix never penalises a positive clearance.
    """
    d = np.asarray(distances, dtype=np.float64)
    if d.ndim != 3 or d.shape[1:] != (NUM_JOINTS, NUM_JOINTS):
        raise ValueError(f"distances must be (N, 24, 24), got {d.shape}")
    if len(d) == 0:
        raise ValueError("capsule_tolerance needs at least one pair")
    return np.minimum(np.percentile(d, quantile, axis=0), 0.0)
