"""Bake the per-part signed distance grids that `collision.sdf.fast` reads (tooling only; needs igl).

For every joint j, in its rest-aligned local frame (rest coordinates minus the rest joint):

- a box around the vertices j dominates, inflated by ``margin``, sampled every ``spacing``;
- at each node, the signed distance to S_j, the part of the rest surface j influences (faces
  with a vertex whose weight for j is at least ``tau``), not to the whole body: a point in
  front of the left thigh must not see the right thigh, which sits there only at rest.
  Open patches are signed by pseudonormals, closed shells (eyes, teeth) by winding number,
  and the shells are united with ``min``;
- a node is *invalid* where its closest point lies on a face touching the open border of S_j
  and the offset to it is oblique (the projection leaves S_j there), so that its sign means
  nothing. Cells with an invalid corner read NaN at query time: that part offers no rigid
  answer there;
- the closest face f on S_j of each node, stored as f, or as -1-f where that face moves
  rigidly with j. In blend zones the runtime starts an exact local search on the posed mesh
  from that face.

Values are stored as int8 with a sinh companding (0.15 mm steps at the surface, 1.2 mm at
3 cm, 0.26 m range); -128 marks invalid nodes.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import asdict, dataclass

import numpy as np

from gnochi_core.collision.sdf.asset import PART_SDF_FORMAT
from gnochi_core.collision.sdf.exact import MeshSDF, _igl, mesh_components

__all__ = ["BakeConfig", "bake_part_sdf", "body_fingerprint", "encode_values", "decode_table"]

log = logging.getLogger(__name__)

INVALID_CODE = -128


@dataclass(frozen=True)
class BakeConfig:
    """Bake parameters (saved as JSON in the asset's ``meta``).

    spacing: grid step (m); margin: box inflation around a part's dominant vertices (m);
    tau: weight above which a face belongs to a part's surface S_j; cos_valid: below this
    cosine between the offset and the surface normal, a projection onto S_j's border is
    oblique (invalid node); rigid: weight above which a face moves rigidly with its part
    (error <= (1 - rigid) x the neighbour's displacement, ~1 mm); compand_a, compand_c: int8
    companding ``d = a sinh(code / c)``.
    """

    spacing: float = 0.005
    margin: float = 0.04
    tau: float = 0.05
    cos_valid: float = 0.8
    rigid: float = 0.98
    compand_a: float = 0.004
    compand_c: float = 26.0

    def to_dict(self) -> dict:
        return asdict(self)


def encode_values(d: np.ndarray, a: float, c: float) -> np.ndarray:
    """Signed distances (m) -> int8 codes in [-127, 127]: code = round(c * asinh(d / a))."""
    return np.clip(np.rint(c * np.arcsinh(np.asarray(d, np.float64) / a)), -127, 127).astype(
        np.int8
    )


def decode_table(a: float, c: float) -> np.ndarray:
    """(256,) float32 lookup table indexed by ``code + 128``; code -128 (invalid) is NaN."""
    codes = np.arange(-128, 128, dtype=np.float64)
    out = a * np.sinh(codes / c)
    out[0] = np.nan
    return out.astype(np.float32)


def body_fingerprint(vertices, faces, weights) -> str:
    """sha256 of the rest mesh and weights (float32 / int32 bytes), to tie an asset to a body."""
    h = hashlib.sha256()
    for a, dt in ((vertices, np.float32), (faces, np.int32), (weights, np.float32)):
        h.update(np.ascontiguousarray(np.asarray(a), dtype=dt).tobytes())
    return h.hexdigest()


def _part_surface(W: np.ndarray, F: np.ndarray, j: int, tau: float) -> np.ndarray:
    """Face indices of S_j: faces with a vertex weighted >= tau for j, plus those j dominates."""
    wf = W[F, j]  # (F, 3)
    dom = W.argmax(1)[F]
    return np.nonzero((wf.max(1) >= tau) | np.any(dom == j, axis=1))[0]


def _boundary_vertices(faces: np.ndarray, nv: int) -> np.ndarray:
    """(nv,) bool: vertices on an edge that only one of these faces uses (the open border)."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    key = e[:, 0] * nv + e[:, 1]
    uniq, count = np.unique(key, return_counts=True)
    border = uniq[count == 1]
    out = np.zeros(nv, dtype=bool)
    out[border // nv] = True
    out[border % nv] = True
    return out


def _lattice(vmin, vmax, origin_shift, h, margin):
    lo = np.floor((vmin - margin) / h)
    hi = np.ceil((vmax + margin) / h)
    shape = (hi - lo + 1).astype(np.int64)
    origin = lo * h - origin_shift  # in the part's local frame
    return origin, shape


def _nodes(origin_world, shape, h):
    axes = [origin_world[a] + h * np.arange(shape[a]) for a in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    return g.reshape(-1, 3)


def _restricted_distance(nodes, V, F, VN, sub, comp_of, comps):
    """Signed distance from nodes to the face set ``sub`` (union over its shells), the closest
    face and a 'reliable sign' flag (orthogonal projection, or a closed shell)."""
    igl = _igl()
    n = len(nodes)
    best = np.full(n, np.inf)
    face = np.zeros(n, dtype=np.int64)
    cp = np.zeros((n, 3))
    closed_win = np.zeros(n, dtype=bool)
    for c in np.unique(comp_of[sub]):
        fc = sub[comp_of[sub] == c]
        closed = len(fc) == len(comps[c])
        if closed:
            s, cpp, _, ff = MeshSDF(V, F[fc], union=False).query(nodes, closest=True)
        else:
            s, ff, cpp, _ = igl.signed_distance(
                nodes, V, np.ascontiguousarray(F[fc]), igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL
            )
        better = s < best
        best[better] = s[better]
        face[better] = fc[ff[better]]
        cp[better] = cpp[better]
        closed_win[better] = closed
    # Reliability: the offset to the closest point is along the (smooth) surface normal there.
    tri = V[F[face]]
    lam = igl.barycentric_coordinates(cp, tri[:, 0].copy(), tri[:, 1].copy(), tri[:, 2].copy())
    nrm = np.einsum("nk,nka->na", lam, VN[F[face]])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    off = nodes - cp
    dist = np.linalg.norm(off, axis=1)
    cos = np.abs(np.einsum("na,na->n", off, nrm)) / np.maximum(dist, 1e-12)
    return best, face, cos, dist, closed_win


def bake_part_sdf(body, config: BakeConfig | None = None) -> dict:
    """Arrays of a `gnochi-part-sdf/1` asset for a BodyData (mean shape). Takes ~30 s."""
    igl = _igl()
    cfg = config or BakeConfig()
    h = cfg.spacing
    V = np.ascontiguousarray(body.v_template, dtype=np.float64)
    F = np.ascontiguousarray(body.faces, dtype=np.int64)
    W = np.asarray(body.weights, dtype=np.float64)
    J = np.asarray(body.J_regressor, dtype=np.float64) @ V
    nj = W.shape[1]
    comps = mesh_components(F)
    comp_of = np.zeros(len(F), dtype=np.int64)
    for c, fc in enumerate(comps):
        comp_of[fc] = c
    VN = igl.per_vertex_normals(V, F)
    dom = W.argmax(1)
    values, vshapes, origins, faces_out = [], [], [], []
    stats = []
    t0 = time.perf_counter()
    for j in range(nj):
        own = dom == j
        if own.sum() < 4:
            raise ValueError(f"joint {j} dominates only {own.sum()} vertices; cannot bake its grid")
        origin, shape = _lattice(V[own].min(0), V[own].max(0), J[j], h, cfg.margin)
        nodes = _nodes(origin + J[j], shape, h)
        sub = _part_surface(W, F, j, cfg.tau)
        d, face, cos, dist, closed = _restricted_distance(nodes, V, F, VN, sub, comp_of, comps)
        # The sign is only unreliable where the projection leaves S_j through its open border.
        on_border = _boundary_vertices(F[sub], len(V))[F[face]].any(axis=1)
        valid = closed | ~on_border | (dist < 0.5 * h) | (cos >= cfg.cos_valid)
        code = encode_values(d, cfg.compand_a, cfg.compand_c)
        code[~valid] = INVALID_CODE
        values.append(code)
        vshapes.append(shape)
        origins.append(origin)
        # closest-face grid: f, or -1-f where face f moves rigidly with j
        rigid = np.all(W[F[face], j] >= cfg.rigid, axis=-1)
        fdt = np.int16 if len(F) < 32767 else np.int32
        faces_out.append(np.where(rigid, -1 - face, face).astype(fdt))
        stats.append((int(np.prod(shape)), float(valid.mean()), float(rigid.mean())))
        log.info(
            "part %2d: grid %s, %.1f%% valid, %.1f%% rigid faces, %.1fs",
            j,
            tuple(shape),
            100 * valid.mean(),
            100 * rigid.mean(),
            time.perf_counter() - t0,
        )
    # sparse skinning weights (every nonzero of the body; SMPL-like bodies have <= 8 per vertex)
    k = int(max(1, (W > 0).sum(1).max()))
    widx = np.argsort(-W, axis=1)[:, :k]
    wval = np.take_along_axis(W, widx, 1)
    voff = np.concatenate([[0], np.cumsum([v.size for v in values])])
    meta = {
        "config": cfg.to_dict(),
        "body_kind": getattr(body, "kind", "?"),
        "parts": [{"nodes": n, "valid": v, "rigid": r} for n, v, r in stats],
        "bake_seconds": round(time.perf_counter() - t0, 1),
    }
    return {
        "format": np.array(PART_SDF_FORMAT),
        "meta": np.array(json.dumps(meta, sort_keys=True)),
        "body_sha256": np.array(body_fingerprint(body.v_template, body.faces, body.weights)),
        "spacing": np.float64(h),
        "compand": np.array([cfg.compand_a, cfg.compand_c]),
        "origins": np.asarray(origins, dtype=np.float64),
        "shapes": np.asarray(vshapes, dtype=np.int64),
        "value_offsets": voff.astype(np.int64),
        "values": np.concatenate(values),
        "face_grid": np.concatenate(faces_out),
        "rest_joints": J.astype(np.float64),
        "parents": np.asarray(body.parents, dtype=np.int64),
        "rest_vertices": V.astype(np.float32),
        "faces": F.astype(np.int32),
        "weight_index": widx.astype(np.uint8),
        "weight_value": wval.astype(np.float32),
    }
