"""Intersection volume, IoU, min surface distance and self-intersection of posed meshes.

All volumes live on one voxel lattice anchored at the world origin: voxel centres at
``((i + 0.5) h, (j + 0.5) h, (k + 0.5) h)`` with ``h = voxel`` (5 mm by default, DESIGN.md's
"<= 5 mm"). A centre is *inside* a mesh when the mesh's winding number there is > 0.

The fast path never builds the 3D grid. For each lattice column (a vertical line at a voxel
centre's x, z) it finds every triangle the line crosses, with the crossing height and sign
(+1 where the triangle faces up, -1 where it faces down). For a closed mesh the winding
number at a height y is the sum of the signs above y, an exact integer: this *is* the winding
number, computed by signed ray crossings instead of solid angles. Sorting a column's
crossings gives intervals of constant winding number, and the voxel centres inside an
interval are counted in closed form. The work is proportional to the crossings (about two per
column a body covers), not to the voxels, so no culling is needed and nothing is
approximated: the count equals a dense grid of exact winding-number tests
(`intersection_volume_reference` does that dense grid with libigl's fast winding number, and
tests check that the two agree).

Ties are broken by a symbolic perturbation of the column, ``(x, z) + (eps, eps**2)``, applied
through edge functions computed once per undirected edge (lower vertex index first), so two
triangles sharing an edge always agree on which side the column passes: a watertight mesh is
crossed exactly once per sheet, even where a column runs through an edge or a vertex.

Shapes: vertices (V, 3) metres, faces (F, 3) int, outward-oriented (the body asset's are).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from gnochi_core.util import cols_max, cols_min, in_box, row_norms, rows_max, rows_min

__all__ = [
    "VOXEL", "Crossings", "mesh_volume", "column_crossings", "winding_numbers",
    "intersection_volume_crossings",
    "intersection_volume", "intersection_volume_reference", "iou", "min_surface_distance",
    "min_surface_distance_reference", "self_intersection_volume",
    "self_intersection_volume_reference", "lattice_points", "interior_points",
]  # fmt: skip

#: Default voxel edge (m): DESIGN.md asks for a grid of <= 5 mm.
VOXEL = 0.005


def _mesh(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must be (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must be (F, 3), got {f.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError("vertices contain NaN or inf")
    return v, f


def _voxel(voxel: float) -> float:
    h = float(voxel)
    if not (h > 0 and np.isfinite(h)):
        raise ValueError(f"voxel must be a positive length in metres, got {voxel!r}")
    return h


def mesh_volume(vertices, faces) -> float:
    """Enclosed volume (m^3) of a closed, outward-oriented mesh by the divergence theorem.

    Exact for the mesh (it integrates the winding number, so a self-overlapping posed mesh
    counts its doubly covered volume twice)."""
    v, f = _mesh(vertices, faces)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    o = v.mean(0)  # centre first: keeps the triple products well conditioned
    return float(np.einsum("ij,ij->", a - o, np.cross(b - o, c - o)) / 6.0)


# --------------------------------------------------------------------------- crossings
_KEY_OFF = 1 << 20  # lattice column keys: (i + OFF) * 2^21 + (k + OFF), |i|, |k| < 2^20


def _column_key(i: np.ndarray, k: np.ndarray) -> np.ndarray:
    return ((i + _KEY_OFF) << 21) + (k + _KEY_OFF)


@dataclass(frozen=True)
class Crossings:
    """Where a mesh crosses the vertical lattice lines (voxel edge h).

    col (M,) int64 global column keys (`column_xz` decodes them), y (M,) float64 crossing
    heights, sign (M,) int8 (+1 up-facing, -1 down-facing), face (M,) int64 the triangle.
    Crossings of two meshes on the same h can be merged (`intersection_volume_crossings`).
    """

    h: float
    col: np.ndarray
    y: np.ndarray
    sign: np.ndarray
    face: np.ndarray

    def column_xz(self, col: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centre coordinates (x, z) of column keys."""
        i = (col >> 21) - _KEY_OFF
        k = (col & ((1 << 21) - 1)) - _KEY_OFF
        return (i + 0.5) * self.h, (k + 0.5) * self.h


