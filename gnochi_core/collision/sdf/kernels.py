"""Array kernels of `collision.sdf.fast` (numpy only): grid lookups and closest points on triangles.

``o`` is a `PartSDF` and ``part`` one of its `_Part` records (for `trilinear` also a
`_PartRows` of per-point fields, one part per point); everything else is plain arrays
(float32 points (n, 3), int32 face ids (n,)).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "face_at",
    "trilinear",
    "closest_on_triangles",
    "nearest_edge",
    "vertex_fans",
    "face_adjacency",
    "cross",
    "apply_inverse",
]


def face_at(o, part, q: np.ndarray) -> np.ndarray:
    """Closest-face code of the nearest node of local points q (n, 3): f, or -1-f where face f
    moves rigidly with the part (points outside the box take the nearest boundary node)."""
    c = (q - part.forigin) * o._inv_h
    np.rint(c, out=c)
    np.fmax(c, 0.0, out=c)  # fmax / fmin also send NaN to a valid node
    np.fmin(c, part.fhi, out=c)
    ci = c.astype(np.int32)
    flat = ci[:, 0] * part.fs0 + ci[:, 1] * part.fs1 + ci[:, 2] + part.fbase
    return o._faces_grid.take(flat).astype(np.int32)


def trilinear(o, part, q: np.ndarray, grad: bool):
    """Value (n,) and, with ``grad``, the local gradient (n, 3) of a part's field at local
    points q (n, 3); NaN where a corner is invalid or q leaves the box."""
    u = (q - part.origin) * o._inv_h
    np.fmax(u, 0.0, out=u)  # fmax/fmin also map NaN into the (NaN) border
    np.fmin(u, part.hi, out=u)
    i = u.astype(np.int32)
    t = u - i
    flat = i[:, 0] * part.s0 + i[:, 1] * part.s1 + i[:, 2] + part.base
    vals = o._vals
    s0, s1 = part.s0, part.s1
    c000 = vals.take(flat)
    c001 = vals.take(flat + 1)
    c010 = vals.take(flat + s1)
    c011 = vals.take(flat + (s1 + 1))
    flat += s0
    c100 = vals.take(flat)
    c101 = vals.take(flat + 1)
    c110 = vals.take(flat + s1)
    c111 = vals.take(flat + (s1 + 1))
    tx, ty, tz = t[:, 0], t[:, 1], t[:, 2]
    dz00 = c001 - c000
    dz01 = c011 - c010
    dz10 = c101 - c100
    dz11 = c111 - c110
    c00 = c000 + tz * dz00
    c01 = c010 + tz * dz01
    c10 = c100 + tz * dz10
    c11 = c110 + tz * dz11
    dy0 = c01 - c00
    dy1 = c11 - c10
    c0 = c00 + ty * dy0
    c1 = c10 + ty * dy1
    dx = c1 - c0
    v = c0 + tx * dx
    if not grad:
        return v, None
    ih = o._inv_h
    gz0 = dz00 + ty * (dz01 - dz00)
    gz1 = dz10 + ty * (dz11 - dz10)
    g = np.empty_like(q)
    g[:, 0] = dx * ih
    g[:, 1] = (dy0 + tx * (dy1 - dy0)) * ih
    g[:, 2] = (gz0 + tx * (gz1 - gz0)) * ih
    return v, g


def closest_on_triangles(p, frame, adj, face):
    """Closest points of p (n, 3) on posed triangles `face` (n,).

    Returns barycentric coordinates (n, 3), the points (n, 3), the face to visit next and
    the squared distances (n,). Inside the triangle's prism the projection is the answer (and
    the next face is `face`); outside, the nearest of the three clamped edge projections,
    and the next face is the neighbour across that edge.
    """
    fr = frame.take(face, axis=0)
    ab, ac = fr[:, 3:6], fr[:, 6:9]
    ap = p - fr[:, 0:3]
    d1 = np.einsum("ni,ni->n", ab, ap)
    d2 = np.einsum("ni,ni->n", ac, ap)
    aa, bc_, cc = fr[:, 9], fr[:, 10], fr[:, 11]  # |ab|^2, ab.ac, |ac|^2
    # barycentrics of the projection: v = (cc d1 - bc d2) / D, w = (aa d2 - bc d1) / D
    den = aa * cc - bc_ * bc_
    den[den < 1e-30] = 1e-30
    v = (cc * d1 - bc_ * d2) / den
    w = (aa * d2 - bc_ * d1) / den
    nxt = face.copy()
    out = np.flatnonzero((v < 0) | (w < 0) | (v + w > 1))
    if out.size:
        v[out], w[out], nxt[out] = nearest_edge(
            d1.take(out),
            d2.take(out),
            np.einsum("ni,ni->n", ap.take(out, axis=0), ap.take(out, axis=0)),
            aa.take(out),
            bc_.take(out),
            cc.take(out),
            adj.take(face.take(out), axis=0),
            face.take(out),
        )
    off = ap - v[:, None] * ab - w[:, None] * ac  # p - closest
    d2out = np.einsum("ni,ni->n", off, off)
    lam = np.empty((len(p), 3), dtype=v.dtype)
    lam[:, 1] = v
    lam[:, 2] = w
    lam[:, 0] = 1.0 - v - w
    return lam, p - off, nxt, d2out


def nearest_edge(d1, d2, pp, aa, bc_, cc, nb, face):
    """(v, w, next face) of the nearest clamped projection onto the edges AB, AC and BC, from
    d1 = ab.ap, d2 = ac.ap, pp = |ap|^2 and the triangle's Gram terms."""
    t_ab = np.fmin(np.fmax(d1 / np.maximum(aa, 1e-30), 0.0), 1.0)
    e_ab = pp - t_ab * (2.0 * d1 - t_ab * aa)
    t_ac = np.fmin(np.fmax(d2 / np.maximum(cc, 1e-30), 0.0), 1.0)
    e_ac = pp - t_ac * (2.0 * d2 - t_ac * cc)
    # BC: from b, along bc = ac - ab; (p - b).bc = d2 - d1 - bc_ + aa, |bc|^2 = aa + cc - 2 bc_
    bb = aa + cc - 2.0 * bc_
    dbc = d2 - d1 - bc_ + aa
    t_bc = np.fmin(np.fmax(dbc / np.maximum(bb, 1e-30), 0.0), 1.0)
    e_bc = (pp - 2.0 * d1 + aa) - t_bc * (2.0 * dbc - t_bc * bb)
    use_ac = e_ac < e_ab
    e = np.where(use_ac, e_ac, e_ab)
    use_bc = e_bc < e
    v = np.where(use_bc, 1.0 - t_bc, np.where(use_ac, 0.0, t_ab))
    w = np.where(use_bc, t_bc, np.where(use_ac, t_ac, 0.0))
    nxt = np.where(use_bc, nb[:, 0], np.where(use_ac, nb[:, 1], nb[:, 2]))
    return v, w, np.where(nxt < 0, face, nxt)


