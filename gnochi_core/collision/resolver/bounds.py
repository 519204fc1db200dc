"""Distance bounds that spare the resolver's SDF queries from step to step (pure numpy)."""

from __future__ import annotations

import numpy as np

from gnochi_core.util.arrays import put_rows, row_norms

__all__ = ["DistanceBounds"]


class DistanceBounds:
    """Lower bounds on vertex distances to the other body (or to the vertex's own
    non-adjacent parts), carried from step to step so that of the vertices the capsules keep,
    only those that may have come near are queried again.

    Everything is measured in the other body's root frame (a rigid motion of both bodies
    changes no distance). When a vertex is queried its bound is its distance (less 1 mm of
    grid slack, at most the grids' band) and its position is recorded; later the bound drops
    by how far the vertex has moved since, plus how far any vertex of the other body may have
    moved since (the running sum of each iteration's largest move). Vertices never queried
    have no bound (-inf)."""

    _FAR = 0.03  # the grids' "far" answer: farther than their band (4 cm)
    _SLACK = 1.0e-3

    def __init__(self):
        self._state = {}  # key -> [lb, pos (V, 3), moved_at_query (V,)]
        self._motion = {}  # body -> (own-frame vertices, running max-motion sum)

    def motion(self, b: int, posed) -> float:
        """Running sum of body b's largest vertex move (own root frame); call once per body
        and iteration, in order."""
        local = _local(posed, posed)
        prev = self._motion.get(b)
        total = 0.0 if prev is None else prev[1] + float(row_norms(local - prev[0]).max())
        self._motion[b] = (local, total)
        return total

    def hooks(self, s: int, o: int, posed, threshold):
        """(keep, culled) callbacks for `BodyModel.near` / `self_candidates` on the vertices
        of body s against body o (o == s: its own parts)."""
        key = (s, o)

        def keep(idx):
            return self.select(key, idx, posed, threshold)

        def culled(idx, lb):
            self.store(key, idx, lb, posed)

        return keep, culled

    def select(self, key, candidates, posed, threshold) -> np.ndarray:
        """Of the candidate vertex indices, those whose bound is below `threshold`."""
        ps, po, o = posed[key[0]], posed[key[1]], key[1]
        candidates = np.asarray(candidates)
        st = self._state.get(key)
        if st is None or len(candidates) == 0:
            return candidates
        lb, pos, moved = st
        xs = _local(ps, po).take(candidates, axis=0)
        total = self._motion[o][1]
        bound = (
            lb.take(candidates)
            - row_norms(xs - pos.take(candidates, axis=0))
            - (total - moved.take(candidates))
        )
        return candidates[bound < threshold]

    def bound(self, key, idx):
        """The recorded bounds (n,) of vertices idx (-inf if never queried)."""
        st = self._state.get(key)
        return np.full(len(idx), -np.inf) if st is None else st[0][idx]

    def store(self, key, idx, d, posed):
        """Record distances d (or lower bounds on them) of vertices idx, found now."""
        ps, po, o = posed[key[0]], posed[key[1]], key[1]
        st = self._state.get(key)
        if st is None:
            nv = len(ps.vertices)
            st = [np.full(nv, -np.inf), np.zeros((nv, 3)), np.zeros(nv)]
            self._state[key] = st
        st[0][idx] = np.minimum(d, self._FAR) - self._SLACK
        put_rows(st[1], idx, _local(ps, po).take(idx, axis=0))
        st[2][idx] = self._motion[o][1]


def _local(ps, po) -> np.ndarray:
    """All vertices (V, 3) of posed body ps in the root frame of posed body po, computed once
    per pair of poses: the bounds of one iteration gather their rows from it instead of
    transforming each subset again. Kept in ps.cache, one slot for ps's own frame and one
    for the other body's latest pose (a fixed body is posed once and meets many)."""
    slots = ps.cache.setdefault("root_local", {})
    own = po is ps
    hit = slots.get(own)
    if hit is None or hit[0] is not po:
        hit = (po, _root_local(ps.vertices, po.G))
        slots[own] = hit
    return hit[1]


def _root_local(x: np.ndarray, G: np.ndarray) -> np.ndarray:
    """World points (n, 3) in the frame of a body's root joint (G[0])."""
    t = G[0, :3, 3]
    rel = np.empty_like(x)
    for k in range(3):  # x - t, a column at a time (a (n, 3) - (3,) broadcast is 3x slower)
        np.subtract(x[:, k], t[k], out=rel[:, k])
    return rel @ G[0, :3, :3]