def _window(lo_xz, hi_xz, h: float) -> tuple[int, int, int, int]:
    """Columns whose centres lie in the closed rectangle [lo, hi] (x, z)."""
    i0 = int(np.ceil(lo_xz[0] / h - 0.5))
    i1 = int(np.floor(hi_xz[0] / h - 0.5))
    k0 = int(np.ceil(lo_xz[1] / h - 0.5))
    k1 = int(np.floor(hi_xz[1] / h - 0.5))
    return i0, k0, max(i1 - i0 + 1, 0), max(k1 - k0 + 1, 0)


def _vertical_hits(v: np.ndarray, ft: np.ndarray, px: np.ndarray, pz: np.ndarray):
    """Which triangles ft (N, 3) the vertical lines through (px, pz) (N,) cross.

    Returns (hit mask (N,), crossing heights (H,), signs (H,) int8: +1 where the triangle
    faces up). Edge functions are computed on undirected edges (lower vertex index first) so
    neighbours agree bit for bit, and an exact zero takes the sign of the symbolic
    perturbation (x, z) + (eps, eps^2): every sheet of a watertight mesh is crossed once."""
    X, Y, Z = v[:, 0], v[:, 1], v[:, 2]
    e_val, e_sgn = [], []
    for a_, b_ in ((0, 1), (1, 2), (2, 0)):
        u, w = ft[:, a_], ft[:, b_]
        flip = u > w
        lo, hi = np.where(flip, w, u), np.where(flip, u, w)
        dx, dz = X[hi] - X[lo], Z[hi] - Z[lo]
        e = dx * (pz - Z[lo]) - dz * (px - X[lo])
        # the derivative of e along (eps, eps^2): -dz first, then dx
        tie = np.where(dz != 0, -np.sign(dz), np.sign(dx))
        s = np.where(e != 0, np.sign(e), tie)
        d = np.where(flip, -1.0, 1.0)
        e_val.append(e * d)
        e_sgn.append(s * d)
    s0, s1, s2 = e_sgn
    hit = (s0 == s1) & (s1 == s2) & (s0 != 0)
    e_ab, e_bc, e_ca = (e[hit] for e in e_val)
    area2 = e_ab + e_bc + e_ca
    ok = area2 != 0  # only a degenerate (zero-area) projection: never crossed after perturbing
    hit[np.flatnonzero(hit)[~ok]] = False
    ft, e_ab, e_bc, e_ca, area2 = ft[hit], e_ab[ok], e_bc[ok], e_ca[ok], area2[ok]
    # barycentric weight of a vertex = edge function of the opposite edge / twice the area
    y = (e_bc * Y[ft[:, 0]] + e_ca * Y[ft[:, 1]] + e_ab * Y[ft[:, 2]]) / area2
    # all edge functions > 0: counter-clockwise in (x, z), i.e. the normal points down
    sign = np.where(s0[hit] > 0, -1, 1).astype(np.int8)
    return hit, y, sign


def column_crossings(vertices, faces, voxel: float = VOXEL, window=None) -> Crossings:
    """Every crossing of the mesh with the vertical lattice lines of a window.

    window: ((x_lo, z_lo), (x_hi, z_hi)) metres, or None for the mesh's own xz bounds.
    """
    v, f = _mesh(vertices, faces)
    h = _voxel(voxel)
    if window is None:
        window = (cols_min(v[:, [0, 2]]), cols_max(v[:, [0, 2]]))
    i0, k0, ni, nk = _window(np.asarray(window[0], float), np.asarray(window[1], float), h)
    empty = Crossings(h, np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int8),
                      np.zeros(0, np.int64))  # fmt: skip
    if ni == 0 or nk == 0 or len(f) == 0:
        return empty
    fx, fz = v[f, 0], v[f, 2]
    # 1. The columns each triangle's xz bounding box holds, clipped to the window.
    ci0 = np.maximum(np.ceil(rows_min(fx) / h - 0.5).astype(np.int64), i0)
    ci1 = np.minimum(np.floor(rows_max(fx) / h - 0.5).astype(np.int64), i0 + ni - 1)
    ck0 = np.maximum(np.ceil(rows_min(fz) / h - 0.5).astype(np.int64), k0)
    ck1 = np.minimum(np.floor(rows_max(fz) / h - 0.5).astype(np.int64), k0 + nk - 1)
    cni, cnk = ci1 - ci0 + 1, ck1 - ck0 + 1
    cnt = np.where((cni > 0) & (cnk > 0), cni * cnk, 0)
    keep = np.flatnonzero(cnt)
    if keep.size == 0:
        return empty
    cnt = cnt[keep]
    # 2. One candidate (triangle, column) per box cell.
    tri = np.repeat(keep, cnt)
    start = np.repeat(np.cumsum(cnt) - cnt, cnt)
    off = np.arange(tri.size, dtype=np.int64) - start
    w = cnk[tri]
    ci = ci0[tri] + off // w
    ck = ck0[tri] + off % w
    px, pz = (ci + 0.5) * h, (ck + 0.5) * h
    hit, y, sign = _vertical_hits(v, f[tri], px, pz)
    return Crossings(h, _column_key(ci[hit], ck[hit]), y, sign, tri[hit])


