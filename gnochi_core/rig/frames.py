"""Coordinate frames and rigid transforms for rigs (bpy-free).

Our frame is Y up, the character faces +Z, its left is +X; Blender's is Z up, facing -Y
(`BLENDER_TO_GNOCHI`). A bone frame is a rigid 4x4 whose rotation columns are the bone's local
axes and whose translation is its head; conversions left-multiply, so each bone keeps its own
local axes.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "BLENDER_TO_GNOCHI",
    "blender_to_gnochi",
    "gnochi_to_blender",
    "nearest_rotation",
    "rigid_inverse",
]

#: x_ours = BLENDER_TO_GNOCHI @ x_blender: Blender's Z up / faces -Y to our Y up / faces +Z.
BLENDER_TO_GNOCHI = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def rigid_inverse(M: np.ndarray) -> np.ndarray:
    """Inverse of rigid 4x4 transforms (..., 4, 4): ``[R^T | -R^T t]``."""
    out = np.zeros_like(M)
    Rt = np.swapaxes(M[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ M[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation nearest each (..., 3, 3) matrix (polar factor by SVD; removes bone scale)."""
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt


def _convert(x, C: np.ndarray, unit: float) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape[-2:] == (4, 4):
        out = a.copy()
        out[..., :3, :] = C @ a[..., :3, :]
        out[..., :3, 3] *= unit
        return out
    if a.shape[-1:] == (3,):
        return (a @ C.T) * unit
    raise ValueError(f"expected (..., 4, 4) matrices or (..., 3) points, got {a.shape}")


def blender_to_gnochi(x, unit: float = 1.0) -> np.ndarray:
    """Blender (Z up, faces -Y) to our frame (Y up, faces +Z), times `unit` (metres per
    Blender unit, e.g. the armature object's scale).

    x: (..., 4, 4) frames (left-multiplied: ``C @ M``, so each bone keeps its own local axes and
    Blender's matrix_basis is unchanged) or (..., 3) points.
    """
    return _convert(x, BLENDER_TO_GNOCHI, unit)


def gnochi_to_blender(x, unit: float = 1.0) -> np.ndarray:
    """Inverse of `blender_to_gnochi` (``unit`` metres per Blender unit, as there)."""
    return _convert(x, BLENDER_TO_GNOCHI.T, 1.0 / unit)
