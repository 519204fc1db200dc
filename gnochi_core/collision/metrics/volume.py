"""Intersection volume, IoU, mesh volume and self-intersection volume of posed meshes.

Volumes are counts of voxel centres on the lattice of `gnochi_core.collision.metrics.lattice`
(voxel edge `VOXEL`, 5 mm by default): a centre is *inside* a mesh when the mesh's winding
number there is > 0. `intersection_volume` and `self_intersection_volume` count the centres
of each column interval between consecutive crossings in closed form, without building the
3D grid; their ``_reference`` twins test every centre of a dense grid with libigl's fast
winding number, and tests check that the two agree.

Shapes: vertices (V, 3) metres, faces (F, 3) int, outward-oriented (the body asset's are).
"""

from __future__ import annotations

import numpy as np

from gnochi_core.collision.metrics.lattice import (
    BYTES_PER_POINT,
    VOXEL,
    Crossings,
    _centres_below,
    _intervals,
    _mesh,
    _sorted_events,
    _voxel,
    check_lattice_memory,
    column_crossings,
    lattice_points,
)
from gnochi_core.util.arrays import cols_max, cols_min

__all__ = [
    "mesh_volume",
    "intersection_volume_crossings",
    "intersection_volume",
    "intersection_volume_reference",
    "iou",
    "interior_points",
    "self_intersection_volume",
    "self_intersection_volume_reference",
]


# ---------------------------------------------------------------------- volumes
def mesh_volume(vertices, faces) -> float:
    """Enclosed volume (m^3) of a closed, outward-oriented mesh by the divergence theorem.

    Exact for the mesh (it integrates the winding number, so a self-overlapping posed mesh
    counts its doubly covered volume twice)."""
    v, f = _mesh(vertices, faces)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    o = v.mean(0)  # centre first: keeps the triple products well conditioned
    return float(np.einsum("ij,ij->", a - o, np.cross(b - o, c - o)) / 6.0)


def _overlap_window(va: np.ndarray, vb: np.ndarray):
    lo = np.maximum(cols_min(va), cols_min(vb))
    hi = np.minimum(cols_max(va), cols_max(vb))
    return lo, hi


def intersection_volume(va, fa, vb, fb, voxel: float = VOXEL) -> float:
    """V(A ∩ B) in m^3: voxel centres where both winding numbers are > 0, times voxel^3.

    va, vb: (V, 3) posed vertices; fa, fb: (F, 3) faces. Exact lattice count (see
    `gnochi_core.collision.metrics.lattice`); only columns over the two meshes' xz
    bounding-box overlap are visited."""
    va, fa = _mesh(va, fa)
    vb, fb = _mesh(vb, fb)
    h = _voxel(voxel)
    lo, hi = _overlap_window(va, vb)
    if np.any(lo > hi):
        return 0.0
    win = (lo[[0, 2]], hi[[0, 2]])
    return intersection_volume_crossings(
        column_crossings(va, fa, h, win), column_crossings(vb, fb, h, win)
    )


def intersection_volume_crossings(ca: Crossings, cb: Crossings) -> float:
    """V(A ∩ B) in m^3 from the two meshes' crossings (same voxel; any windows)."""
    if ca.h != cb.h:
        raise ValueError(f"crossings on different lattices: {ca.h} and {cb.h}")
    h = ca.h
    if ca.col.size == 0 or cb.col.size == 0:
        return 0.0
    common = np.intersect1d(ca.col, cb.col)
    ca, cb = (_restrict(c, common) for c in (ca, cb))
    col, yu, yl, (wa, wb) = _intervals(*_sorted_events(ca, cb))
    both = (wa > 0) & (wb > 0)
    n = _centres_below(yu[both], h) - _centres_below(yl[both], h)
    return float(n.sum()) * h**3


def _restrict(c: Crossings, cols: np.ndarray) -> Crossings:
    m = np.isin(c.col, cols, assume_unique=False)
    return Crossings(c.h, c.col[m], c.y[m], c.sign[m], c.face[m])


def _inside_fwn(
    points: np.ndarray, v: np.ndarray, f: np.ndarray, chunk: int = 1 << 20
) -> np.ndarray:
    import igl

    out = np.empty(len(points), bool)
    for s in range(0, len(points), chunk):
        q = np.ascontiguousarray(points[s : s + chunk])
        out[s : s + chunk] = igl.fast_winding_number(v, f, q) > 0.5
    return out


def intersection_volume_reference(va, fa, vb, fb, voxel: float = VOXEL) -> float:
    """Slow, obvious twin of `intersection_volume`: every lattice centre of the bounding-box
    overlap tested against both meshes with libigl's fast winding number (> 0.5)."""
    va, fa = _mesh(va, fa)
    vb, fb = _mesh(vb, fb)
    lo, hi = _overlap_window(va, vb)
    if np.any(lo > hi):
        return 0.0
    p = lattice_points(lo, hi, voxel)
    if len(p) == 0:
        return 0.0
    inside = _inside_fwn(p, va, fa)
    p = p[inside]
    inside_b = _inside_fwn(p, vb, fb)
    return float(inside_b.sum()) * _voxel(voxel) ** 3


def iou(inter: float, vol_a: float, vol_b: float) -> float:
    """IoU = V(A∩B) / (V(A) + V(B) - V(A∩B)) (docs/contracts.md, "Metrics"); 0 when the
    union is empty."""
    union = vol_a + vol_b - inter
    return float(inter / union) if union > 0 else 0.0


