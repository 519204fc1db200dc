"""Blend-zone walk of the fast part SDF on the LBS-posed mesh (numpy only; runs in Blender).

Near a joint LBS bends the surface away from every rigid copy of a part's grid, so a
blend-zone candidate (a point whose nearest grid node's closest rest face does not move
rigidly with the part) is answered on the posed mesh instead (`gnochi_core.collision.sdf.fast`,
step 2 of its docstring): `BlendZoneWalk._propose` picks a start face near the point's LBS
preimage, `_walk` walks the posed mesh greedily towards the point, `_fan_refine` tries the
whole fan of a vertex a walk stopped on, and `_signed` signs the result by the posed mesh's
pseudonormals.
"""

from __future__ import annotations

import numpy as np

from gnochi_core.collision.sdf.grid_layout import _Part
from gnochi_core.collision.sdf.kernels import (
    apply_inverse,
    closest_on_triangles,
    face_at,
    trilinear,
)

__all__ = ["BlendZoneWalk"]

#: barycentric coordinates below this put the closest point on an edge / at a vertex
_ON_BORDER = 1e-4


class BlendZoneWalk:
    """The blend-zone half of `PosedPartSDF` (a base class of it): the LBS-posed mesh and
    the walk on it.

    The host sets ``_o`` (its `PartSDF`), ``_A`` (24, 12) (the joints' skinning transforms as
    rows of 3x4 blocks) and the caches ``_Mv`` and ``_mesh`` (None until first use).
    """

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
        |b-a|^2, (b-a).(c-a), |c-a|^2] (F, 12) and unit face normals (F, 3). The vertex
        normals that sign a walk ending on a vertex are computed for those vertices only
        (`_vertex_normals`)."""
        if self._mesh is None:
            o = self._o
            V, M = o._rest_v, self._M
            # coordinate-major: each posed coordinate and each corner's gather is one
            # contiguous row (4x faster than the same arithmetic on (F, 3) views)
            P = [
                M[:, 4 * r] * V[:, 0]
                + M[:, 4 * r + 1] * V[:, 1]
                + M[:, 4 * r + 2] * V[:, 2]
                + M[:, 4 * r + 3]
                for r in range(3)
            ]
            a = [x.take(o._F_t[0]) for x in P]
            ab = [x.take(o._F_t[1]) - ai for x, ai in zip(P, a)]
            ac = [x.take(o._F_t[2]) - ai for x, ai in zip(P, a)]
            frame = np.empty((len(a[0]), 12), dtype=np.float32)
            for k in range(3):
                frame[:, k], frame[:, 3 + k], frame[:, 6 + k] = a[k], ab[k], ac[k]
            frame[:, 9] = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2]
            frame[:, 10] = ab[0] * ac[0] + ab[1] * ac[1] + ab[2] * ac[2]
            frame[:, 11] = ac[0] * ac[0] + ac[1] * ac[1] + ac[2] * ac[2]
            fn = np.empty((len(a[0]), 3), dtype=np.float32)
            fn[:, 0] = ab[1] * ac[2] - ab[2] * ac[1]
            fn[:, 1] = ab[2] * ac[0] - ab[0] * ac[2]
            fn[:, 2] = ab[0] * ac[1] - ab[1] * ac[0]
            fn /= np.maximum(np.sqrt(np.einsum("ni,ni->n", fn, fn)), 1e-20)[:, None]
            self._mesh = (frame, fn)
        return self._mesh

    def _vertex_normals(self, vid: np.ndarray) -> np.ndarray:
        """(m, 3) angle-weighted unit normals of posed vertices vid (m,): the pseudonormals
        that sign distances exactly on a closed mesh that does not intersect itself
        (Baerentzen and Aanaes 2005). Each sums its fan's face normals, weighted by the
        face's angle at the vertex (`vertex_normals_reference` sums every face's corners)."""
        o = self._o
        frame, fn = self._posed_mesh()
        fan = o._fan.take(vid, axis=0)  # (m, K), padded by repeating the first face
        m, k = fan.shape
        real = (fan != fan[:, :1]) | (np.arange(k) == 0)[None, :]
        fr = frame.take(fan.reshape(-1), axis=0).reshape(m, k, 12)
        ab, ac = fr[..., 3:6], fr[..., 6:9]
        corner = np.argmax(o._F.take(fan, axis=0) == vid[:, None, None], axis=2)  # (m, K)
        # the two edges leaving the vertex: at a (b-a, c-a), at b (c-b, a-b), at c (a-c, b-c)
        u = np.where((corner == 0)[..., None], ab, np.where((corner == 1)[..., None], ac - ab, -ac))
        w = np.where((corner == 0)[..., None], ac, np.where((corner == 1)[..., None], -ab, ab - ac))
        cos = np.einsum("mki,mki->mk", u, w) / np.maximum(
            np.sqrt(np.einsum("mki,mki->mk", u, u) * np.einsum("mki,mki->mk", w, w)), 1e-20
        )
        ang = np.where(real, np.arccos(np.clip(cos, -1.0, 1.0)), 0.0)
        n = np.einsum("mk,mki->mi", ang, fn.take(fan, axis=0))
        return (n / np.maximum(np.sqrt(np.einsum("ni,ni->n", n, n)), 1e-20)[:, None]).astype(
            np.float32
        )

    def vertex_normals_reference(self) -> np.ndarray:
        """(V, 3) the angle-weighted normals of every posed vertex, summed over the corners
        of all faces at once: the slow, obvious twin of `_vertex_normals`."""
        o = self._o
        frame, fn = self._posed_mesh()
        F = o._F
        a, b, c = frame[:, 0:3], frame[:, 0:3] + frame[:, 3:6], frame[:, 0:3] + frame[:, 6:9]
        vn = np.zeros((o._rest_v.shape[0], 3))
        for k, (x, y, z) in enumerate(((a, b, c), (b, c, a), (c, a, b))):
            u, w = y - x, z - x
            cos = np.einsum("ni,ni->n", u, w) / np.maximum(
                np.sqrt(np.einsum("ni,ni->n", u, u) * np.einsum("ni,ni->n", w, w)), 1e-20
            )
            ang = np.arccos(np.clip(cos, -1.0, 1.0))
            for d in range(3):
                vn[:, d] += np.bincount(F[:, k], ang * fn[:, d], minlength=len(vn))
        return vn / np.maximum(np.sqrt(np.einsum("ni,ni->n", vn, vn)), 1e-20)[:, None]

    # ------------------------------------------------------------------ the walk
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
            lam, cpt, nxt, d2 = closest_on_triangles(
                np.repeat(p.take(at_v, axis=0), K, axis=0), frame, o._adj, fan.reshape(-1)
            )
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
            start = (
                fan.reshape(-1).take(sb),
                d2.reshape(-1).take(sb),
                lam.take(sb, axis=0),
                cpt.take(sb, axis=0),
                nxt.take(sb),
            )
            res = self._walk(p.take(w, axis=0), start, None if allowed is None else allowed[w])
            for dst, src in zip((best_f, best_d2, best_l, best_c), res):
                dst[w] = src
        return best_f, best_d2, best_l, best_c

    def _signed(self, p, state):
        """(signed distance, distance, unit outward gradient) from a walk's final state,
        signed by the pseudonormal of the closest feature: face, edge (its two faces) or
        vertex (angle-weighted)."""
        o = self._o
        fn = self._posed_mesh()[1]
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
            nrm[vert] = self._vertex_normals(o._F[best_f.take(vert), k])
        off = p - best_c
        sign = np.where(np.einsum("ni,ni->n", off, nrm) < 0, -1.0, 1.0).astype(np.float32)
        far = dist > 1e-6
        g = np.where(far[:, None], off * (sign / np.maximum(dist, 1e-12))[:, None], nrm)
        return sign * dist, dist, g
