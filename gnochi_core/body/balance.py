"""Standing balance of a posed body: soles, support polygon, centre of mass (numpy only).

- `solid_centroid(vertices, faces)`: the centre of mass of the closed mesh as a uniform
  solid (signed tetrahedra from the mesh's mean point), m;
- `sole_heights(vertices, regions)`: the lowest point (y) of each sole, m;
- `support_polygon(vertices, regions)`: the convex hull (xz) of the sole points near the floor;
- `outside_distance(p, hull)`: how far a point (xz) lies outside a convex polygon (0 inside);
- `balance(vertices, faces, regions)`: all of it for one pose (`Balance`).

Y is up and the floor is y = 0 (docs/contracts.md, "Frame and units"). Regions are the body's
``left_sole`` / ``right_sole`` vertex sets (`body.regions.body_regions`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "SOLE_CONTACT_M",
    "Balance",
    "solid_centroid",
    "sole_heights",
    "support_polygon",
    "convex_hull_2d",
    "outside_distance",
    "balance",
]

#: Sole points this close (m) above the lowest sole point bear weight: the support polygon.
SOLE_CONTACT_M = 0.015
_SOLES = ("left_sole", "right_sole")


@dataclass(frozen=True)
class Balance:
    """sole_heights (2,) m, left and right; com (3,) m; hull (k, 2) xz support polygon;
    com_outside_m: how far the centre of mass lies outside the hull, seen from above."""

    sole_heights: np.ndarray
    com: np.ndarray
    hull: np.ndarray
    com_outside_m: float


def solid_centroid(vertices, faces) -> np.ndarray:
    """(3,) centroid of the solid a closed, outward-oriented mesh bounds (uniform density)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    o = v.mean(0)
    a, b, c = v[f[:, 0]] - o, v[f[:, 1]] - o, v[f[:, 2]] - o
    vol = np.einsum("ij,ij->i", a, np.cross(b, c))  # 6x each tetrahedron's signed volume
    total = vol.sum()
    if abs(total) < 1e-12:
        return o
    return o + (vol[:, None] * (a + b + c)).sum(0) / (4.0 * total)


def sole_heights(vertices, regions) -> np.ndarray:
    """(2,) the lowest y of the left and the right sole."""
    v = np.asarray(vertices)
    return np.array([float(v[regions[s], 1].min()) for s in _SOLES])


def convex_hull_2d(points) -> np.ndarray:
    """(k, 2) the convex hull of points (n, 2), counter-clockwise (Andrew's monotone chain);
    fewer than 3 distinct points give those points."""
    p = np.unique(np.asarray(points, dtype=np.float64).reshape(-1, 2), axis=0)
    if len(p) < 3:
        return p

    def half(seq):
        out = []
        for q in seq:
            while len(out) >= 2:
                (ox, oy), (ax, ay) = out[-2], out[-1]
                if (ax - ox) * (q[1] - oy) - (ay - oy) * (q[0] - ox) > 0:
                    break
                out.pop()
            out.append((q[0], q[1]))
        return out

    lower, upper = half(p), half(p[::-1])
    return np.array(lower[:-1] + upper[:-1])


def support_polygon(vertices, regions) -> np.ndarray:
    """(k, 2) xz convex hull of the sole points within SOLE_CONTACT_M of the lowest sole point
    (the part of the feet that bears weight: a raised foot bears none)."""
    v = np.asarray(vertices, dtype=np.float64)
    sv = v[np.concatenate([regions[s] for s in _SOLES])]
    return convex_hull_2d(sv[sv[:, 1] <= sv[:, 1].min() + SOLE_CONTACT_M][:, [0, 2]])


def outside_distance(p, hull) -> float:
    """Distance (m) from a point p (2,) to a convex polygon hull (k, 2) counter-clockwise; 0
    when p lies inside or on it."""
    p = np.asarray(p, dtype=np.float64)
    h = np.asarray(hull, dtype=np.float64)
    if len(h) == 0:
        return float("inf")
    if len(h) == 1:
        return float(np.linalg.norm(p - h[0]))
    a, b = h, np.roll(h, -1, axis=0)
    e = b - a
    cross = e[:, 0] * (p[1] - a[:, 1]) - e[:, 1] * (p[0] - a[:, 0])
    if len(h) >= 3 and np.all(cross >= 0):
        return 0.0
    t = np.clip(((p - a) * e).sum(1) / np.maximum((e * e).sum(1), 1e-18), 0.0, 1.0)
    return float(np.sqrt((((a + t[:, None] * e) - p) ** 2).sum(1)).min())


def balance(vertices, faces, regions) -> Balance:
    """Soles, centre of mass and support polygon of one posed body (vertices (V, 3))."""
    com = solid_centroid(vertices, faces)
    hull = support_polygon(vertices, regions)
    return Balance(sole_heights(vertices, regions), com, hull, outside_distance(com[[0, 2]], hull))
