"""Fast signed distance to an LBS-posed body from per-part grids (numpy only; runs in Blender).

Sign convention: negative inside, metres, world frame. The asset (`open_body_sdf.npz`, baked
by ``scripts/bake_part_sdf.py`` through `sdf_bake`) holds, for each of the 24 joints, a grid
in the joint's rest-aligned local frame of the signed distance to the surface that joint
influences, and the closest rest face of every node.

A query point p is tested against every part whose posed bounding sphere holds it (culling):

1. *Rigid answers.* ``q = G_j^-1 p`` and a trilinear lookup. Where the closest rest face
   moves rigidly with j (weights >= 0.98), the value is the answer, exact up to the grid.
2. *Blend zones.* Elsewhere LBS bends the surface away from every rigid copy: the minimum
   of rigid part SDFs (COAP-style, `sdf_naive_min`) is off by more than 5 mm for 13% of the
   points within 3 cm of a posed body (tests/test_sdf.py). Each such candidate instead
   proposes a rest face near p's LBS preimage (`PosedPartSDF._propose`) and walks the
   *posed* mesh from it towards p (`_walk`): the answer is the distance to a real posed
   surface point, so it bounds the truth from above, and is exact once the walk reaches the
   closest face. A walk that stops on a vertex tries that vertex's whole fan.
3. The smallest distance wins. Walk answers are signed by the posed mesh's pseudonormals
   (face, edge or angle-weighted vertex normal of the closest feature). A walk alone may put
   a point at most `walk_depth` (2 cm) inside; deeper, some part's grid must agree, since
   on a folded mesh (a wrist twisted 2.6 rad) a walk can end in the wrong basin and sign a
   point 6 cm outside as inside.

Points that no part covers (farther than the bake margin, ~4 cm) get ``PartSDF.far`` (1 m)
and a zero gradient. The grids are baked for the mean shape: other betas need a re-bake.
Where the posed mesh intersects itself, signs follow the local surface, not a union.
Measured against `sdf_exact` (10 seeds x 10 plausible poses, 200k points within 3 cm):
p95 0.77 mm, p99 1.6 mm, p99.9 2.3 mm; 9 points (4.5e-5) beyond 5 mm, all 1.5-3 cm outside
concave blend zones (groin, armpit, ankle) where a walk settles in the wrong basin.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .sdf_kernels import (
    apply_inverse,
    closest_on_triangles,
    cross,
    face_adjacency,
    face_at,
    trilinear,
    vertex_fans,
)

__all__ = ["PART_SDF_FORMAT", "PartSDF", "PosedPartSDF", "load_part_sdf", "part_sdf_path",
           "sdf_naive_min"]  # fmt: skip

PART_SDF_FORMAT = "gnochi-part-sdf/1"
_NJ = 24
#: barycentric coordinates below this put the closest point on an edge / at a vertex
_ON_BORDER = 1e-4
_KEYS = ("spacing", "compand", "origins", "shapes", "value_offsets", "values", "face_grid",
         "rest_joints", "parents", "rest_vertices", "faces", "weight_index", "weight_value")


def part_sdf_path() -> Path:
    """The shipped asset, ``gnochi_core/assets/open_body_sdf.npz``."""
    return Path(__file__).resolve().parent.parent / "assets" / "open_body_sdf.npz"


def load_part_sdf(path=None) -> "PartSDF":
    """Load a `gnochi-part-sdf/1` file (default: the shipped open-body asset)."""
    p = part_sdf_path() if path is None else Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"part SDF asset not found: {p}; bake it with "
                                "`python scripts/bake_part_sdf.py` (needs the [train] extra)")
    with np.load(p, allow_pickle=False) as z:
        fmt = str(z["format"]) if "format" in z.files else "<missing>"
        if fmt != PART_SDF_FORMAT:
            raise ValueError(f"{p}: part SDF format {fmt!r} is not {PART_SDF_FORMAT!r}; "
                             "re-bake it with `python scripts/bake_part_sdf.py`")
        missing = [k for k in _KEYS if k not in z.files]
        if missing:
            raise ValueError(f"{p}: part SDF file lacks {missing}; re-bake it")
        arrays = {k: z[k] for k in _KEYS}
        meta = json.loads(str(z["meta"])) if "meta" in z.files else {}
        sha = str(z["body_sha256"]) if "body_sha256" in z.files else ""
    return PartSDF(arrays, meta=meta, body_sha256=sha)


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
        raise ValueError("G: expected the (24, 4, 4) joint transforms of one pose "
                         f"(Body.forward(...).transforms), got {g.shape}")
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
            raise ValueError(f"parts: a bool mask must be (24,) or (N, 24) = ({n}, 24), got {a.shape}")
        return a
    if a.ndim != 1 or (a.size and not np.issubdtype(a.dtype, np.integer)):
        raise ValueError("parts: expected a bool mask (N, 24) / (24,) or a list of part indices")
    if a.size and (a.min() < 0 or a.max() >= _NJ):
        raise ValueError(f"parts: indices must lie in [0, 24), got {a.tolist()}")
    m = np.zeros(_NJ, dtype=bool)
    m[a.astype(np.int64)] = True
    return np.broadcast_to(m, (n, _NJ))


# ------------------------------------------------------------------------- the asset
@dataclass(frozen=True)
class _Part:
    base: int  # offset of the NaN-padded value grid in the flat value array
    s0: int
    s1: int
    origin: np.ndarray  # (3,) padded-grid origin, local frame
    hi: np.ndarray  # (3,) largest padded grid coordinate a lookup may take
    fbase: int  # offset of the (unpadded) face grid in the flat face array
    fs0: int
    fs1: int
    forigin: np.ndarray  # (3,) unpadded origin, local frame
    fhi: np.ndarray  # (3,) int, last node index per axis
    centre: np.ndarray  # (3,) box centre, local frame
    radius: float
    box: tuple  # (lo (3,), hi (3,)) float32, local frame: where the face grid has a nearest node


@dataclass(frozen=True)
class _PartRows:
    """The `_Part` fields a rigid lookup needs, one row per part (or, after `take`, per
    (point, part) pair): `trilinear` reads them as it reads one `_Part`, so a whole batch of
    pairs on different parts is one call."""

    base: np.ndarray  # (k,) int64
    s0: np.ndarray  # (k,) int64
    s1: np.ndarray  # (k,) int64
    origin: np.ndarray  # (k, 3) float32
    hi: np.ndarray  # (k, 3) float32
    box_lo: np.ndarray  # (k, 3) float32
    box_hi: np.ndarray  # (k, 3) float32

    @classmethod
    def of(cls, parts) -> "_PartRows":
        return cls(base=np.array([p.base for p in parts], dtype=np.int64),
                   s0=np.array([p.s0 for p in parts], dtype=np.int64),
                   s1=np.array([p.s1 for p in parts], dtype=np.int64),
                   origin=np.stack([p.origin for p in parts]), hi=np.stack([p.hi for p in parts]),
                   box_lo=np.stack([p.box[0] for p in parts]),
                   box_hi=np.stack([p.box[1] for p in parts]))  # fmt: skip

    def take(self, idx: np.ndarray) -> "_PartRows":
        return _PartRows(*(getattr(self, f).take(idx, axis=0) for f in self.__dataclass_fields__))


class PartSDF:
    """Per-part SDF grids of one body (module docstring). Build it with `load_part_sdf`.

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
        if voff.shape != (_NJ + 1,) or voff[-1] != codes.size or np.any(np.prod(shapes, 1) != np.diff(voff)):
            raise ValueError("part SDF: grid shapes, offsets and values disagree; re-bake the asset")
        # 1. decode, and pad every grid with a NaN layer: lookups outside a box read NaN
        padded = [np.pad(table[codes[voff[j]:voff[j + 1]].astype(np.int16) + 128]
                         .reshape(tuple(shapes[j])), 1, constant_values=np.nan)
                  for j in range(_NJ)]  # fmt: skip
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
            parts.append(_Part(
                base=int(bases[j]), s0=int(n[1] * n[2]), s1=int(n[2]),
                origin=(o - h).astype(np.float32), hi=(n - 1 - 1e-3).astype(np.float32),
                fbase=int(voff[j]), fs0=int(shapes[j, 1] * shapes[j, 2]), fs1=int(shapes[j, 2]),
                forigin=o.astype(np.float32), fhi=(shapes[j] - 1).astype(np.int32),
                centre=o + 0.5 * ext, radius=float(0.5 * np.linalg.norm(ext)),
                box=((o - 0.5 * h).astype(np.float32), (o + ext + 0.5 * h).astype(np.float32)),
            ))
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
        self._fdat = np.concatenate([a0, e0, e1, (d00 * inv)[:, None], (d01 * inv)[:, None],
                                     (d11 * inv)[:, None]], axis=1).astype(np.float32)
        # 3. skinning weights (dense, rows summing to 1), face adjacency, face owners
        widx = np.asarray(arrays["weight_index"], dtype=np.int64)
        wval = np.asarray(arrays["weight_value"], dtype=np.float32)
        W = np.zeros((len(V), _NJ), dtype=np.float32)
        np.put_along_axis(W, widx, wval, axis=1)
        W /= np.maximum(W.sum(1, keepdims=True), 1e-12)
        self._W = W
        self._adj = face_adjacency(F)
        self._fan = vertex_fans(F, len(V))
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


