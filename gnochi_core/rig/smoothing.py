"""Temporal smoothing of pose sequences (used by the headless Blender batch).

Pure functions on arrays: no files, no globals.
"""

from __future__ import annotations

import numpy as np

from gnochi_core.body.rotations import axis_angle_to_quat, quat_to_axis_angle
from gnochi_core.util.arrays import check_array

__all__ = ["smooth_poses"]


def smooth_poses(axis_angle, transl, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Centred moving average over ``2 * radius + 1`` frames (shorter at the ends).

    axis_angle: (T, J, 3) radians, parent-local; transl: (T, 3) metres. Rotations are averaged
    as quaternions aligned to each frame's own hemisphere, then normalised (the chordal L2 mean,
    accurate for the small differences between neighbouring frames). radius 0 returns copies.
    Returns (axis_angle (T, J, 3), transl (T, 3)).
    """
    aa = check_array("axis_angle", axis_angle, (None, 3))
    t = check_array("transl", transl, (3,))
    if aa.ndim != 3 or t.ndim != 2 or len(aa) != len(t):
        raise ValueError(
            f"expected axis_angle (T, J, 3) and transl (T, 3), got {aa.shape}, {t.shape}"
        )
    radius = int(radius)
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    if radius == 0 or len(aa) < 2:
        return aa.copy(), t.copy()
    # 1. Quaternions (T, J, 4) and each frame's window [lo, hi)
    q = axis_angle_to_quat(aa)
    n = len(q)
    lo = np.maximum(np.arange(n) - radius, 0)
    hi = np.minimum(np.arange(n) + radius + 1, n)
    q_out = np.empty_like(q)
    for i in range(n):
        win = q[lo[i] : hi[i]]
        # 2. Align each neighbour to this frame's hemisphere (q and -q are the same rotation)
        sign = np.where(np.sum(win * q[i], axis=-1, keepdims=True) < 0, -1.0, 1.0)
        m = (win * sign).mean(axis=0)
        q_out[i] = m / np.linalg.norm(m, axis=-1, keepdims=True)
    # 3. Translations: window means through a prefix sum
    csum = np.concatenate([np.zeros((1, 3)), np.cumsum(t, axis=0)])
    t_out = (csum[hi] - csum[lo]) / (hi - lo)[:, None]
    return quat_to_axis_angle(q_out), t_out
