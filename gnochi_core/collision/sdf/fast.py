"""Fast signed distance to an LBS-posed body from per-part grids (numpy only; runs in Blender).

Sign convention: negative inside, metres, world frame. The asset (`open_body_sdf.npz`, loaded
by `gnochi_core.collision.sdf.asset`) holds, for each of the 24 joints, a grid in the
joint's rest-aligned local frame of the signed distance to the surface that joint
influences, and the closest rest face of every node.

A query point p is tested against every part whose posed bounding sphere holds it (culling):

1. *Rigid answers.* ``q = G_j^-1 p`` and a trilinear lookup. Where the closest rest face
   moves rigidly with j (weights >= 0.98), the value is the answer, exact up to the grid.
2. *Blend zones.* Elsewhere LBS bends the surface away from every rigid copy: the minimum
   of rigid part SDFs (COAP-style, `sdf_naive_min`) is off by more than 5 mm for 13% of the
   points within 3 cm of a posed body (tests/test_sdf.py). Each such candidate instead
   proposes a rest face near p's LBS preimage (`BlendZoneWalk._propose`, in
   `gnochi_core.collision.sdf.blend_walk`) and walks the *posed* mesh from it towards p
   (`_walk`): the answer is the distance to a real posed surface point, so it bounds the
   truth from above, and is exact once the walk reaches the closest face. A walk that
   stops on a vertex tries that vertex's whole fan.
3. The smallest distance wins. Walk answers are signed by the posed mesh's pseudonormals
   (face, edge or angle-weighted vertex normal of the closest feature). A walk alone may put
   a point at most `walk_depth` (2 cm) inside; deeper, some part's grid must agree, since
   on a folded mesh (a wrist twisted 2.6 rad) a walk can end in the wrong basin and sign a
   point 6 cm outside as inside.

Points that no part covers (farther than the bake margin, ~4 cm) get ``PartSDF.far`` (1 m)
and a zero gradient. The grids are baked for the mean shape: other betas need a re-bake.
Where the posed mesh intersects itself, signs follow the local surface, not a union.
Measured against `gnochi_core.collision.sdf.exact` (10 seeds x 10 plausible poses, 200k
points within 3 cm): p95 0.77 mm, p99 1.6 mm, p99.9 2.3 mm; 9 points (4.5e-5) beyond 5 mm,
all 1.5-3 cm outside concave blend zones (groin, armpit, ankle) where a walk settles in the
wrong basin.
"""

from __future__ import annotations

import numpy as np

from gnochi_core.collision.sdf.blend_walk import BlendZoneWalk
from gnochi_core.collision.sdf.grid_layout import _NJ, _Part, _PartRows
from gnochi_core.collision.sdf.kernels import face_adjacency, face_at, trilinear, vertex_fans

__all__ = ["PartSDF", "PosedPartSDF", "sdf_naive_min"]


# ------------------------------------------------------------------------- input checks
def _as_points(points) -> tuple[np.ndarray, tuple]:
    try:
        p = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"points: not a numeric array ({e})") from None
    if p.ndim < 1 or p.shape[-1] != 3:
        raise ValueError(f"points: expected shape (..., 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points: contains NaN or inf")
    return np.ascontiguousarray(p.reshape(-1, 3), dtype=np.float32), p.shape[:-1]


def _as_transforms(G) -> np.ndarray:
    try:
        g = np.asarray(G, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"G: not a numeric array ({e})") from None
    if g.shape != (_NJ, 4, 4):
        raise ValueError(
            "G: expected the (24, 4, 4) joint transforms of one pose "
            f"(Body.forward(...).transforms), got {g.shape}"
        )
    if not np.all(np.isfinite(g)):
        raise ValueError("G: contains NaN or inf")
    return g