def winding_numbers(points, vertices, faces, cell: float = 0.01) -> np.ndarray:
    """Exact winding numbers (N,) int of a closed mesh at arbitrary points, by signed crossings
    of the upward ray from each point (the same tie rule as the lattice columns).

    Triangles and points are binned on an xz grid of `cell` metres; only pairs sharing a bin
    are tested."""
    v, f = _mesh(vertices, faces)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(p), np.int64)
    if len(p) == 0 or len(f) == 0:
        return out
    c = _voxel(cell)
    fx, fz = v[f, 0], v[f, 2]
    # only triangles over the points' xz box can be crossed by their rays
    fx0, fx1, fz0, fz1 = rows_min(fx), rows_max(fx), rows_min(fz), rows_max(fz)
    near = ((fx1 >= p[:, 0].min()) & (fx0 <= p[:, 0].max())
            & (fz1 >= p[:, 2].min()) & (fz0 <= p[:, 2].max()))  # fmt: skip
    if not near.all():
        f, fx, fz = f[near], fx[near], fz[near]
        fx0, fx1, fz0, fz1 = fx0[near], fx1[near], fz0[near], fz1[near]
        if len(f) == 0:
            return out
    lo = np.minimum(fx.min(), p[:, 0].min()), np.minimum(fz.min(), p[:, 2].min())
    bi0 = np.floor((fx0 - lo[0]) / c).astype(np.int64)
    bi1 = np.floor((fx1 - lo[0]) / c).astype(np.int64)
    bk0 = np.floor((fz0 - lo[1]) / c).astype(np.int64)
    bk1 = np.floor((fz1 - lo[1]) / c).astype(np.int64)
    pi = np.floor((p[:, 0] - lo[0]) / c).astype(np.int64)
    pk = np.floor((p[:, 2] - lo[1]) / c).astype(np.int64)
    nk = int(max(bk1.max(), pk.max())) + 1
    # 1. (bin, triangle) entries, sorted by bin
    cnk = bk1 - bk0 + 1
    cnt = (bi1 - bi0 + 1) * cnk
    tri = np.repeat(np.arange(len(f)), cnt)
    off = np.arange(tri.size) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    tbin = (bi0[tri] + off // cnk[tri]) * nk + bk0[tri] + off % cnk[tri]
    order = np.argsort(tbin, kind="stable")
    tbin, tri = tbin[order], tri[order]
    # 2. every (point, triangle) pair of a bin
    pbin = pi * nk + pk
    first = np.searchsorted(tbin, pbin, "left")
    n = np.searchsorted(tbin, pbin, "right") - first
    pt = np.repeat(np.arange(len(p)), n)
    ti = tri[np.repeat(first, n) + np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)]
    hit, y, sign = _vertical_hits(v, f[ti], p[pt, 0], p[pt, 2])
    above = y > p[pt[hit], 1]
    np.add.at(out, pt[hit][above], sign[above].astype(np.int64))
    return out


def _centres_below(y: np.ndarray, h: float) -> np.ndarray:
    """Number-line index: lattice centres (j + 0.5) h with j < result lie below y."""
    return np.ceil(y / h - 0.5).astype(np.int64)


