"""bpy matrices -> numpy frames in our world, shared by `bridge` and `controls`.

Bone frames are read as ``object.matrix_world @ bone matrix`` (world space), their object scale
is removed, and Blender's Z-up world becomes our Y-up frame with `frames.blender_to_gnochi`.
"""

from __future__ import annotations

import numpy as np

from gnochi_core.rig.frames import blender_to_gnochi, nearest_rotation

_SCALE_TOL = 1e-4


def matrices(collection, attr: str) -> np.ndarray:
    """(N, 4, 4) float64 from a bpy collection's 4x4 attribute (foreach_get is column-major)."""
    buf = np.empty(len(collection) * 16, dtype=np.float32)
    collection.foreach_get(attr, buf)
    return np.swapaxes(buf.reshape(-1, 4, 4), -1, -2).astype(np.float64)


def uniform_scale(obj, matrix_world: np.ndarray) -> float:
    """The object's uniform scale; ValueError naming the fix for a non-uniform or zero one."""
    s = np.linalg.norm(matrix_world[:3, :3], axis=0)
    if np.ptp(s) > _SCALE_TOL * s.max() or s.min() <= 0:
        raise ValueError(
            f"{obj.name!r} has a non-uniform or zero scale {tuple(np.round(s, 4))}; "
            "apply its scale (Ctrl+A > Scale) or give it a uniform one"
        )
    return float(s.mean())


def to_ours(frames_blender: np.ndarray) -> np.ndarray:
    """Blender world bone frames (with object scale) -> rigid frames in our Y-up world."""
    f = frames_blender.copy()
    f[..., :3, :3] = nearest_rotation(f[..., :3, :3])
    return blender_to_gnochi(f)
