"""Exact signed distance to a triangle mesh, through libigl (training and tooling only).

Sign convention: negative inside, metres. igl is imported lazily (``import gnochi_core`` never
loads it); the runtime inside Blender uses `collision.sdf.fast` instead.

Measured on the open body (13,718 vertices, 27,420 faces, four closed shells: body, two eyes,
teeth), 100k points within 3 cm of the surface, one thread (IGL_NUM_THREADS=1), CPU time:

| method | points/s | distance | sign |
| --- | --- | --- | --- |
| ``igl.signed_distance`` pseudonormal | 200k | exact | wrong for 1.4% of the points |
| ``igl.signed_distance`` fast winding number | 86k | scaled by (1 - 2w) | right |
| ``igl.signed_distance`` winding number | 18k | exact | right |
| `MeshSDF`: ``igl.AABB`` + ``igl.FastWindingNumberBVH`` | 100k | exact | right |

- Pseudonormal signs are wrong here because the shells overlap (the eyes sit in the head) and
  the toes intersect themselves; per shell they are still wrong for 0.03% of the points.
- igl's fast-winding-number variant returns ``(1 - 2w) d`` with the approximate winding
  number w, not ``sign * d`` (libigl PR #2348, open), so its distances drift near the surface.
- Hence the default: unsigned distance from igl's AABB tree, sign from the cached fast
  winding number hierarchy (w > 0.5). Both hierarchies are kept by `MeshSDF` for a fixed mesh:
  building them costs ~50 ms, which dominates small queries (1k points: ~14 ms reused against
  ~75 ms built afresh).
- **Union of closed shells**: the mesh is split into connected components once; each is a
  closed solid and the body is their union, ``d = min_c d_c`` (exact outside, the usual CSG
  bound inside). Small shells are only queried where they can win (points nearer their
  bounding box than the running distance), so the union costs a few percent.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "signed_distance_exact",
    "winding_number_inside",
    "MeshSDF",
    "mesh_components",
    "SIGN_TYPES",
]

#: Accepted ``sign=`` values (see the module docstring for the measurement behind the default).
SIGN_TYPES = ("fast_winding_number", "winding_number", "pseudonormal")


def _igl():
    try:
        import igl
    except ImportError as e:  # pragma: no cover - igl is in the [train] extra
        raise ModuleNotFoundError(
            "exact signed distance needs libigl: pip install 'gnochi[train]' (or libigl>=2.5); "
            "inside Blender use gnochi_core.collision.sdf.fast",
            name="igl",
        ) from e
    return igl


def _check_mesh(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices: expected shape (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces: expected an integer array (F, 3), got {f.dtype} {f.shape}")
    if len(f) == 0:
        raise ValueError("faces: the mesh has no triangles")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"faces: indices must lie in [0, {len(v)}), got [{f.min()}, {f.max()}]")
    if not np.all(np.isfinite(v)):
        raise ValueError("vertices: contains NaN or inf")
    return np.ascontiguousarray(v), np.ascontiguousarray(f, dtype=np.int64)


def _check_points(points) -> np.ndarray:
    try:
        p = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"points: not a numeric array ({e})") from None
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points: expected shape (N, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points: contains NaN or inf")
    return np.ascontiguousarray(p)


def _sign_type(igl, sign: str):
    if sign not in SIGN_TYPES:
        raise ValueError(f"sign must be one of {SIGN_TYPES}, got {sign!r}")
    return getattr(igl, "SIGNED_DISTANCE_TYPE_" + sign.upper())


def mesh_components(faces) -> list[np.ndarray]:
    """Face index arrays of the edge-connected components, largest first."""
    igl = _igl()
    f = np.ascontiguousarray(faces, dtype=np.int64)
    _, labels = igl.facet_components(f)
    counts = np.bincount(labels)
    order = np.argsort(-counts, kind="stable")
    return [np.nonzero(labels == c)[0] for c in order]


def _outward_normals(points, closest, distance, vertices, faces, face_index):
    """Unit outward normals at the closest points: along (p - c) off the surface, else the face's."""
    off = points - closest
    n = np.linalg.norm(off, axis=1)
    tri = vertices[faces[face_index]]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    use_off = n > 1e-9
    out = fn.copy()
    sgn = np.where(distance < 0, -1.0, 1.0)
    out[use_off] = off[use_off] / n[use_off, None] * sgn[use_off, None]
    return out