def _sorted_events(*crossings: Crossings):
    """Merge crossings of several meshes (same window) sorted by column, then top to bottom.

    Returns col, y, and one running winding number per mesh *below* each event (the value on
    the interval from this event down to the next one in the column)."""
    col = np.concatenate([c.col for c in crossings])
    y = np.concatenate([c.y for c in crossings])
    order = np.lexsort((-y, col))
    col, y = col[order], y[order]
    winds = []
    for m, c in enumerate(crossings):
        d = np.zeros(col.size, np.int64)
        lo = sum(x.col.size for x in crossings[:m])
        d[lo:lo + c.col.size] = c.sign
        winds.append(np.cumsum(d[order]))
    return col, y, winds


def _intervals(col, y, winds, h):
    """Per interval between consecutive events of one column: (col, upper y, lower y, winds)."""
    same = col[1:] == col[:-1]
    if col.size:
        for w in winds:  # a closed mesh's crossings sum to zero along every column
            last = np.append(~same, True)
            if np.any(w[last] != 0):
                raise ValueError(
                    "mesh is not closed: a lattice column crosses it an odd or unbalanced number "
                    "of times; volumes need a watertight, consistently oriented mesh"
                )
    idx = np.flatnonzero(same)
    return col[idx], y[idx], y[idx + 1], [w[idx] for w in winds]


def _overlap_window(va: np.ndarray, vb: np.ndarray):
    lo = np.maximum(cols_min(va), cols_min(vb))
    hi = np.minimum(cols_max(va), cols_max(vb))
    return lo, hi


def intersection_volume(va, fa, vb, fb, voxel: float = VOXEL) -> float:
    """V(A ∩ B) in m^3: voxel centres where both winding numbers are > 0, times voxel^3.

    va, vb: (V, 3) posed vertices; fa, fb: (F, 3) faces. Exact lattice count (see the module
    docstring); only columns over the two meshes' xz bounding-box overlap are visited."""
    va, fa = _mesh(va, fa)
    vb, fb = _mesh(vb, fb)
    h = _voxel(voxel)
    lo, hi = _overlap_window(va, vb)
    if np.any(lo > hi):
        return 0.0
    win = (lo[[0, 2]], hi[[0, 2]])
    return intersection_volume_crossings(column_crossings(va, fa, h, win),
                                         column_crossings(vb, fb, h, win))  # fmt: skip


def intersection_volume_crossings(ca: Crossings, cb: Crossings) -> float:
    """V(A ∩ B) in m^3 from the two meshes' crossings (same voxel; any windows)."""
    if ca.h != cb.h:
        raise ValueError(f"crossings on different lattices: {ca.h} and {cb.h}")
    h = ca.h
    if ca.col.size == 0 or cb.col.size == 0:
        return 0.0
    common = np.intersect1d(ca.col, cb.col)
    ca, cb = (_restrict(c, common) for c in (ca, cb))
    col, yu, yl, (wa, wb) = _intervals(*_sorted_events(ca, cb), h)
    both = (wa > 0) & (wb > 0)
    n = _centres_below(yu[both], h) - _centres_below(yl[both], h)
    return float(n.sum()) * h**3


def _restrict(c: Crossings, cols: np.ndarray) -> Crossings:
    m = np.isin(c.col, cols, assume_unique=False)
    return Crossings(c.h, c.col[m], c.y[m], c.sign[m], c.face[m])


def lattice_points(lo, hi, voxel: float = VOXEL) -> np.ndarray:
    """(N, 3) lattice voxel centres inside the closed box [lo, hi] (x-major, then y, then z)."""
    h = _voxel(voxel)
    axes = []
    for a in range(3):
        j0 = int(np.ceil(lo[a] / h - 0.5))
        j1 = int(np.floor(hi[a] / h - 0.5))
        axes.append((np.arange(j0, j1 + 1) + 0.5) * h)
    g = np.meshgrid(*axes, indexing="ij")
    return np.stack([x.reshape(-1) for x in g], axis=1)


