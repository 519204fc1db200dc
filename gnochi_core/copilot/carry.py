"""The latent slider between two refined candidates, without a snap at its ends.

A candidate's stored pose is its plain decode (cVAE, CapFix) after the exact refine; the slider
between two candidates decodes the slerp of their latents live, with no refine. Shown as is,
the last step onto a candidate jumps by the refine's whole change (up to half a radian at a
joint). `refine_correction` measures that change as a per-joint rotation and a root offset;
`carry_corrections` applies both candidates' corrections to a live decode, weighted by the
slider position, so t = 0 and t = 1 give the stored poses and the path between is continuous.
The corrections are blended in the log (axis-angle) space of each joint's rotation, applied on
the left of the decoded rotation (parent frame). Between the ends the pose is not refined.
"""

from __future__ import annotations

import numpy as np

from gnochi_core.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle

__all__ = ["refine_correction", "carry_corrections", "carry_corrections_reference"]


def refine_correction(plain_aa, plain_t, refined_aa, refined_t) -> tuple[np.ndarray, np.ndarray]:
    """(log (24, 3): axis-angle of R_refined R_plain^T per joint, offset (3,): the root's
    translation change) of one candidate."""
    rp = axis_angle_to_matrix(np.asarray(plain_aa, np.float64))
    rr = axis_angle_to_matrix(np.asarray(refined_aa, np.float64))
    log = matrix_to_axis_angle(rr @ np.swapaxes(rp, -1, -2))
    return log, np.asarray(refined_t, np.float64) - np.asarray(plain_t, np.float64)


def carry_corrections(aa, transl, corr_a, corr_b, t: float) -> tuple[np.ndarray, np.ndarray]:
    """A live decode (aa (24, 3), transl (3,)) at slider position t with the corrections of
    candidate A (weight 1 - t) and B (weight t) applied: (aa (24, 3), transl (3,))."""
    t = float(t)
    log = (1.0 - t) * corr_a[0] + t * corr_b[0]
    r = axis_angle_to_matrix(log) @ axis_angle_to_matrix(np.asarray(aa, np.float64))
    off = (1.0 - t) * corr_a[1] + t * corr_b[1]
    return matrix_to_axis_angle(r), np.asarray(transl, np.float64) + off


def carry_corrections_reference(aa, transl, corr_a, corr_b, t: float):
    """`carry_corrections` one joint at a time, by Rodrigues' formula written out."""

    def exp(v):
        th = float(np.linalg.norm(v))
        if th < 1e-12:
            return np.eye(3)
        k = np.asarray(v) / th
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        return np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx

    def log(r):
        c = np.clip((np.trace(r) - 1) / 2, -1.0, 1.0)
        th = float(np.arccos(c))
        if th < 1e-12:
            return np.zeros(3)
        w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
        return th * w / (2 * np.sin(th))

    out = np.zeros((len(aa), 3))
    for j in range(len(aa)):
        v = (1 - t) * corr_a[0][j] + t * corr_b[0][j]
        out[j] = log(exp(v) @ exp(aa[j]))
    return out, np.asarray(transl, float) + (1 - t) * corr_a[1] + t * corr_b[1]
