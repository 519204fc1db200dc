"""Distance bounds that spare the resolver's SDF queries from step to step (pure numpy)."""

from __future__ import annotations

import numpy as np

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
        local = _root_local(posed.vertices, posed.G)
        prev = self._motion.get(b)
        total = 0.0 if prev is None else prev[1] + float(np.sqrt(((local - prev[0]) ** 2).sum(1).max()))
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
        xs = _root_local(ps.vertices[candidates], po.G)
        total = self._motion[o][1]
        bound = lb[candidates] - np.sqrt(((xs - pos[candidates]) ** 2).sum(1)) - (total - moved[candidates])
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
        st[1][idx] = _root_local(ps.vertices[idx], po.G)
        st[2][idx] = self._motion[o][1]


def _root_local(x: np.ndarray, G: np.ndarray) -> np.ndarray:
    """World points (n, 3) in the frame of a body's root joint (G[0])."""
    return (x - G[0, :3, 3]) @ G[0, :3, :3]