# ------------------------------------------------------------------ self-intersection
def interior_points(
    vertices, faces, voxel: float = VOXEL, min_winding: int = 1, return_winding: bool = False
):
    """(N, 3) lattice voxel centres where the mesh's winding number is >= min_winding
    (and their winding numbers (N,) when return_winding)."""
    v, f = _mesh(vertices, faces)
    h = _voxel(voxel)
    return _interior_from_crossings(column_crossings(v, f, h), min_winding, return_winding)


def _interior_from_crossings(c: Crossings, min_winding: int = 1, return_winding: bool = False):
    h = c.h
    empty = (np.zeros((0, 3)), np.zeros(0, np.int64))
    if c.col.size == 0:
        return empty if return_winding else empty[0]
    col, yu, yl, (w,) = _intervals(*_sorted_events(c))
    m = w >= min_winding
    col, w, ju, jl = col[m], w[m], _centres_below(yu[m], h), _centres_below(yl[m], h)
    n = ju - jl
    total = int(n.sum())
    if total == 0:
        return empty if return_winding else empty[0]
    check_lattice_memory(total, BYTES_PER_POINT, h, 3, "the interior points of this mesh")
    colr = np.repeat(col, n)
    j = np.repeat(jl, n) + (np.arange(total) - np.repeat(np.cumsum(n) - n, n))
    x, z = c.column_xz(colr)
    p = np.stack([x, (j + 0.5) * h, z], axis=1)
    return (p, np.repeat(w, n)) if return_winding else p


def _claimants(
    points: np.ndarray, v: np.ndarray, f: np.ndarray, face_group: np.ndarray, n_groups: int
) -> np.ndarray:
    """(N, G) generalized winding number of each face group's open sub-surface at the points."""
    import igl

    out = np.zeros((len(points), n_groups))
    if len(points) == 0:
        return out
    q = np.ascontiguousarray(points)
    for g in range(n_groups):
        sub = f[face_group == g]
        if len(sub):
            out[:, g] = igl.fast_winding_number(v, np.ascontiguousarray(sub), q)
    return out


def _non_adjacent(points, winding, v, f, face_group, adjacency) -> np.ndarray:
    """Mask of doubly covered points whose covering no single group, or adjacent pair of
    groups, explains: max over them of the summed group winding numbers < winding - 1/2."""
    if len(points) == 0:
        return np.zeros(0, bool)
    w = _claimants(points, v, f, face_group, adjacency.shape[0])
    i, j = np.nonzero(np.triu(adjacency, 1))
    explained = w.max(1)
    if len(i):
        explained = np.maximum(explained, (w[:, i] + w[:, j]).max(1))
    return explained < np.asarray(winding) - 0.5


def self_intersection_volume(
    vertices, faces, face_group, adjacency, voxel: float = VOXEL, crossings: Crossings | None = None
) -> float:
    """Self-intersection volume (m^3) of one posed body between non-adjacent parts.

    A voxel centre counts when (1) the skin covers it at least twice: the winding number w of
    the closed skin is >= 2 there (exact, by column crossings; a clean rest mesh has none),
    and (2) no single face group, and no adjacent pair of groups, explains that covering:
    with w_g the generalized winding number of group g's open sub-surface (the w_g sum to
    w), max(w_g, w_g + w_h for adjacent g, h) < w - 1/2. (2) discards overlaps inside one
    region (toes) and the folds of neighbouring regions (armpit, elbow, hip, knee), which are
    LBS artefacts of natural bending; what is left is e.g. a hand or forearm sunk into the
    torso, or one thigh through the other.

    vertices (V, 3); faces (F, 3) of one closed skin (leave out separate shells such as eyes);
    face_group (F,) ints in [0, G); adjacency (G, G) bool, symmetric, True on the diagonal.
    crossings: this mesh's `column_crossings` over its whole xz extent, if already computed.
    """
    v, f = _mesh(vertices, faces)
    h = _voxel(voxel)
    face_group, adjacency = _groups(face_group, adjacency, len(f))
    c = column_crossings(v, f, h) if crossings is None else crossings
    p, w = _interior_from_crossings(c, min_winding=2, return_winding=True)
    return float(_non_adjacent(p, w, v, f, face_group, adjacency).sum()) * h**3


def self_intersection_volume_reference(
    vertices, faces, face_group, adjacency, voxel: float = VOXEL
) -> float:
    """Slow twin: every lattice centre of the bounding box, winding number by libigl (>= 1.5)."""
    import igl

    v, f = _mesh(vertices, faces)
    h = _voxel(voxel)
    face_group, adjacency = _groups(face_group, adjacency, len(f))
    p = lattice_points(v.min(0), v.max(0), h)
    w = np.concatenate(
        [
            igl.fast_winding_number(v, f, np.ascontiguousarray(p[s : s + (1 << 20)]))
            for s in range(0, len(p), 1 << 20)
        ]
    )
    m = w > 1.5
    return float(_non_adjacent(p[m], np.rint(w[m]), v, f, face_group, adjacency).sum()) * h**3


def _groups(face_group, adjacency, n_faces: int):
    g = np.asarray(face_group, dtype=np.int64)
    a = np.asarray(adjacency, dtype=bool)
    if g.shape != (n_faces,):
        raise ValueError(f"face_group must be (F,) = ({n_faces},), got {g.shape}")
    if a.ndim != 2 or a.shape[0] != a.shape[1] or not np.array_equal(a, a.T):
        raise ValueError(f"adjacency must be a symmetric (G, G) bool matrix, got {a.shape}")
    if g.size and (g.min() < 0 or g.max() >= a.shape[0]):
        raise ValueError(f"face_group values must lie in [0, {a.shape[0]})")
    return g, a