def _parts_mask(parts, n: int) -> np.ndarray | None:
    """None (all parts), or a bool (n, 24) mask from a mask or a list of allowed part indices."""
    if parts is None:
        return None
    a = np.asarray(parts)
    if a.dtype == bool:
        if a.shape == (_NJ,):
            return np.broadcast_to(a, (n, _NJ))
        if a.shape != (n, _NJ):
            raise ValueError(
                f"parts: a bool mask must be (24,) or (N, 24) = ({n}, 24), got {a.shape}"
            )
        return a
    if a.ndim != 1 or (a.size and not np.issubdtype(a.dtype, np.integer)):
        raise ValueError("parts: expected a bool mask (N, 24) / (24,) or a list of part indices")
    if a.size and (a.min() < 0 or a.max() >= _NJ):
        raise ValueError(f"parts: indices must lie in [0, 24), got {a.tolist()}")
    m = np.zeros(_NJ, dtype=bool)
    m[a.astype(np.int64)] = True
    return np.broadcast_to(m, (n, _NJ))


# ------------------------------------------------------------------------- the grids
class PartSDF:
    """Per-part SDF grids of one body (module docstring). Build it with `load_part_sdf`
    (`gnochi_core.collision.sdf.asset`).

    ``sdf(points, G)``, ``sdf_and_grad(points, G)``; or ``pose(G)`` once, then query that.
    ``parts=``: a bool mask (N, 24) or (24,), or a list of allowed part indices; a point is
    then measured against the allowed parts only (self-contact: exclude its own part and its
    neighbours). A walk never steps onto a face whose dominant joint is excluded.
    """

    far = 1.0
    #: greedy walk steps on the posed mesh (most points settle in one or two)
    steps = 8
    #: extra rounds that try every face around a vertex where a walk stopped
    fan_rounds = 2
    #: an answer this far inside (m) is trusted for the sign over a nearer outside one
    sign_tolerance = 2.5e-3
    #: a walk alone may sign a point inside down to this depth (m); deeper, some part's grid
    #: must put it inside too (a walk stuck in the wrong basin of a folded, strongly twisted
    #: joint otherwise signs points cm outside the body as inside)
    walk_depth = 0.02

    def __init__(self, arrays: dict, *, meta: dict | None = None, body_sha256: str = ""):
        self.meta = dict(meta or {})
        self.body_sha256 = body_sha256
        h = float(arrays["spacing"])
        self.spacing = h
        a, c = (float(x) for x in np.asarray(arrays["compand"]).reshape(2))
        table = (a * np.sinh(np.arange(-128, 128) / c)).astype(np.float32)
        table[0] = np.nan  # code -128: invalid node
        shapes = np.asarray(arrays["shapes"], dtype=np.int64).reshape(_NJ, 3)
        voff = np.asarray(arrays["value_offsets"], dtype=np.int64)
        codes = np.asarray(arrays["values"], dtype=np.int8)
        origins = np.asarray(arrays["origins"], dtype=np.float64).reshape(_NJ, 3)
        if (
            voff.shape != (_NJ + 1,)
            or voff[-1] != codes.size
            or np.any(np.prod(shapes, 1) != np.diff(voff))
        ):
            raise ValueError(
                "part SDF: grid shapes, offsets and values disagree; re-bake the asset"
            )
        # 1. decode, and pad every grid with a NaN layer: lookups outside a box read NaN
        padded = [
            np.pad(
                table[codes[voff[j] : voff[j + 1]].astype(np.int16) + 128].reshape(
                    tuple(shapes[j])
                ),
                1,
                constant_values=np.nan,
            )
            for j in range(_NJ)
        ]
        bases = np.concatenate([[0], np.cumsum([g.size for g in padded])])
        self._vals = np.concatenate([g.ravel() for g in padded])
        self._faces_grid = np.asarray(arrays["face_grid"])
        if self._faces_grid.size != codes.size:
            raise ValueError("part SDF: face_grid and values disagree in size; re-bake the asset")
        parts = []
        for j in range(_NJ):
            n = np.asarray(padded[j].shape)
            o = origins[j]
            ext = (shapes[j] - 1) * h
            parts.append(
                _Part(
                    base=int(bases[j]),
                    s0=int(n[1] * n[2]),
                    s1=int(n[2]),
                    origin=(o - h).astype(np.float32),
                    hi=(n - 1 - 1e-3).astype(np.float32),
                    fbase=int(voff[j]),
                    fs0=int(shapes[j, 1] * shapes[j, 2]),
                    fs1=int(shapes[j, 2]),
                    forigin=o.astype(np.float32),
                    fhi=(shapes[j] - 1).astype(np.int32),
                    centre=o + 0.5 * ext,
                    radius=float(0.5 * np.linalg.norm(ext)),
                    box=((o - 0.5 * h).astype(np.float32), (o + ext + 0.5 * h).astype(np.float32)),
                )
            )
        self._parts = tuple(parts)
        self._rows = _PartRows.of(parts)
        self._inv_h = np.float32(1.0 / h)
        self.rest_joints = np.asarray(arrays["rest_joints"], dtype=np.float64).reshape(_NJ, 3)
        self.parents = np.asarray(arrays["parents"], dtype=np.int64)
        # 2. rest geometry
        V = np.asarray(arrays["rest_vertices"], dtype=np.float32)
        F = np.asarray(arrays["faces"], dtype=np.int32)
        if F.size and (F.min() < 0 or F.max() >= len(V)):
            raise ValueError("part SDF: faces index vertices out of range; re-bake the asset")
        self._F = F
        self._rest_v = V
        a0 = V[F[:, 0]]
        e0 = V[F[:, 1]] - a0
        e1 = V[F[:, 2]] - a0
        d00 = np.einsum("fi,fi->f", e0, e0)
        d01 = np.einsum("fi,fi->f", e0, e1)
        d11 = np.einsum("fi,fi->f", e1, e1)
        den = d00 * d11 - d01 * d01
        inv = np.where(den > 1e-20, 1.0 / np.maximum(den, 1e-30), 0.0)
        # per face: a, b - a, c - a and the Gram terms over its determinant (barycentrics)
        self._fdat = np.concatenate(
            [a0, e0, e1, (d00 * inv)[:, None], (d01 * inv)[:, None], (d11 * inv)[:, None]], axis=1
        ).astype(np.float32)
        # 3. skinning weights (dense, rows summing to 1), face adjacency, face owners
        widx = np.asarray(arrays["weight_index"], dtype=np.int64)
        wval = np.asarray(arrays["weight_value"], dtype=np.float32)
        W = np.zeros((len(V), _NJ), dtype=np.float32)
        np.put_along_axis(W, widx, wval, axis=1)
        W /= np.maximum(W.sum(1, keepdims=True), 1e-12)
        self._W = W
        self._adj = face_adjacency(F)
        self._fan = vertex_fans(F, len(V))
        self._F_t = np.ascontiguousarray(np.asarray(self._F).T)  # (3, F) corner columns
        self._fpart = W[F].sum(1).argmax(1).astype(np.int32)

    @property
    def num_vertices(self) -> int:
        return len(self._rest_v)

    def pose(self, G, *, blend: bool = True) -> "PosedPartSDF":
        """G (24, 4, 4) world joint transforms -> a `PosedPartSDF` to query many times.

        blend=False: every part is a rigid grid and the distance is their union (minimum), as
        in COAP: no walk on the posed mesh in the blend zones near joints, so about twice as
        fast in the resolver, but off there: within 2 cm of the skin of a random pose, half the
        points agree with the walk and 3/4 within 2 mm, the 95th percentile is ~1.7 cm. Good
        enough for the dataset builder's resolver, whose exact check decides what is kept."""
        return PosedPartSDF(self, _as_transforms(G), blend=blend)

    def sdf(self, points, G, *, parts=None) -> np.ndarray:
        """Signed distance (...,) float32 of points (..., 3) to the body posed by G."""
        return self.pose(G).sdf(points, parts=parts)

    def sdf_and_grad(self, points, G, *, parts=None) -> tuple[np.ndarray, np.ndarray]:
        """(signed distance (...,), unit outward gradient (..., 3)), world frame, float32."""
        return self.pose(G).sdf_and_grad(points, parts=parts)


