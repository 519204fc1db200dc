"""The voxel lattice of the collision metrics: column crossings, winding numbers, intervals.

All volumes live on one voxel lattice anchored at the world origin: voxel centres at
``((i + 0.5) h, (j + 0.5) h, (k + 0.5) h)`` with ``h = voxel`` (5 mm by default, the Inter
lattice of docs/contracts.md, "Metrics"). A centre is *inside* a mesh when the mesh's winding
number there is > 0.

The fast path never builds the 3D grid. For each lattice column (a vertical line at a voxel
centre's x, z) it finds every triangle the line crosses, with the crossing height and sign
(+1 where the triangle faces up, -1 where it faces down). For a closed mesh the winding
number at a height y is the sum of the signs above y, an exact integer: this *is* the winding
number, computed by signed ray crossings instead of solid angles. Sorting a column's
crossings gives intervals of constant winding number, and the voxel centres inside an
interval are counted in closed form. The work is proportional to the crossings (about two per
column a body covers), not to the voxels, so no culling is needed and nothing is
approximated: the count equals a dense grid of exact winding-number tests
(`intersection_volume_reference` in `gnochi_core.collision.metrics.volume` does that dense
grid with libigl's fast winding number, and tests check that the two agree).

Ties are broken by a symbolic perturbation of the column, ``(x, z) + (eps, eps**2)``, applied
through edge functions computed once per undirected edge (lower vertex index first), so two
triangles sharing an edge always agree on which side the column passes: a watertight mesh is
crossed exactly once per sheet, even where a column runs through an edge or a vertex.

Memory: the candidate (triangle, column) pairs of `column_crossings` grow as 1 / voxel², and
the interior points of the self-intersection as 1 / voxel³. Both counts are known before
anything is allocated; an estimate above `max_lattice_bytes()` (`MAX_LATTICE_GB`, 4 GB, or
``$GNOCHI_MAX_LATTICE_GB``) raises `LatticeTooLarge` with the estimate and the smallest voxel
that fits, instead of running the host out of memory.

Shapes: vertices (V, 3) metres, faces (F, 3) int, outward-oriented (the body asset's are).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from gnochi_core.util.arrays import cols_max, cols_min, rows_max, rows_min

__all__ = [
    "VOXEL",
    "Crossings",
    "column_crossings",
    "winding_numbers",
    "lattice_points",
    "LatticeTooLarge",
    "MAX_LATTICE_GB",
    "max_lattice_bytes",
    "check_lattice_memory",
]

#: Default voxel edge (m): the 5 mm Inter lattice of docs/contracts.md (finer is allowed).
VOXEL = 0.005

#: Memory one lattice computation may use (GB, 1e9 bytes); ``$GNOCHI_MAX_LATTICE_GB`` overrides.
MAX_LATTICE_GB = 4.0
LATTICE_GB_ENV = "GNOCHI_MAX_LATTICE_GB"
#: Peak bytes per candidate (triangle, column) pair in `column_crossings`, measured on the open
#: body (245 at 0.7 mm, falling towards it from 818 at 5 mm, where fixed costs dominate).
BYTES_PER_CANDIDATE = 256
#: Peak bytes per interior point of the self-intersection (its coordinates, winding number,
#: and the per-group generalized winding numbers and sums it is tested with).
BYTES_PER_POINT = 512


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


# ------------------------------------------------------------------------------ memory
class LatticeTooLarge(ValueError):
    """A lattice computation would need more memory than `max_lattice_bytes()`.

    needed, limit: bytes; voxel: the voxel asked for (m); min_voxel: the smallest voxel whose
    estimate fits the limit (m)."""

    def __init__(self, needed: float, limit: float, voxel: float, min_voxel: float, what: str):
        self.needed, self.limit, self.voxel, self.min_voxel = needed, limit, voxel, min_voxel
        super().__init__(
            f"{what} on a {voxel * 1000:g} mm voxel lattice needs about {needed / 1e9:.1f} GB "
            f"of memory, over the {limit / 1e9:g} GB limit (${LATTICE_GB_ENV}); the smallest "
            f"voxel that fits is about {min_voxel * 1000:.3g} mm"
        )


def max_lattice_bytes() -> float:
    """The memory limit of one lattice computation in bytes (`MAX_LATTICE_GB` or the env)."""
    text = os.environ.get(LATTICE_GB_ENV, "").strip()
    if not text:
        return MAX_LATTICE_GB * 1e9
    try:
        gb = float(text)
    except ValueError:
        gb = float("nan")
    if not (gb > 0 and math.isfinite(gb)):
        raise ValueError(f"${LATTICE_GB_ENV} must be a positive number of GB, got {text!r}")
    return gb * 1e9


def _round_up(x: float) -> float:
    """x rounded up to 3 significant digits (a voxel to suggest)."""
    if x <= 0:
        return x
    e = math.floor(math.log10(x)) - 2
    return math.ceil(x / 10.0**e - 1e-9) * 10.0**e


def check_lattice_memory(count: float, per_item: float, voxel: float, power: int, what: str):
    """Raise `LatticeTooLarge` when count * per_item bytes exceed the limit. count scales as
    1 / voxel**power (2: columns, 3: voxels), which gives the smallest voxel that fits."""
    needed, limit = float(count) * per_item, max_lattice_bytes()
    if needed > limit:
        min_voxel = _round_up(voxel * (needed / limit) ** (1.0 / power))
        raise LatticeTooLarge(needed, limit, voxel, min_voxel, what)


def _candidate_count(x0, x1, z0, z1, window, h: float) -> float:
    """Candidate (triangle, column) pairs of triangles with xz bounds [x0, x1] x [z0, z1]."""
    i0, k0, ni, nk = window
    ci = np.minimum(np.floor(x1 / h - 0.5), i0 + ni - 1) - np.maximum(np.ceil(x0 / h - 0.5), i0)
    ck = np.minimum(np.floor(z1 / h - 0.5), k0 + nk - 1) - np.maximum(np.ceil(z0 / h - 0.5), k0)
    return float((np.maximum(ci + 1, 0) * np.maximum(ck + 1, 0)).sum())


def _too_many_candidates(fx, fz, lo_xz, hi_xz, h: float, count: float) -> LatticeTooLarge:
    """The error for `count` candidates on voxel h; the smallest voxel that fits is found by
    bisection on the exact candidate count."""
    bounds = rows_min(fx), rows_max(fx), rows_min(fz), rows_max(fz)
    limit = max_lattice_bytes()

    def need(v: float) -> float:
        return _candidate_count(*bounds, _window(lo_xz, hi_xz, v), v) * BYTES_PER_CANDIDATE

    needed = count * BYTES_PER_CANDIDATE
    lo, hi = h, h * math.sqrt(needed / limit) * 2.0  # the count falls about as 1 / h^2
    while need(hi) > limit:
        hi *= 2.0
    for _ in range(40):
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if need(mid) <= limit else (mid, hi)
    return LatticeTooLarge(needed, limit, h, _round_up(hi), "this mesh's lattice crossings")


def column_crossings(vertices, faces, voxel: float = VOXEL, window=None) -> Crossings:
    """Every crossing of the mesh with the vertical lattice lines of a window.

    window: ((x_lo, z_lo), (x_hi, z_hi)) metres, or None for the mesh's own xz bounds.
    """
    v, f = _mesh(vertices, faces)
    h = _voxel(voxel)
    if window is None:
        window = (cols_min(v[:, [0, 2]]), cols_max(v[:, [0, 2]]))
    i0, k0, ni, nk = _window(np.asarray(window[0], float), np.asarray(window[1], float), h)
    empty = Crossings(
        h, np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int8), np.zeros(0, np.int64)
    )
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
    total = float(cnt.sum())
    if total * BYTES_PER_CANDIDATE > max_lattice_bytes():  # refuse before allocating
        lo_xz, hi_xz = (np.asarray(w, float) for w in window)
        raise _too_many_candidates(fx, fz, lo_xz, hi_xz, h, total)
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
    near = (
        (fx1 >= p[:, 0].min())
        & (fx0 <= p[:, 0].max())
        & (fz1 >= p[:, 2].min())
        & (fz0 <= p[:, 2].max())
    )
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
        d[lo : lo + c.col.size] = c.sign
        winds.append(np.cumsum(d[order]))
    return col, y, winds


def _intervals(col, y, winds):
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