def vertex_fans(F: np.ndarray, nv: int) -> np.ndarray:
    """(V, K) int32: the faces around each vertex, padded by repeating the first one."""
    flat = F.ravel()
    order = np.argsort(flat, kind="stable")
    count = np.bincount(flat, minlength=nv)
    k = max(1, int(count.max()))
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    slot = np.arange(flat.size) - np.repeat(start, count)
    fans = np.zeros((nv, k), dtype=np.int32)
    fans[flat[order], slot] = (order // 3).astype(np.int32)
    first = fans[:, :1]
    fill = np.arange(k)[None, :] >= count[:, None]
    return np.where(fill, first, fans)


def face_adjacency(F: np.ndarray) -> np.ndarray:
    """(F, 3) int32: the face across the edge opposite vertex k of each face (-1 on a border)."""
    nf = len(F)
    nv = int(F.max()) + 1 if nf else 1
    edges = np.stack([F[:, [1, 2]], F[:, [2, 0]], F[:, [0, 1]]], axis=1)  # opposite 0, 1, 2
    e = np.sort(edges.reshape(-1, 2), axis=1).astype(np.int64)
    key = e[:, 0] * nv + e[:, 1]
    order = np.argsort(key, kind="stable")
    ks = key[order]
    adj = np.full(nf * 3, -1, dtype=np.int64)
    same = np.flatnonzero(ks[1:] == ks[:-1])
    a, b = order[same], order[same + 1]
    adj[a] = b // 3
    adj[b] = a // 3
    return adj.reshape(nf, 3).astype(np.int32)


def cross(a, b):
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def apply_inverse(T: np.ndarray, y: np.ndarray) -> np.ndarray:
    """x with T x = y, for rows of 3x4 blocks T (n, 12) and points y (n, 3) (cofactors)."""
    r0, r1, r2 = T[:, 0:3], T[:, 4:7], T[:, 8:11]
    c0 = cross(r1, r2)
    c1 = cross(r2, r0)
    c2 = cross(r0, r1)
    det = np.einsum("ni,ni->n", r0, c0)
    det = np.where(np.abs(det) > 1e-12, det, 1e-12)
    z = y - T[:, 3::4]
    return (c0 * z[:, 0:1] + c1 * z[:, 1:2] + c2 * z[:, 2:3]) / det[:, None]