class MeshSDF:
    """Exact signed distance to one fixed mesh, its igl hierarchies built once and reused.

    MeshSDF(vertices (V, 3), faces (F, 3), sign="fast_winding_number", union=True).
    ``union=True`` treats each connected component as a closed solid and returns the
    distance to their union (see the module docstring); ``union=False`` uses the whole mesh
    (distance to the nearest triangle of any shell, sign from the whole mesh).
    """

    def __init__(self, vertices, faces, *, sign: str = "fast_winding_number", union: bool = True):
        igl = _igl()
        self._v, self._f = _check_mesh(vertices, faces)
        _sign_type(igl, sign)
        self.sign = sign
        parts = mesh_components(self._f) if union else [np.arange(len(self._f))]
        self._parts = []
        for fidx in parts:
            sub = np.ascontiguousarray(self._f[fidx])
            tree = None
            if sign != "pseudonormal":  # igl.signed_distance builds its own tree
                tree = igl.AABB()
                tree.init(self._v, sub)
            if sign == "fast_winding_number":
                wn = igl.FastWindingNumberBVH()
                wn.init(self._v, sub)
            else:
                wn = None
            used = self._v[np.unique(sub)]
            self._parts.append((fidx, sub, tree, wn, used.min(0), used.max(0)))

    @property
    def num_components(self) -> int:
        return len(self._parts)

    def _query_part(self, part, p):
        igl = _igl()
        _, sub, tree, wn, _, _ = part
        if self.sign == "pseudonormal":
            s, fi, c, _ = igl.signed_distance(
                p, self._v, sub, igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL
            )
            return s, fi, c
        sq, fi, c = tree.squared_distance(self._v, sub, p)
        d = np.sqrt(np.maximum(sq, 0.0))
        if self.sign == "fast_winding_number":
            inside = wn.winding_number(p, 2.0) > 0.5
        else:
            inside = igl.winding_number(self._v, sub, p) > 0.5
        return np.where(inside, -d, d), fi, c

    def query(self, points, *, closest: bool = False):
        """points (N, 3) -> d (N,); with ``closest=True`` also (closest (N, 3), normals (N, 3),
        face (N,) indices into the original faces). Normals point outward."""
        p = _check_points(points)
        n = len(p)
        d = np.full(n, np.inf)
        face = np.zeros(n, dtype=np.int64)
        cp = np.zeros((n, 3))
        for k, part in enumerate(self._parts):
            fidx, _, _, _, lo, hi = part
            if n == 0:
                break
            if k == 0:
                sel = np.arange(n)
            else:
                # A closed shell can only win where the point is nearer its box than d (> 0).
                gap = np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=1)
                sel = np.nonzero(gap < np.maximum(d, 0.0))[0]
                if len(sel) == 0:
                    continue
            dk, fk, ck = self._query_part(part, p[sel])
            win = dk < d[sel]
            idx = sel[win]
            d[idx], face[idx], cp[idx] = dk[win], fidx[fk[win]], ck[win]
        if not closest:
            return d
        return d, cp, _outward_normals(p, cp, d, self._v, self._f, face), face

    __call__ = query


def signed_distance_exact(
    points,
    vertices,
    faces,
    *,
    sign: str = "fast_winding_number",
    union: bool = True,
    closest: bool = False,
):
    """Exact signed distance (negative inside) from points to a closed triangle mesh.

    points: (N, 3) metres; vertices: (V, 3); faces: (F, 3) outward-oriented triangles.
    sign: "fast_winding_number" (default: correct, and the fastest correct one),
    "winding_number" (exact, slow) or "pseudonormal" (fast, wrong where shells overlap).
    union: treat each connected component as a closed solid and return the distance to
    their union (True), or treat the mesh as one soup (False).
    Returns d (N,), or with ``closest=True`` (d, closest (N, 3), outward normals (N, 3),
    face (N,)). Builds the hierarchies once per call; use `MeshSDF` to reuse them.
    """
    p = _check_points(points)
    return MeshSDF(vertices, faces, sign=sign, union=union).query(p, closest=closest)


def winding_number_inside(points, vertices, faces, *, accuracy: float = 2.0) -> np.ndarray:
    """(N,) bool: inside the closed mesh by fast winding number (> 0.5). For volume tests.

    points: (N, 3); vertices: (V, 3); faces: (F, 3). Overlapping closed shells count as
    their union. ``accuracy`` is igl's Barnes-Hut scale (2 is its recommendation; larger is
    more accurate and slower).
    """
    p = _check_points(points)
    v, f = _check_mesh(vertices, faces)
    if len(p) == 0:
        return np.zeros(0, dtype=bool)
    igl = _igl()
    bvh = igl.FastWindingNumberBVH()
    bvh.init(v, f)
    return bvh.winding_number(p, float(accuracy)) > 0.5