class PosedPartSDF(BlendZoneWalk):
    """A `PartSDF` at one pose (built by `PartSDF.pose`); cheap to query many times."""

    def __init__(self, owner: PartSDF, G: np.ndarray, *, blend: bool = True):
        self._o = owner
        self._blend_zones = bool(blend)
        R = G[:, :3, :3]
        t = G[:, :3, 3]
        tA = t - np.einsum("kab,kb->ka", R, owner.rest_joints)  # x_posed = R x_rest + tA
        self._R = R.astype(np.float32)
        self._RT = np.ascontiguousarray(np.swapaxes(R, 1, 2)).astype(np.float32)
        # (3, 72): [R_0 | R_1 | ...], so p @ _Rcat holds p @ R_j for every part j (the same
        # BLAS rows as one part at a time); _RTcat the same for R_j^T
        self._Rcat = np.ascontiguousarray(self._R.transpose(1, 0, 2).reshape(3, 3 * _NJ))
        self._RTcat = np.ascontiguousarray(self._RT.transpose(1, 0, 2).reshape(3, 3 * _NJ))
        self._qoff = (-np.einsum("ka,kab->kb", t, R)).astype(np.float32)  # q = p @ R + qoff
        # skinning transforms as rows of 3x4 blocks (per vertex blends: `_M`, on first use)
        self._A = np.concatenate([R, tA[:, :, None]], axis=2).reshape(_NJ, 12).astype(np.float32)
        self._Mv = None
        cen = np.stack([p.centre for p in owner._parts])
        self._centre = (np.einsum("kab,kb->ka", R, cen) + t).astype(np.float32)
        self._r2 = np.array([p.radius**2 for p in owner._parts], dtype=np.float32)
        self._mesh = None

    def sdf(self, points, *, parts=None) -> np.ndarray:
        """points (..., 3) -> signed distance (...,) float32."""
        p, shape = _as_points(points)
        d, _ = self._query(p, _parts_mask(parts, len(p)), grad=False)
        return d.reshape(shape)

    def sdf_and_grad(self, points, *, parts=None) -> tuple[np.ndarray, np.ndarray]:
        """points (..., 3) -> (signed distance (...,), unit outward gradient (..., 3))."""
        p, shape = _as_points(points)
        d, g = self._query(p, _parts_mask(parts, len(p)), grad=True)
        return d.reshape(shape), g.reshape(shape + (3,))

    # ------------------------------------------------------------------ the query
    def _query(self, P: np.ndarray, mask, grad: bool):
        if not self._blend_zones:
            return self._query_rigid(P, mask, grad)
        o = self._o
        n = len(P)
        rank = np.full(n, np.inf, dtype=np.float32)
        val = np.full(n, o.far, dtype=np.float32)
        # some part's answer puts the point inside by more than the grids' error
        self._inside = np.zeros(n, dtype=bool)
        # some part's grid value (rigid or blend zone) puts the point inside
        self._grid_in = np.zeros(n, dtype=bool)
        gout = np.zeros((n, 3), dtype=np.float32) if grad else None
        pending = []
        # Pass 1: rigid answers, for every part whose posed bounding sphere holds the point
        px, py, pz = (np.ascontiguousarray(P[:, k]) for k in range(3))
        tmp = np.empty(n, dtype=np.float32)
        acc = np.empty(n, dtype=np.float32)
        for j in range(_NJ):
            cx, cy, cz = self._centre[j]
            np.subtract(px, cx, out=acc)
            np.multiply(acc, acc, out=acc)
            np.subtract(py, cy, out=tmp)
            np.multiply(tmp, tmp, out=tmp)
            acc += tmp
            np.subtract(pz, cz, out=tmp)
            np.multiply(tmp, tmp, out=tmp)
            acc += tmp
            inside = acc <= self._r2[j]
            if mask is not None:
                inside &= mask[:, j]
            idx = np.flatnonzero(inside)
            if idx.size:
                self._rigid_pass(j, idx, P.take(idx, axis=0), rank, val, gout, pending, grad)
        if pending:
            # Pass 2: each blend-zone candidate proposes a start face and walks from it
            best = (
                np.zeros(n, np.int32),
                np.full(n, np.inf, np.float32),
                np.zeros((n, 3), np.float32),
                np.zeros((n, 3), np.float32),
            )
            for j, idx, q, code in pending:
                p = P.take(idx, axis=0)
                prop = self._propose(j, o._parts[j], p, q, code)
                allowed = None
                if mask is not None:  # never start on a face of an excluded part
                    keep = np.flatnonzero(mask[idx, o._fpart.take(prop[0])])
                    idx, p = idx.take(keep), p.take(keep, axis=0)
                    prop = tuple(a.take(keep, axis=0) for a in prop)
                    allowed = mask[idx]
                res = self._walk(p, prop, allowed)
                b = np.flatnonzero(res[1] < best[1].take(idx))
                wb = idx.take(b)
                for dst, src in zip(best, res):
                    dst[wb] = src.take(b, axis=0)
            # Pass 3: where a walk won (or came within the sign tolerance of the best answer),
            # try the faces around the vertex it stopped on; sign
            near = rank + o.sign_tolerance
            cand = np.flatnonzero(best[1] < near * near)
            if cand.size:
                p = P.take(cand, axis=0)
                allowed = None if mask is None else mask[cand]
                state = self._fan_refine(p, tuple(a.take(cand, axis=0) for a in best), allowed)
                bv, brank, bg = self._signed(p, state)
                lone = np.flatnonzero((bv < -o.walk_depth) & ~self._grid_in.take(cand))
                if lone.size:  # deep inside by a walk alone: the wrong basin's pseudonormal
                    bv[lone] = -bv[lone]
                    bg[lone] = -bg[lone]
                self._inside[cand[bv < -o.sign_tolerance]] = True
                won = np.flatnonzero(brank < rank.take(cand))
                win = cand.take(won)
                rank[win] = brank.take(won)
                val[win] = bv.take(won)
                if grad:
                    gout[win] = bg.take(won, axis=0)
        # The nearest surface may be another part's, outside of it, while the point lies
        # inside this one (the medial zone between two touching limbs): the union of the parts
        # is inside the body, so a confident inside answer decides the sign. The nearest
        # feature still gives the magnitude; flipping it flips its gradient too.
        flip = np.flatnonzero(self._inside & (val > 0) & (val < o.far))
        if flip.size:
            val[flip] = -val[flip]
            if grad:
                gout[flip] = -gout[flip]
        if grad:
            _normalize(gout)
        return val, gout

    def _query_rigid(self, P: np.ndarray, mask, grad: bool):
        """``blend=False``: the smallest grid value over the parts whose posed bounding sphere
        and box hold the point (``far`` and a zero gradient where none does).

        All (point, part) pairs go through one lookup: the per-part Python loop of the blend
        path costs more than its arithmetic at the resolver's few hundred points. The result
        is bit for bit that loop's (a tie goes to the lower part index, as a later part
        replaced an earlier one only when strictly nearer)."""
        o = self._o
        n = len(P)
        val = np.full(n, o.far, dtype=np.float32)
        gout = np.zeros((n, 3), dtype=np.float32) if grad else None
        # 1. candidate pairs: the point inside the part's posed bounding sphere (and allowed)
        acc = np.empty((n, _NJ), dtype=np.float32)
        tmp = np.empty((n, _NJ), dtype=np.float32)
        for k, out in enumerate((acc, tmp, tmp)):
            np.subtract(P[:, k : k + 1], self._centre[:, k], out=out)
            np.multiply(out, out, out=out)
            if k:
                acc += out
        inside = acc <= self._r2
        if mask is not None:
            inside &= mask
        pair = np.flatnonzero(inside)  # point-major: pair = point * 24 + part
        if pair.size == 0:
            return val, gout
        pj = pair % _NJ
        # 2. local coordinates, inside the part's box
        q = (P @ self._Rcat).reshape(n * _NJ, 3).take(pair, axis=0)
        q += self._qoff.take(pj, axis=0)
        rows = o._rows.take(pj)
        keep = np.flatnonzero(np.all((q >= rows.box_lo) & (q <= rows.box_hi), axis=1))
        if keep.size < pair.size:
            pair, q, rows = pair.take(keep), q.take(keep, axis=0), rows.take(keep)
        # 3. lookups, and per point the smallest valid value (first part on ties)
        v, g = trilinear(o, rows, q, grad=grad)
        ok = np.flatnonzero(~np.isnan(v))
        table = np.full(n * _NJ, np.inf, dtype=np.float32)
        table[pair.take(ok)] = v.take(ok)
        best = table.reshape(n, _NJ).argmin(1) + np.arange(0, n * _NJ, _NJ)  # flat pair index
        vmin = table.take(best)
        won = np.flatnonzero(vmin < val)
        val[won] = vmin.take(won)
        if grad and won.size:
            which = np.full(n * _NJ, -1, dtype=np.int64)  # pair -> its row in v and g
            which[pair.take(ok)] = ok
            bw = best.take(won)
            gw = g.take(which.take(bw), axis=0) @ self._RTcat  # (m, 72): g @ R_j^T for every j
            sel = np.arange(won.size) * _NJ + bw % _NJ
            gout[won] = gw.reshape(-1, 3).take(sel, axis=0)
            _normalize(gout)
        return val, gout

    def _rigid_pass(self, j, idx, p, rank, val, gout, pending, grad):
        """Candidates (idx, p) of part j (blend path; rigid parts: `_query_rigid`): rigid
        answers into rank / val / gout; blend-zone candidates (and invalid cells inside the
        box) queued in `pending`."""
        o = self._o
        part = o._parts[j]
        q = p @ self._R[j]
        q += self._qoff[j]
        lo, hi = part.box
        keep = np.flatnonzero(
            (q[:, 0] >= lo[0])
            & (q[:, 1] >= lo[1])
            & (q[:, 2] >= lo[2])
            & (q[:, 0] <= hi[0])
            & (q[:, 1] <= hi[1])
            & (q[:, 2] <= hi[2])
        )
        if keep.size == 0:
            return
        if keep.size < len(q):
            q, idx = q.take(keep, axis=0), idx.take(keep)
        v, g = trilinear(o, part, q, grad=grad)
        ok = ~np.isnan(v)
        self._grid_in[idx[ok & (v < -o.sign_tolerance)]] = True
        code = face_at(o, part, q)
        rig = np.flatnonzero(ok & (code < 0))
        if rig.size:
            vr = v.take(rig)
            w = idx.take(rig)
            self._inside[w[vr < -o.sign_tolerance]] = True
            self._keep_better(
                j, w, np.abs(vr), rank, vr, g.take(rig, axis=0) if grad else None, rank, val, gout
            )
        bl = np.flatnonzero((code >= 0) | ~ok)
        if bl.size:
            pending.append((j, idx.take(bl), q.take(bl, axis=0), code.take(bl)))

    def _keep_better(self, j, w, key, best, v, g, rank, val, gout):
        """Where `key` beats `best` at points w: store the values v there (rank |v|) and the
        local-frame gradients g of part j turned into the world (g None: no gradient)."""
        b = np.flatnonzero(key < best.take(w))
        wb = w.take(b)
        vb = v.take(b)
        val[wb] = vb
        rank[wb] = np.abs(vb)
        if g is not None:
            gout[wb] = g.take(b, axis=0) @ self._RT[j]


def _normalize(g: np.ndarray) -> None:
    """Scale the rows of g (n, 3) to unit length in place (zero rows stay zero)."""
    nrm = np.sqrt(np.einsum("ni,ni->n", g, g))
    np.divide(g, np.maximum(nrm, 1e-12)[:, None], out=g)


def sdf_naive_min(sdf: PartSDF, points, G) -> np.ndarray:
    """Baseline: every point through all 24 grids rigidly (no culling), minimum of the values.

    The COAP-style combination. It is slow (no culling) and wrong near joints, where LBS
    blends the parts (kept for the benchmark and as a measured counter-example in the tests).
    """
    P, shape = _as_points(points)
    g = _as_transforms(G)
    R = g[:, :3, :3].astype(np.float32)
    off = (-np.einsum("ka,kab->kb", g[:, :3, 3], g[:, :3, :3])).astype(np.float32)
    out = np.full(len(P), sdf.far, dtype=np.float32)
    for j, part in enumerate(sdf._parts):
        q = P @ R[j]
        q += off[j]
        v, _ = trilinear(sdf, part, q, grad=False)
        np.fmin(out, v, out=out)
    return out.reshape(shape)
