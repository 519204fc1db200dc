"""Signed-distance back ends for the penalty resolver.

A back end answers one question about a posed body (a `PosedBody`):
``query(posed, points, parts=None) -> (d (n,), normals (n, 3), weights (n, 24) or None)``:
the signed distance of world points to that body (negative inside), the outward unit normal
at the closest surface point, and the LBS weights of that closest point (how it moves with
the body's joints; None when the back end cannot tell, and the resolver then uses the
nearest capsule's part). ``parts`` (n, 24) bool limits each point to some parts of the body
(``supports_parts``): the resolver tests a body's vertices against its own non-adjacent parts
that way.

`ExactSdf` uses libigl (exact distance to the posed mesh; imported lazily, training and tooling
only). `FastSdf` uses the articulated per-part grids of `collision.sdf.fast` (numpy only; the path the
Blender runtime and the copilot's exact refine take).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["PosedBody", "ExactSdf", "FastSdf", "make_backend", "fast_available", "SDF_KINDS"]

SDF_KINDS = ("auto", "fast", "rigid", "exact")


@dataclass
class PosedBody:
    """One body at one solver step. vertices (V, 3); G (24, 4, 4) FK world transforms."""

    vertices: np.ndarray
    G: np.ndarray
    cache: dict


class ExactSdf:
    """Exact distance to the posed body shell (its largest closed component) through libigl.

    The eyes and teeth are separate closed shells inside the head and are skipped: a point
    inside them is inside the head. Each query builds igl's tree on the faces within
    `margin` of the query points' bounding box only (a few thousand of the 27k), and signs by
    pseudonormal: correct on the one closed shell, and 10x cheaper than building the full
    mesh's trees at every step (the toes' self-overlap, where pseudonormals can err, does not
    decide a resolve). Points deeper than `margin` inside get a distance of at most `margin`.
    """

    kind = "exact"
    supports_parts = False

    def __init__(self, faces: np.ndarray, weights: np.ndarray, margin: float = 0.12):
        from gnochi_core.collision.sdf.exact import mesh_components

        faces = np.asarray(faces, dtype=np.int64)
        self._faces = np.ascontiguousarray(faces[mesh_components(faces)[0]])
        self._weights = np.asarray(weights, dtype=np.float64)
        self.margin = float(margin)

    def query(self, posed: PosedBody, points: np.ndarray, parts=None):
        """points (n, 3) -> (d (n,), normals (n, 3), closest-point weights (n, 24))."""
        if parts is not None:
            raise ValueError("the exact SDF back end cannot limit queries to parts; use sdf='fast'")
        if len(points) == 0:
            return np.zeros(0), np.zeros((0, 3)), np.zeros((0, self._weights.shape[1]))
        import igl

        v = np.ascontiguousarray(posed.vertices, dtype=np.float64)
        lo, hi = points.min(0) - self.margin, points.max(0) + self.margin
        vin = np.all((v >= lo) & (v <= hi), axis=1)
        faces = self._faces[vin[self._faces].any(1)]
        if len(faces) == 0:  # nothing of the body within the margin: all far outside
            n = len(points)
            return (
                np.full(n, self.margin),
                np.tile([0.0, 1.0, 0.0], (n, 1)),
                np.zeros((n, self._weights.shape[1])),
            )
        faces = np.ascontiguousarray(faces)
        d, fi, cp, pn = igl.signed_distance(
            np.ascontiguousarray(points, dtype=np.float64),
            v,
            faces,
            igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL,
        )
        off = points - cp
        dist = np.linalg.norm(off, axis=1)
        use_off = dist > 1e-7
        nrm = np.array(pn, dtype=np.float64)
        sgn = np.where(d < 0, -1.0, 1.0)
        nrm[use_off] = off[use_off] / dist[use_off, None] * sgn[use_off, None]
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
        tri = faces[fi]
        bary = _barycentric(cp, v[tri])
        w = np.einsum("nk,nkj->nj", bary, self._weights[tri])
        return np.asarray(d, dtype=np.float64), nrm, w


class FastSdf:
    """The numpy per-part SDF grids of `collision.sdf.fast` (numpy only; parts masks supported).
    blend=False is kind "rigid": the grids as rigid parts, no blend-zone walk (faster,
    approximate near joints; see `PartSDF.pose`)."""

    supports_parts = True

    def __init__(self, part_sdf, weights: np.ndarray, blend: bool = True):
        self.part_sdf = part_sdf
        self.blend = bool(blend)
        self.kind = "fast" if self.blend else "rigid"
        self._nj = np.asarray(weights).shape[1]

    def query(self, posed: PosedBody, points: np.ndarray, parts=None):
        from gnochi_core.collision.resolver.fast_adapter import fast_query

        d, n = fast_query(self.part_sdf, posed, points, parts, blend=self.blend)
        return d, n, None


def _barycentric(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (n, 3) of points p (n, 3) in triangles tri (n, 3, 3), clipped."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, p - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) > 1e-30, den, 1e-30)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    out = np.stack([1.0 - v - w, v, w], axis=1)
    out = np.clip(out, 0.0, 1.0)
    return out / np.maximum(out.sum(1, keepdims=True), 1e-12)


def fast_available(body) -> bool:
    """Whether the numpy SDF grids exist for this body (module and baked asset)."""
    try:
        from gnochi_core.collision.resolver.fast_adapter import load_part_sdf

        load_part_sdf(body)
    except (ImportError, FileNotFoundError, ValueError):
        return False
    return True


def make_backend(kind: str, body):
    """A back end for a `Body`: "fast" (numpy grids, needs the SDF asset), "rigid" (the same
    grids as rigid parts), "exact" (igl), or "auto" (fast when its grids load for this body,
    else exact)."""
    if kind == "auto":
        kind = "fast" if fast_available(body) else "exact"
        if kind == "exact":
            log.info("resolver: numpy SDF grids unavailable for this body; using libigl")
    if kind == "exact":
        return ExactSdf(body.faces, body.weights)
    if kind in ("fast", "rigid"):
        from gnochi_core.collision.resolver.fast_adapter import load_part_sdf

        return FastSdf(load_part_sdf(body), body.weights, blend=kind == "fast")
    raise ValueError(f"sdf must be one of {SDF_KINDS}, got {kind!r}")
