"""Pair coordinates relative to the conditioning body C (paper 4.1; docs/contracts.md, "Pair coordinates").

Inside models and datasets a pair is stored relative to C: C's root (pelvis joint) is at the
origin with identity global rotation, and R's global rotation r_R and translation t_R are
relative to it. World placement is restored at the API boundary.

Definitions (both bodies share one body model, so one rest pelvis `p0`):

- C's root frame in world: rotation ``Rc = exp(aa_C[0])``, origin ``oc = pelvis_C`` (the posed
  pelvis joint = ``p0 + transl_C``; the global rotation turns about the pelvis joint).
- ``r_R = Rc^T Rr`` and ``t_R = Rc^T (pelvis_R - oc)``: R's pelvis joint in C's root frame.
- The relative pose of C has ``aa[0] = 0`` and the relative pose of R has ``aa[0] = r_R``.

Network features use the 6D form (first two columns of each rotation matrix).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gnochi_core.body.rotations import (
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    matrix_to_rot6d,
    rot6d_flatten,
    rot6d_to_matrix,
)
from gnochi_core.util.arrays import check_array


@dataclass(frozen=True)
class RelativePair:
    """A batch of pairs relative to C. Shapes: theta_c, theta_r (..., 23, 3) axis-angle of joints
    1..23; r_r (..., 3, 3) R's global rotation in C's root frame; t_r (..., 3) metres."""

    theta_c: np.ndarray
    theta_r: np.ndarray
    r_r: np.ndarray
    t_r: np.ndarray


def to_relative(aa_c, transl_c, aa_r, transl_r, rest_pelvis) -> RelativePair:
    """World poses (..., 24, 3) + (..., 3) of C and R -> RelativePair.

    rest_pelvis: (3,) the body's rest pelvis joint (`Body.rest_joints()[0]`).
    """
    aa_c = check_array("aa_c", aa_c, (24, 3))
    aa_r = check_array("aa_r", aa_r, (24, 3))
    transl_c = check_array("transl_c", transl_c, (3,))
    transl_r = check_array("transl_r", transl_r, (3,))
    p0 = np.asarray(rest_pelvis, dtype=np.float64)
    Rc = axis_angle_to_matrix(aa_c[..., 0, :])
    Rr = axis_angle_to_matrix(aa_r[..., 0, :])
    RcT = np.swapaxes(Rc, -1, -2)
    d = (p0 + transl_r) - (p0 + transl_c)
    return RelativePair(
        theta_c=aa_c[..., 1:, :].copy(),
        theta_r=aa_r[..., 1:, :].copy(),
        r_r=RcT @ Rr,
        t_r=np.einsum("...ij,...j->...i", RcT, d),
    )


def relative_poses(
    rel: RelativePair, rest_pelvis
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """RelativePair -> (aa_c, transl_c, aa_r, transl_r) in C's root frame (C's pelvis at 0)."""
    p0 = np.asarray(rest_pelvis, dtype=np.float64)
    batch = rel.t_r.shape[:-1]
    zeros = np.zeros(batch + (1, 3))
    aa_c = np.concatenate([zeros, rel.theta_c], axis=-2)
    aa_r = np.concatenate([matrix_to_axis_angle(rel.r_r)[..., None, :], rel.theta_r], axis=-2)
    transl_c = np.broadcast_to(-p0, batch + (3,)).copy()
    return aa_c, transl_c, aa_r, rel.t_r - p0


def place_root(r_rel, rel_r_transl_pelvis, rot_c, transl_c_world, rest_pelvis):
    """R's world root from its C-relative root: r_rel (..., 3, 3) and t_R (..., 3), given C's
    world root rotation rot_c (..., 3, 3) and translation (..., 3). Returns (R_root (..., 3, 3),
    transl (..., 3)): the matrix form of `from_relative`, for callers that hold matrices."""
    p0 = np.asarray(rest_pelvis, dtype=np.float64)
    tc = check_array("transl_c_world", transl_c_world, (3,))
    pelvis_r = (p0 + tc) + np.einsum("...ij,...j->...i", rot_c, np.asarray(rel_r_transl_pelvis))
    return rot_c @ r_rel, pelvis_r - p0


def from_relative(rel_r_aa, rel_r_transl_pelvis, aa_c_world, transl_c_world, rest_pelvis):
    """Place R back in world given C's world pose.

    rel_r_aa: (..., 24, 3) R's pose with aa[0] = r_R (relative); rel_r_transl_pelvis: (..., 3) t_R.
    Returns (aa_r_world (..., 24, 3), transl_r_world (..., 3)).
    """
    aa_c = check_array("aa_c_world", aa_c_world, (24, 3))
    rr = axis_angle_to_matrix(np.asarray(rel_r_aa)[..., 0, :])
    root, transl = place_root(
        rr, rel_r_transl_pelvis, axis_angle_to_matrix(aa_c[..., 0, :]), transl_c_world, rest_pelvis
    )
    aa_r = np.array(rel_r_aa, dtype=np.float64, copy=True)
    aa_r[..., 0, :] = matrix_to_axis_angle(root)
    return aa_r, transl


# ------------------------------------------------------------------ 6D network features
def pose_features(theta: np.ndarray) -> np.ndarray:
    """(..., J, 3) axis-angle -> (..., J*6) flattened 6D."""
    m = axis_angle_to_matrix(theta)
    f = rot6d_flatten(matrix_to_rot6d(m))
    return f.reshape(f.shape[:-2] + (-1,))


def features_to_pose(feat: np.ndarray, joints: int) -> np.ndarray:
    """(..., J*6) flattened 6D -> (..., J, 3) axis-angle."""
    f = np.asarray(feat).reshape(np.shape(feat)[:-1] + (joints, 6))
    return matrix_to_axis_angle(rot6d_to_matrix(f))
