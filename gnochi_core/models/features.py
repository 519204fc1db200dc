"""Network features of a data set's pairs (numpy): C-relative coordinates in 6D.

For each pair (A, B) in world coordinates, `gnochi_core.body.relative.to_relative` with C = A,
R = B (and, with `both_roles`, also C = B, R = A) gives θ_C, θ_R (23 joints), r_R, t_R; the
rotations become flattened 6D (the first two matrix columns, C order).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gnochi_core.body.kinematics import forward_kinematics
from gnochi_core.body.relative import to_relative
from gnochi_core.body.rotations import axis_angle_to_matrix
from gnochi_core.collision.capsules import capsule_distance_matrix, pose_capsules

__all__ = ["PairFeatures", "pair_features", "to_6d", "capsule_distances_world"]


def to_6d(mat: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 6) flattened C-order first two columns."""
    return np.ascontiguousarray(mat[..., :, :2]).reshape(mat.shape[:-2] + (6,))


@dataclass(frozen=True)
class PairFeatures:
    """theta_c, theta_r (N, 23, 6); r_r (N, 6); t_r (N, 3) float32; variant, group, source_index (N,)."""

    theta_c: np.ndarray
    theta_r: np.ndarray
    r_r: np.ndarray
    t_r: np.ndarray
    variant: np.ndarray
    group: np.ndarray
    source_index: np.ndarray

    def __len__(self) -> int:
        return int(self.t_r.shape[0])

    def take(self, idx) -> "PairFeatures":
        return PairFeatures(
            *(
                getattr(self, f)[idx]
                for f in ("theta_c", "theta_r", "r_r", "t_r", "variant", "group", "source_index")
            )
        )


def pair_features(
    ds, rest_pelvis, both_roles: bool = False, variant0_only: bool = False
) -> PairFeatures:
    """Features of every pair of a `io.dataset_folder.Dataset` (optionally base pairs only)."""
    a_aa, a_t = ds["a_axis_angle"], ds["a_transl"]
    b_aa, b_t = ds["b_axis_angle"], ds["b_transl"]
    variant, group = ds["variant"], ds["group"]
    idx = np.arange(len(ds))
    if variant0_only:
        keep = variant == 0
        a_aa, a_t, b_aa, b_t, variant, group, idx = (
            x[keep] for x in (a_aa, a_t, b_aa, b_t, variant, group, idx)
        )
    roles = [(a_aa, a_t, b_aa, b_t)]
    if both_roles:
        roles.append((b_aa, b_t, a_aa, a_t))
    parts = []
    for ca, ct, ra, rt in roles:
        rel = to_relative(ca, ct, ra, rt, rest_pelvis)
        parts.append(
            (
                to_6d(axis_angle_to_matrix(rel.theta_c)),
                to_6d(axis_angle_to_matrix(rel.theta_r)),
                to_6d(rel.r_r),
                rel.t_r,
            )
        )
    cat = [np.concatenate([p[i] for p in parts]).astype(np.float32) for i in range(4)]
    k = len(roles)
    return PairFeatures(
        cat[0], cat[1], cat[2], cat[3], np.tile(variant, k), np.tile(group, k), np.tile(idx, k)
    )


def capsule_distances_world(
    aa_a, t_a, aa_b, t_b, rest_joints, parents, capsules, chunk: int = 4096
) -> np.ndarray:
    """(N, 24, 24) capsule distance matrices of N world pairs (rows: A's capsules)."""
    out = []
    for s in range(0, len(aa_a), chunk):
        segs = []
        for aa, t in (
            (aa_a[s : s + chunk], t_a[s : s + chunk]),
            (aa_b[s : s + chunk], t_b[s : s + chunk]),
        ):
            G, _ = forward_kinematics(
                axis_angle_to_matrix(np.asarray(aa, np.float64)), rest_joints, parents
            )
            G = G.copy()
            G[..., :3, 3] += np.asarray(t, np.float64)[:, None, :]
            segs.append(pose_capsules(capsules, G)[0])
        rad = capsules[:, 6]
        out.append(capsule_distance_matrix(segs[0], rad, segs[1], rad))
    return np.concatenate(out) if out else np.zeros((0, 24, 24))
