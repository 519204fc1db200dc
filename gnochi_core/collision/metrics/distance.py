"""Minimum surface distance between two posed meshes (negative when they intersect).

`min_surface_distance` is the vertex-to-surface distance both ways, or minus the deepest
penetration of a vertex of either mesh into the other. Inside tests are exact winding
numbers (`gnochi_core.collision.metrics.lattice.winding_numbers`), computed only where the
answer can change; distances are libigl's AABB-tree point-to-triangle distances over the
faces that can hold the closest point. `min_surface_distance_reference` is the slow twin.

Shapes: vertices (V, 3) metres, faces (F, 3) int, outward-oriented (the body asset's are).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from gnochi_core.collision.metrics.lattice import _mesh, winding_numbers
from gnochi_core.util.arrays import cols_max, cols_min, in_box, row_norms

__all__ = [
    "min_surface_distance",
    "min_surface_distance_reference",
    "min_vertex_surface_distance",
    "longest_edge_at",
]


def _signed_distance(points: np.ndarray, v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Signed distance (m, negative inside) of points to a closed mesh, sign by libigl's exact
    winding number. (Its FAST_WINDING_NUMBER variant returns magnitudes up to 0.2 mm off
    |p - closest point|, so the reference does not use it.)"""
    import igl

    if len(points) == 0:
        return np.zeros(0)
    s = igl.signed_distance(
        np.ascontiguousarray(points), v, f, igl.SIGNED_DISTANCE_TYPE_WINDING_NUMBER
    )[0]
    return np.asarray(s, dtype=np.float64)


def _unsigned_distance(points: np.ndarray, v: np.ndarray, f: np.ndarray) -> np.ndarray:
    import igl

    if len(points) == 0:
        return np.zeros(0)
    tree = igl.AABB()
    tree.init(v, f)
    d2 = tree.squared_distance(v, f, np.ascontiguousarray(points))[0]
    return np.sqrt(np.maximum(np.asarray(d2, dtype=np.float64), 0.0))


def min_vertex_surface_distance(
    points, v, f, bound: float = 0.05, *, tree=None, nearest=None, radius: float | None = None
) -> float:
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
        coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)), directed=False
    )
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
        return -max(
            float(_unsigned_distance(s.p[s.inside], o.v, o.f).max())
            for s, o in ways
            if s.inside.any()
        )
    return min(
        min_vertex_surface_distance(s.p, o.v, o.f, s.bound, tree=o.tree, radius=o.r, nearest=s.d)
        for s, o in ways
    )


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