class PosedPartSDF:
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
        self._r2 = np.array([p.radius ** 2 for p in owner._parts], dtype=np.float32)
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

    @property
    def _M(self) -> np.ndarray:
        """(V, 12) per vertex LBS transform ``M_v = sum_k w_vk A_k``. Only the blend zones
        need it (a V x 24 x 12 product, the costliest part of posing): rigid queries skip it."""
        if self._Mv is None:
            self._Mv = self._o._W @ self._A
        return self._Mv

    # ------------------------------------------------------------------ the posed mesh
    def _posed_mesh(self):
        """LBS-posed mesh, built on the first blend-zone query: per face [a, b-a, c-a,
        |b-a|^2, (b-a).(c-a), |c-a|^2] (F, 12), unit face normals (F, 3) and angle-weighted
        vertex normals (V, 3), i.e. the pseudonormals that sign distances exactly on a closed
        mesh that does not intersect itself (Baerentzen and Aanaes 2005)."""
        if self._mesh is None:
            o = self._o
            V, F, M = o._rest_v, o._F, self._M
            Vp = np.stack([M[:, 4 * r] * V[:, 0] + M[:, 4 * r + 1] * V[:, 1]
                           + M[:, 4 * r + 2] * V[:, 2] + M[:, 4 * r + 3] for r in range(3)], 1)
            a, b, c = Vp[F[:, 0]], Vp[F[:, 1]], Vp[F[:, 2]]
            ab, ac = b - a, c - a
            frame = np.concatenate([a, ab, ac, np.einsum("ni,ni->n", ab, ab)[:, None],
                                    np.einsum("ni,ni->n", ab, ac)[:, None],
                                    np.einsum("ni,ni->n", ac, ac)[:, None]], axis=1)
            fn = cross(ab, ac)
            fn /= np.maximum(np.sqrt(np.einsum("ni,ni->n", fn, fn)), 1e-20)[:, None]
            vn = np.zeros_like(Vp)
            for k, (x, y, z) in enumerate(((a, b, c), (b, c, a), (c, a, b))):
                u, w = y - x, z - x
                cos = np.einsum("ni,ni->n", u, w) / np.maximum(
                    np.sqrt(np.einsum("ni,ni->n", u, u) * np.einsum("ni,ni->n", w, w)), 1e-20)
                ang = np.arccos(np.clip(cos, -1.0, 1.0))
                for d in range(3):
                    vn[:, d] += np.bincount(F[:, k], ang * fn[:, d], minlength=len(Vp))
            vn /= np.maximum(np.sqrt(np.einsum("ni,ni->n", vn, vn)), 1e-20)[:, None]
            self._mesh = (frame.astype(np.float32), fn.astype(np.float32), vn.astype(np.float32))
        return self._mesh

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
            best = (np.zeros(n, np.int32), np.full(n, np.inf, np.float32),
                    np.zeros((n, 3), np.float32), np.zeros((n, 3), np.float32))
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
            np.subtract(P[:, k:k + 1], self._centre[:, k], out=out)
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
        keep = np.flatnonzero((q[:, 0] >= lo[0]) & (q[:, 1] >= lo[1]) & (q[:, 2] >= lo[2])
                              & (q[:, 0] <= hi[0]) & (q[:, 1] <= hi[1]) & (q[:, 2] <= hi[2]))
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
            self._keep_better(j, w, np.abs(vr), rank, vr, g.take(rig, axis=0) if grad else None,
                              rank, val, gout)  # fmt: skip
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

    def _blend(self, face: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(n, 12) LBS transform at rest points x, interpolated over the rest faces `face`
        (barycentric coordinates of x's projection, clamped to the triangle)."""
        o = self._o
        fd = o._fdat.take(face, axis=0)
        r = x - fd[:, 0:3]
        d20 = np.einsum("ni,ni->n", r, fd[:, 3:6])
        d21 = np.einsum("ni,ni->n", r, fd[:, 6:9])
        l1 = fd[:, 11] * d20 - fd[:, 10] * d21
        l2 = fd[:, 9] * d21 - fd[:, 10] * d20
        np.maximum(l1, 0.0, out=l1)
        np.maximum(l2, 0.0, out=l2)
        s = l1 + l2
        np.maximum(s, 1.0, out=s)
        l1 /= s
        l2 /= s
        l0 = 1.0 - l1 - l2
        tri = o._F.take(face, axis=0)
        M = self._M
        T = M.take(tri[:, 0], axis=0)
        T *= l0[:, None]
        T += l1[:, None] * M.take(tri[:, 1], axis=0)
        T += l2[:, None] * M.take(tri[:, 2], axis=0)
        return T

    def _propose(self, j: int, part: _Part, p, q, code):
        """Start state of the walk for blend-zone candidates: (face, squared posed distance,
        barycentrics, closest point, next face) on the chosen start face.

        1. Invert LBS near the rigid guess q: map p back through the LBS transform at the
           closest rest face (blended over its vertices).
        2. Project that rest point onto the rest surface with the field and its gradient
           (robust inside the body, near the medial axis).
        3. Start from whichever rest face, after 2. or at the rigid guess, is nearer p once
           posed (where the field has no value, 2. keeps the point of 1.).
        """
        o = self._o
        J = o.rest_joints[j].astype(np.float32)
        rig = code < 0
        face_q = np.where(rig, -1 - code, code)
        T = self._blend(face_q, q + J)
        ri = np.flatnonzero(rig)
        if ri.size:
            T[ri] = self._A[j]
        x = apply_inverse(T, p) - J  # local frame again
        v, g = trilinear(o, part, x, grad=True)
        good = ~np.isnan(v)
        gn = np.sqrt(np.einsum("ni,ni->n", g, g))
        s = np.where(good[:, None], x - (v / np.maximum(gn, 1e-12))[:, None] * g, x)
        code = face_at(o, part, s)  # where the field has no value, s = x
        face = np.where(code < 0, -1 - code, code)
        frame = self._posed_mesh()[0]
        lam, cpt, nxt, d2 = closest_on_triangles(p, frame, o._adj, face)
        other = np.flatnonzero(face_q != face)
        if other.size:
            fo = face_q.take(other)
            lo, co, no, do = closest_on_triangles(p.take(other, axis=0), frame, o._adj, fo)
            b = np.flatnonzero(do < d2.take(other))
            u = other.take(b)
            face[u] = fo.take(b)
            lam[u] = lo.take(b, axis=0)
            cpt[u] = co.take(b, axis=0)
            nxt[u] = no.take(b)
            d2[u] = do.take(b)
        return face, d2, lam, cpt, nxt

    def _walk(self, p, start, allowed):
        """Greedy walk on the posed mesh to the closest point of each p, from ``start`` =
        (face, squared distance, barycentrics, closest point, next face) on the first face.

        Each step takes the closest point on the current posed triangle (Ericson, Real-Time
        Collision Detection 5.1.5); on an edge it crosses to the neighbour, at a vertex it
        crosses the adjacent edge that points most towards p; a point stops once a step no
        longer helps. ``allowed`` (n, 24) or None keeps the walk on faces of allowed parts.
        Returns the state (face, squared distance, barycentrics, closest point).
        """
        o = self._o
        frame = self._posed_mesh()[0]
        best_f, best_d2, best_l, best_c, nxt = (a.copy() for a in start)
        go = nxt != best_f
        if allowed is not None:
            go &= allowed[np.arange(len(p)), o._fpart.take(nxt)]
        act = np.flatnonzero(go)
        f = nxt.take(act)
        for _ in range(o.steps - 1):
            if act.size == 0:
                break
            lam, cpt, nxt, d2 = closest_on_triangles(p.take(act, axis=0), frame, o._adj, f)
            better = d2 < best_d2.take(act)
            b = np.flatnonzero(better)
            w = act.take(b)
            best_d2[w] = d2.take(b)
            best_f[w] = f.take(b)
            best_l[w] = lam.take(b, axis=0)
            best_c[w] = cpt.take(b, axis=0)
            go = better & (nxt != f)
            if allowed is not None:
                go &= allowed[act, o._fpart.take(nxt)]
            g = np.flatnonzero(go)
            act = act.take(g)
            f = nxt.take(g)
        return best_f, best_d2, best_l, best_c

    def _fan_refine(self, p, state, allowed):
        """A walk that stops on a vertex may have missed a closer face around it: try the
        vertex's whole fan, and walk on from the best face (`fan_rounds` times)."""
        o = self._o
        frame = self._posed_mesh()[0]
        best_f, best_d2, best_l, best_c = state
        for _ in range(o.fan_rounds):
            at_v = np.flatnonzero((best_l <= _ON_BORDER).sum(1) >= 2)
            if at_v.size == 0:
                break
            lv = best_l.take(at_v, axis=0)
            vid = o._F[best_f.take(at_v), np.argmax(lv, axis=1)]
            fan = o._fan.take(vid, axis=0)  # (m, K)
            m, K = fan.shape
            lam, cpt, nxt, d2 = closest_on_triangles(np.repeat(p.take(at_v, axis=0), K, axis=0),
                                                      frame, o._adj, fan.reshape(-1))
            d2 = d2.reshape(m, K)
            if allowed is not None:
                d2 = np.where(allowed[at_v[:, None], o._fpart.take(fan)], d2, np.inf)
            k = np.argmin(d2, axis=1)
            sb = np.arange(m) * K + k
            b = np.flatnonzero(d2.reshape(-1).take(sb) < best_d2.take(at_v) * (1 - 1e-6))
            if b.size == 0:
                break
            w = at_v.take(b)
            sb = sb.take(b)
            start = (fan.reshape(-1).take(sb), d2.reshape(-1).take(sb), lam.take(sb, axis=0),
                     cpt.take(sb, axis=0), nxt.take(sb))
            res = self._walk(p.take(w, axis=0), start, None if allowed is None else allowed[w])
            for dst, src in zip((best_f, best_d2, best_l, best_c), res):
                dst[w] = src
        return best_f, best_d2, best_l, best_c

    def _signed(self, p, state):
        """(signed distance, distance, unit outward gradient) from a walk's final state,
        signed by the pseudonormal of the closest feature: face, edge (its two faces) or
        vertex (angle-weighted)."""
        o = self._o
        _, fn, vn = self._posed_mesh()
        best_f, best_d2, best_l, best_c = state
        dist = np.sqrt(best_d2)
        nrm = fn.take(best_f, axis=0)
        nzero = (best_l <= _ON_BORDER).sum(1)
        edge = np.flatnonzero(nzero == 1)
        if edge.size:
            k = np.argmin(best_l.take(edge, axis=0), axis=1)
            nb = o._adj[best_f.take(edge), k]
            nrm[edge] += np.where((nb >= 0)[:, None], fn.take(np.maximum(nb, 0), axis=0), 0.0)
        vert = np.flatnonzero(nzero >= 2)
        if vert.size:
            k = np.argmax(best_l.take(vert, axis=0), axis=1)
            nrm[vert] = vn.take(o._F[best_f.take(vert), k], axis=0)
        off = p - best_c
        sign = np.where(np.einsum("ni,ni->n", off, nrm) < 0, -1.0, 1.0).astype(np.float32)
        far = dist > 1e-6
        g = np.where(far[:, None], off * (sign / np.maximum(dist, 1e-12))[:, None], nrm)
        return sign * dist, dist, g


def _normalize(g: np.ndarray) -> None:
    """Scale the rows of g (n, 3) to unit length in place (zero rows stay zero)."""
    nrm = np.sqrt(np.einsum("ni,ni->n", g, g))
    np.divide(g, np.maximum(nrm, 1e-12)[:, None], out=g)


def sdf_naive_min(sdf: PartSDF, points, G) -> np.ndarray:
    """Baseline: every point through all 24 grids rigidly (no culling), minimum of the values.

    The COAP-style combination the issue suggests first. It is slow (no culling) and wrong
    near joints, where LBS blends the parts (kept for the benchmark and as a measured
    counter-example in the tests).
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
