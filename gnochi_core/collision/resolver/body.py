"""What the penalty resolver needs of a Body, computed once per body (pure numpy).

`BodyModel` holds the rest vertices and joints, LBS weights, subtree matrix, the face ring of
every vertex (for vertex normals) and capsule inflations for culling: it poses the body from
rotation matrices (no axis-angle round trip) and picks the vertices that may touch the other
body (`near`).
"""

from __future__ import annotations

import numpy as np

from gnochi_core.body import kinematics as K
from gnochi_core.body.skeleton import NUM_JOINTS
from gnochi_core.collision.capsules import capsule_distance_matrix
from gnochi_core.collision.resolver.kinematics import subtree_matrix
from gnochi_core.util.arrays import cols_max, cols_min, cross3, in_box, sum3

__all__ = ["BodyModel"]


class BodyModel:
    """What the solver needs of a Body, computed once: rest vertices, weights, subtrees,
    capsule inflation for culling."""

    def __init__(self, body, betas=None):
        self.body = body
        self.parents = np.asarray(body.parents)
        self.sub = subtree_matrix(self.parents)
        self.weights = np.asarray(body.weights, dtype=np.float64)
        self.rest_vertices = np.asarray(body.rest_vertices(betas), dtype=np.float64)
        self.rest_joints = np.asarray(body.rest_joints(betas), dtype=np.float64)
        # coordinate-major copies for `_skin`
        self._weights_t = np.ascontiguousarray(self.weights.T)
        self._rest_vertices_t = np.ascontiguousarray(self.rest_vertices.T)
        self.posedirs = body.data.posedirs
        caps = body.data.capsules
        self.capsules = None if caps is None else np.asarray(caps, dtype=np.float64)
        self.capsule_inflation = None
        nv = self.rest_vertices.shape[0]
        self.faces = np.asarray(body.faces, dtype=np.int64)
        self.vertex_faces = _vertex_faces(self.faces, nv)
        self.mass_sample = np.linspace(0, nv - 1, min(nv, 600)).astype(np.int64)
        if self.capsules is not None:
            G, _ = K.forward_kinematics(
                np.broadcast_to(np.eye(3), (NUM_JOINTS, 3, 3)), self.rest_joints, self.parents
            )
            dist = self._capsule_distances(self.rest_vertices, G)
            self.home = dist.argmin(1)  # the capsule each vertex hugs
            self.part_vertices = [np.flatnonzero(self.home == j) for j in range(NUM_JOINTS)]
            excess = dist[np.arange(nv), self.home]
            infl = np.zeros(NUM_JOINTS)
            np.maximum.at(infl, self.home, excess)
            # 1 cm for posing (LBS stretches the skin a little away from the bones)
            self.capsule_inflation = np.maximum(infl, 0.0) + 0.01
        self.self_pairs = self_collision_pairs()

    def _capsule_distances(self, points: np.ndarray, G: np.ndarray, which=None) -> np.ndarray:
        """(n, k) distance of points to posed capsule surfaces (negative inside); which: the
        k capsule indices (default all 24). A transposed view of `_capsule_distances_t`."""
        return self._capsule_distances_t(points, G, which).T

    def _capsule_distances_t(self, points: np.ndarray, G: np.ndarray, which=None) -> np.ndarray:
        """(k, n) distances as `_capsule_distances`, capsule-major: this runs on thousands of
        points per step, and with one long row per capsule the per-capsule constants
        broadcast along rows and the minimum over capsules is a reduction over rows (in the
        point-major layout both run one short row of k at a time, 4x slower)."""
        which = np.arange(NUM_JOINTS) if which is None else np.asarray(which)
        seg = self._segments(G)[which]
        a, ab = seg[:, 0], seg[:, 1] - seg[:, 0]
        den = np.maximum((ab * ab).sum(1), 1e-12)[:, None]
        # matmuls only: rel . ab and |rel|^2 with rel = p - a; then, in place,
        # t = clip(rel.ab / den, 0, 1), d2 = |rel|^2 - 2 t rel.ab + t^2 den
        pt = np.ascontiguousarray(points.T)  # BLAS is 4x slower on the strided view
        rel_ab = ab @ pt
        rel_ab -= (a * ab).sum(1)[:, None]
        d2 = (2.0 * a) @ pt
        np.subtract(sum3(points * points), d2, out=d2)
        d2 += (a * a).sum(1)[:, None]
        t = rel_ab / den
        np.maximum(t, 0.0, out=t)
        np.minimum(t, 1.0, out=t)
        rel_ab *= t
        rel_ab *= 2.0  # (2 t) rel.ab: doubling is exact
        d2 -= rel_ab
        t *= t
        t *= den
        d2 += t
        np.maximum(d2, 0.0, out=d2)
        np.sqrt(d2, out=d2)
        d2 -= self.capsules[which, 6][:, None]
        return d2

    def vertex_normals(self, verts: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Unit area-weighted normals (n, 3) of vertices idx of a posed mesh verts (V, 3)."""
        vf = self.vertex_faces.take(idx, axis=0)  # (n, D), -1 = none
        corners = self.faces.take(np.maximum(vf, 0), axis=0)  # (n, D, 3)
        tri = verts.take(corners.reshape(-1), axis=0).reshape(corners.shape + (3,))  # (n, D, 3, 3)
        fn = cross3(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0])
        fn[vf < 0] = 0.0
        n = fn.sum(1)
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)

    def pose(self, rot: np.ndarray, transl: np.ndarray):
        """rot (24, 3, 3) parent-local, transl (3,) -> (vertices (V, 3), G, A) world frame."""
        G, _ = K.forward_kinematics(rot, self.rest_joints, self.parents)
        A = K.skinning_transforms(G, self.rest_joints)
        if self.posedirs is None:
            v_t = self._rest_vertices_t
        else:
            v_t = np.ascontiguousarray(
                (self.rest_vertices + K.pose_correctives(rot, self.posedirs)).T
            )
        verts = _skin(v_t, self._weights_t, A, transl)
        G[:, :3, 3] += transl
        A[:, :3, 3] += transl
        return verts, G, A

    def near(
        self,
        points: np.ndarray,
        G_self: np.ndarray,
        verts_other: np.ndarray,
        G_other: np.ndarray,
        band: float,
        keep=None,
        culled=None,
    ) -> np.ndarray:
        """Indices of this body's posed vertices `points` that may lie within `band` of the
        other body: inside its bounding box grown by `band`, on a part whose inflated capsule
        comes within `band` of the other's, and near one of the other's inflated capsules.

        keep: optional filter (indices -> indices) run before the per-vertex capsule test
        (the resolver's distance bounds); culled: optional callback (indices, lower bounds)
        told which vertices the capsule test dropped and how far off they are at least."""
        lo, hi = cols_min(verts_other) - band, cols_max(verts_other) + band
        if self.capsules is None:
            return np.flatnonzero(in_box(points, lo, hi))
        seg_s = self._segments(G_self)
        seg_o = self._segments(G_other)
        rad = self.capsules[:, 6] + self.capsule_inflation
        D = capsule_distance_matrix(seg_s, rad, seg_o, rad)  # (24, 24)
        parts = np.flatnonzero(D.min(1) < band)
        if len(parts) == 0:
            return np.zeros(0, dtype=np.int64)
        idx = np.concatenate([self.part_vertices[j] for j in parts])
        idx = idx[in_box(points.take(idx, axis=0), lo, hi)]
        if keep is not None:
            idx = keep(idx)
        if len(idx) == 0:
            return idx
        others = np.flatnonzero(D[parts].min(0) < band)
        d = self._capsule_distances_t(points.take(idx, axis=0), G_other, others)
        d -= self.capsule_inflation[others][:, None]
        dmin = d.min(0)
        ok = dmin < band
        if culled is not None:
            culled(idx[~ok], dmin[~ok])
        return idx[ok]

    def nearest_part(self, points: np.ndarray, G: np.ndarray, allowed=None) -> np.ndarray:
        """(n,) index of the posed capsule nearest each point (the part a surface point rides
        on); allowed: (n, 24) bool limiting the choice, or None. Without capsules, -1."""
        if self.capsules is None or len(points) == 0:
            return np.full(len(points), -1, dtype=np.int64)
        d = self._capsule_distances_t(points, G)
        if allowed is not None:
            d = np.where(allowed.T, d, np.inf)
        return d.argmin(0)

    def self_candidates(
        self, points: np.ndarray, G: np.ndarray, band: float, keep=None, culled=None
    ):
        """Vertices that may lie inside a non-adjacent part of their own body.

        Returns (idx (n,), parts (n, 24) bool): for each candidate vertex, the non-adjacent
        parts (`self_pairs`) whose inflated capsule comes within `band` of it. keep, culled:
        as in `near`."""
        empty = np.zeros(0, dtype=np.int64), np.zeros((0, NUM_JOINTS), dtype=bool)
        if self.capsules is None:
            return empty
        seg = self._segments(G)
        rad = self.capsules[:, 6] + self.capsule_inflation
        D = capsule_distance_matrix(seg, rad, seg, rad)
        close = (D < band) & self.self_pairs
        parts = np.flatnonzero(close.any(1))
        if len(parts) == 0:
            return empty
        idx = np.concatenate([self.part_vertices[j] for j in parts])
        if keep is not None:
            idx = keep(idx)
        cols = np.flatnonzero(close.any(0))
        d = self._capsule_distances_t(points.take(idx, axis=0), G, cols)  # (k, n)
        d -= self.capsule_inflation[cols][:, None]
        pair = close.T[cols][:, self.home.take(idx)]  # (k, n): the vertex's part and capsule k
        hit = (d < band) & pair
        ok = hit.any(0)
        if culled is not None:
            out = ~ok
            culled(idx[out], np.where(pair[:, out], d[:, out], np.inf).min(0, initial=np.inf))
        mask = np.zeros((int(ok.sum()), NUM_JOINTS), dtype=bool)
        mask[:, cols] = hit[:, ok].T
        return idx[ok], mask

    def _segments(self, G: np.ndarray) -> np.ndarray:
        ends = self.capsules[:, :6].reshape(NUM_JOINTS, 2, 3)
        return ends @ np.swapaxes(G[:, :3, :3], -1, -2) + G[:, None, :3, 3]  # (24, 2, 3)


def _skin(v_t: np.ndarray, weights_t: np.ndarray, A: np.ndarray, transl: np.ndarray) -> np.ndarray:
    """``K.lbs(v, weights, A) + transl`` (V, 3), the same arithmetic in the same order, in a
    coordinate-major layout: v_t (3, V) rest vertices, weights_t (24, V) C-contiguous.

    `K.lbs` reads the transposed weights and the vertices through strided views and adds
    its (3, V) offsets to (V, 3) vertices; here every pass runs on contiguous rows and one
    transpose at the end gives the (V, 3) array the resolver gathers rows from (1.5x faster
    per pose; the resolver poses both bodies every iteration)."""
    nj = A.shape[0]
    delta = A[:, :3, :].copy()
    delta[:, :, :3] -= np.eye(3)
    T = np.swapaxes(delta.reshape(nj, 12), 0, 1) @ weights_t  # (12, V) blended 3x4 rows
    off = T[0::4] * v_t[0:1]
    off += T[1::4] * v_t[1:2]
    off += T[2::4] * v_t[2:3]
    off += T[3::4]
    off += v_t
    off += np.asarray(transl, dtype=np.float64)[:, None]
    return np.ascontiguousarray(off.T)


def self_collision_pairs() -> np.ndarray:
    """(24, 24) bool: joint pairs whose overlap is a self-intersection, not a skin fold.

    The regions and adjacency of the exact check (`metrics.SELF_GROUPS`, `SELF_ADJACENT`):
    overlap inside one region (the torso with neck, head and collars; a limb segment) or
    between adjacent regions (armpit, elbow, hip, knee) is natural folding; a hand in the
    belly, a forearm through the chest or one thigh through the other is not."""
    from gnochi_core.collision.metrics.check import group_adjacency, joint_groups

    g = joint_groups()
    return ~group_adjacency()[g[:, None], g[None, :]]


def _vertex_faces(faces: np.ndarray, nv: int) -> np.ndarray:
    """(V, D) faces around each vertex, padded with -1 (D = the largest valence)."""
    flat = faces.reshape(-1)
    order = np.argsort(flat, kind="stable")
    counts = np.bincount(flat, minlength=nv)
    start = np.cumsum(counts) - counts
    slot = np.arange(flat.size) - np.repeat(start, counts)
    out = np.full((nv, max(int(counts.max()), 1)), -1, dtype=np.int64)
    out[flat[order], slot] = order // 3
    return out