def _inside_fwn(points: np.ndarray, v: np.ndarray, f: np.ndarray, chunk: int = 1 << 20) -> np.ndarray:
    import igl

    out = np.empty(len(points), bool)
    for s in range(0, len(points), chunk):
        q = np.ascontiguousarray(points[s:s + chunk])
        out[s:s + chunk] = igl.fast_winding_number(v, f, q) > 0.5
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
    """IoU = V(A∩B) / (V(A) + V(B) - V(A∩B)) (DESIGN.md); 0 when the union is empty."""
    union = vol_a + vol_b - inter
    return float(inter / union) if union > 0 else 0.0


# ---------------------------------------------------------------------- min distance
def _signed_distance(points: np.ndarray, v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Signed distance (m, negative inside) of points to a closed mesh, sign by libigl's exact
    winding number. (Its FAST_WINDING_NUMBER variant returns magnitudes up to 0.2 mm off
    |p - closest point|, so the reference does not use it.)"""
    import igl

    if len(points) == 0:
        return np.zeros(0)
    s = igl.signed_distance(np.ascontiguousarray(points), v, f,
                            igl.SIGNED_DISTANCE_TYPE_WINDING_NUMBER)[0]  # fmt: skip
    return np.asarray(s, dtype=np.float64)


def _unsigned_distance(points: np.ndarray, v: np.ndarray, f: np.ndarray) -> np.ndarray:
    import igl

    if len(points) == 0:
        return np.zeros(0)
    tree = igl.AABB()
    tree.init(v, f)
    d2 = tree.squared_distance(v, f, np.ascontiguousarray(points))[0]
    return np.sqrt(np.maximum(np.asarray(d2, dtype=np.float64), 0.0))


def min_vertex_surface_distance(points, v, f, bound: float = 0.05, *, tree=None,
                                nearest=None, radius: float | None = None) -> float:
    """min over `points` of the exact unsigned distance to the surface (v, f) (m).

    The same value as ``_unsigned_distance(points, v, f).min()``, found on a small part of
    the mesh. The nearest vertex of the mesh bounds it from above (U). A point whose nearest
    vertex is farther than U + r (r: the longest edge at any vertex) is farther than U from
    every face, so it cannot be the minimiser; and the minimiser's closest point lies on a
    face with a vertex within U + r of it. The AABB tree is built over those faces only.
    bound: nearest-vertex searches stop there first (the answer does not depend on it).
    tree, nearest, radius: a caller's cKDTree over the used vertices of (v, f), the points'
    distances to its nearest vertex (exact up to `bound`, inf beyond) and r, when it has them."""
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0 or len(f) == 0:
        return float("inf")
    tree = cKDTree(v[np.unique(f)]) if tree is None else tree
    dvv = nearest
    if dvv is None:
        dvv, _ = tree.query(p, k=1, distance_upper_bound=bound)  # far points cost little
    if not np.isfinite(dvv).any():
        dvv, _ = tree.query(p, k=1)
        bound = np.inf
    r = float(longest_edge_at(v, f).max()) if radius is None else float(radius)
    reach = float(dvv.min()) + r
    if reach > bound:  # a point beyond the first search may still be a candidate
        dvv, _ = tree.query(p, k=1, distance_upper_bound=np.nextafter(reach, np.inf))
    cand = p[dvv <= reach]
    # the mesh vertices within reach of a candidate (those outside its box grown by reach
    # cannot be), and the faces around them
    lo, hi = cols_min(cand) - reach, cols_max(cand) + reach
    boxed = np.flatnonzero(in_box(v, lo, hi))
    dvc, _ = cKDTree(cand).query(v[boxed], k=1, distance_upper_bound=reach)
    near = np.zeros(len(v), bool)
    near[boxed[np.isfinite(dvc)]] = True
    sub = f[near[f].any(1)]
    return float(_unsigned_distance(cand, v, sub).min())


_GRAPHS: dict = {}


@dataclass(frozen=True)
class _Graph:
    """A face array's topology: its used vertices, unique edges as index pairs into them, and
    each used vertex's edges (``inc[start[i]:start[i + 1]]``)."""

    used: np.ndarray
    edges: np.ndarray
    inc: np.ndarray
    start: np.ndarray


def _mesh_graph(f: np.ndarray) -> _Graph:
    """`_Graph` of a face array, cached by its content (the body's topology is the same on
    every call)."""
    key = (f.shape, zlib.crc32(f.tobytes()))
    if key not in _GRAPHS:
        used, inv = np.unique(f, return_inverse=True)
        g = inv.reshape(f.shape).astype(np.int64)
        e = np.sort(np.concatenate([g[:, [0, 1]], g[:, [1, 2]], g[:, [2, 0]]]), axis=1)
        code = np.unique(e[:, 0] * len(used) + e[:, 1])
        ep = np.stack([code // len(used), code % len(used)], axis=1)
        ends = np.concatenate([ep[:, 0], ep[:, 1]])
        order = np.argsort(ends, kind="stable")
        inc = np.concatenate([np.arange(len(ep))] * 2)[order]
        start = np.searchsorted(ends[order], np.arange(len(used)))
        if len(_GRAPHS) > 8:
            _GRAPHS.clear()
        _GRAPHS[key] = _Graph(used, ep, inc, start)
    return _GRAPHS[key]


def longest_edge_at(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(V,) the longest edge at each vertex (0 where no face uses it): every point of its
    faces lies this close to it."""
    gr = _mesh_graph(np.ascontiguousarray(f, dtype=np.int64))
    p = v[gr.used]
    elen = row_norms(p[gr.edges[:, 0]] - p[gr.edges[:, 1]])
    r = np.zeros(len(v))
    r[gr.used] = np.maximum.reduceat(elen[gr.inc], gr.start)  # every used vertex has edges
    return r


@dataclass
class _Side:
    """One mesh of a pair, against the other: its used vertices p, the exact inside mask of
    p in the other mesh and the nearest other-vertex distances d (exact up to `bound`, inf
    beyond)."""

    v: np.ndarray
    f: np.ndarray
    p: np.ndarray
    tree: object  # cKDTree over p
    r: float  # the longest edge
    inside: np.ndarray | None = None
    d: np.ndarray | None = None
    bound: float = 0.0


def _pair_sides(va, fa, vb, fb, margin: float) -> tuple[_Side, _Side]:
    """Both sides of a pair with their inside masks and distances (`_inside_other`)."""
    from scipy.spatial import cKDTree

    sides = []
    for v, f in ((va, fa), (vb, fb)):
        gr = _mesh_graph(f)
        p, ep = v[gr.used], gr.edges
        elen = row_norms(p[ep[:, 0]] - p[ep[:, 1]])
        sides.append((_Side(v, f, p, cKDTree(p), float(elen.max())), ep, elen))
    for (s, ep, elen), (o, _, _) in ((sides[0], sides[1]), (sides[1], sides[0])):
        s.inside, s.d, s.bound = _inside_other(s.p, ep, elen, o, margin)
    return sides[0][0], sides[1][0]


def _inside_other(p, ep, elen, o: _Side, margin: float):
    """(mask of the points p inside the other mesh o, their nearest-vertex distances to it
    (exact up to the returned bound, inf beyond), that bound).

    p: the used vertices of a mesh whose edges (index pairs into p) are `ep`, of lengths
    `elen`. A winding number is computed only for a point near the other surface, and for
    one point of each connected piece of the rest: the other surface is at least ``d - r_o``
    from a point whose nearest other vertex is d away (every point of a face is within r_o,
    its longest edge, of its vertices), so an edge shorter than that from one of its ends
    cannot cross it, and both ends are inside or both outside. Exact: the same mask as
    winding numbers of every point."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(p)
    # d is exact up to `bound`, inf beyond: far enough for the edge test, and for the
    # candidates of `min_vertex_surface_distance` (within the nearest vertex + o.r) in contact
    bound = max(o.r + float(elen.max()), margin)
    lo, hi = cols_min(o.v) - bound, cols_max(o.v) + bound
    boxed = in_box(p, lo, hi)  # the others are farther than bound, and cannot be inside
    d = np.full(n, np.inf)
    if boxed.any():
        d[boxed], _ = o.tree.query(p[boxed], k=1, distance_upper_bound=bound)
    clear = d - o.r  # a lower bound on the distance to the other surface
    safe = (clear[ep[:, 0]] > elen) | (clear[ep[:, 1]] > elen)
    e = ep[safe]
    ncomp, label = connected_components(
        coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)), directed=False)
    # one representative per piece; a piece with a point outside the box is outside
    first = np.zeros(ncomp, np.int64)
    first[label] = np.arange(n)  # some point of each piece
    out_piece = np.zeros(ncomp, bool)
    out_piece[label[~boxed]] = True
    test = first[~out_piece]
    inside_piece = np.zeros(ncomp, bool)
    if len(test):
        inside_piece[label[test]] = winding_numbers(p[test], o.v, o.f) > 0
    return inside_piece[label], d, bound


def _sides_distance(a: _Side, b: _Side) -> float:
    """`min_surface_distance` from the two sides."""
    ways = ((a, b), (b, a))
    if a.inside.any() or b.inside.any():
        return -max(float(_unsigned_distance(s.p[s.inside], o.v, o.f).max()) for s, o in ways
                    if s.inside.any())  # fmt: skip
    return min(min_vertex_surface_distance(s.p, o.v, o.f, s.bound, tree=o.tree, radius=o.r,
                                           nearest=s.d)
               for s, o in ways)  # fmt: skip


def min_surface_distance(va, fa, vb, fb, margin: float = 0.05) -> float:
    """Smallest surface-to-surface distance (m) between meshes A and B; negative when they
    intersect: then it is minus the deepest penetration of a vertex of either mesh into the
    other (the signed distance of A's vertices to B and of B's to A, minimised).

    Apart, it is the vertex-to-surface distance both ways: an upper bound on the true surface
    distance that misses only edge-edge closest pairs (sub-millimetre on the 1 cm body mesh).
    Inside tests are exact winding numbers (`winding_numbers`), computed only where the
    answer can change (`_inside_other`); distances are libigl's AABB-tree point-to-triangle
    distances, over the faces that can hold the closest point (`min_vertex_surface_distance`).
    The same value as `min_surface_distance_reference`."""
    va, fa = _mesh(va, fa)
    vb, fb = _mesh(vb, fb)
    return _sides_distance(*_pair_sides(va, fa, vb, fb, margin))


def min_surface_distance_reference(va, fa, vb, fb) -> float:
    """Slow twin of `min_surface_distance`: libigl's signed distance (sign by winding number)
    of every vertex both ways, no culling."""
    va, fa = _mesh(va, fa)
    vb, fb = _mesh(vb, fb)
    return float(min(_signed_distance(va, vb, fb).min(), _signed_distance(vb, va, fa).min()))


# ------------------------------------------------------------------ self-intersection
def interior_points(vertices, faces, voxel: float = VOXEL, min_winding: int = 1,
                    return_winding: bool = False):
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
    col, yu, yl, (w,) = _intervals(*_sorted_events(c), h)
    m = w >= min_winding
    col, w, ju, jl = col[m], w[m], _centres_below(yu[m], h), _centres_below(yl[m], h)
    n = ju - jl
    total = int(n.sum())
    if total == 0:
        return empty if return_winding else empty[0]
    colr = np.repeat(col, n)
    j = np.repeat(jl, n) + (np.arange(total) - np.repeat(np.cumsum(n) - n, n))
    x, z = c.column_xz(colr)
    p = np.stack([x, (j + 0.5) * h, z], axis=1)
    return (p, np.repeat(w, n)) if return_winding else p


def _claimants(points: np.ndarray, v: np.ndarray, f: np.ndarray, face_group: np.ndarray,
               n_groups: int) -> np.ndarray:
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


def self_intersection_volume(vertices, faces, face_group, adjacency, voxel: float = VOXEL,
                             crossings: Crossings | None = None) -> float:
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


def self_intersection_volume_reference(vertices, faces, face_group, adjacency,
                                       voxel: float = VOXEL) -> float:
    """Slow twin: every lattice centre of the bounding box, winding number by libigl (>= 1.5)."""
    import igl

    v, f = _mesh(vertices, faces)
    h = _voxel(voxel)
    face_group, adjacency = _groups(face_group, adjacency, len(f))
    p = lattice_points(v.min(0), v.max(0), h)
    w = np.concatenate([igl.fast_winding_number(v, f, np.ascontiguousarray(p[s:s + (1 << 20)]))
                        for s in range(0, len(p), 1 << 20)])  # fmt: skip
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
