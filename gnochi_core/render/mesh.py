"""The mesh record every renderer and writer takes, plus normals and colour-space helpers.

A mesh is anything with `vertices (V, 3)` metres in SMPL's frame (Y up, facing +Z, left = +X),
`faces (F, 3)` vertex indices wound counter-clockwise seen from outside, and optionally
`color` (RGB or RGBA, 0..1, sRGB display values) and `name`. Dicts with those keys work too.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

#: Default colour for a single body, and the fallback when a mesh names none.
GREY = (0.72, 0.72, 0.74, 1.0)


@dataclass(frozen=True)
class Mesh:
    """One triangle mesh to draw or export.

    vertices: (V, 3) float64 metres, SMPL frame. faces: (F, 3) int64 vertex indices.
    color: (4,) RGBA floats in 0..1, sRGB display values. name: a label for files and scenes.
    """

    vertices: np.ndarray
    faces: np.ndarray
    color: tuple[float, float, float, float] = GREY
    name: str = "mesh"


def _field(obj, key, default=None):
    if isinstance(obj, dict):
        return obj.get(key, default)
    return getattr(obj, key, default)


def as_mesh(obj, index: int = 0) -> Mesh:
    """Validate a dict or object with `vertices`, `faces` (and optional `color`, `name`)."""
    if isinstance(obj, Mesh):
        return obj
    v, f = _field(obj, "vertices"), _field(obj, "faces")
    if v is None or f is None:
        raise ValueError(f"mesh {index}: needs 'vertices' (V, 3) and 'faces' (F, 3)")
    v = np.asarray(v, dtype=np.float64)
    f = np.asarray(f)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"mesh {index}: vertices must be (V, 3), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"mesh {index}: vertices contain NaN or inf")
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and not np.issubdtype(f.dtype, np.integer)):
        raise ValueError(f"mesh {index}: faces must be (F, 3) integers, got {f.shape} {f.dtype}")
    f = f.astype(np.int64)
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"mesh {index}: face indices must lie in [0, {len(v)})")
    name = str(_field(obj, "name", None) or f"mesh{index}")
    return Mesh(v, f, as_rgba(_field(obj, "color", None), f"mesh {index} color"), name)


def as_meshes(meshes) -> list[Mesh]:
    """A list of validated meshes from one mesh or an iterable of them; at least one."""
    if isinstance(meshes, (Mesh, dict)) or hasattr(meshes, "vertices"):
        meshes = [meshes]
    out = [as_mesh(m, i) for i, m in enumerate(meshes)]
    if not out:
        raise ValueError("no meshes given: pass a list with at least one mesh")
    return out


def as_rgba(color: Iterable[float] | None, what: str = "color") -> tuple[float, ...]:
    """(r, g, b[, a]) in 0..1 as an RGBA tuple; None gives GREY."""
    if color is None:
        return GREY
    c = np.asarray(color, dtype=np.float64).ravel()
    if c.shape not in ((3,), (4,)) or not np.all(np.isfinite(c)):
        raise ValueError(f"{what}: expected 3 or 4 floats in 0..1, got {color!r}")
    if c.min() < 0.0 or c.max() > 1.0:
        raise ValueError(f"{what}: components must lie in 0..1 (got {color!r}); divide by 255?")
    if c.shape == (3,):
        c = np.append(c, 1.0)
    return tuple(float(x) for x in c)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals, (V, 3). Vertices in no face get +Y."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # |fn| = 2 * area
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    bad = length[:, 0] < 1e-20
    n[bad] = (0.0, 1.0, 0.0)
    length[bad] = 1.0
    return n / length


def srgb_to_linear(c):
    """sRGB display values (0..1) to linear light, elementwise."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c):
    """Linear light (0..1) to sRGB display values, elementwise."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)


def scene_points(meshes: list[Mesh]) -> np.ndarray:
    """All vertices of the meshes, (N, 3)."""
    return np.concatenate([m.vertices for m in meshes], axis=0)
