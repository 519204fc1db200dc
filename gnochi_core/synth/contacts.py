"""Contact targets for the touch refine: which region of C the reaction R must touch, and with
which of its own regions (numpy only).

A target is a pair (region of C, region of R), names from ``gnochi_core/body/regions.toml``.
Targets come from either source:

- explicit: ``"left_shoulder_top:right_palm"`` (C's region first), several joined by commas,
  or ``(c_region, r_region)`` pairs (`parse_touch`);
- an interaction label: an archetype of ``gnochi_core/synth/archetypes.toml``, whose contact
  ``{a, b}`` says that region a of person A touches region b of person B (`label_targets`).

The synthesizer writes each pair with A first (its meta ``contacts`` are ``[region of a,
region of b]``), the cVAE learns R from C with A as C and, with ``both_roles``, with B as C,
and half the pairs are mirrored left-right. So a label does not say which person C is: with
``c_role="a"`` C plays A and a contact maps to (C: a, R: b); with ``"b"`` to (C: b, R: a);
``"auto"`` keeps all four readings (two roles, mirrored or not) and the refine takes, per
reaction, the one whose targets are nearest (`touch_alternatives`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "ContactTarget",
    "region_faces",
    "surface_distance",
    "surface_distance_reference",
    "region_names",
    "parse_touch",
    "label_names",
    "label_targets",
    "touch_alternatives",
    "labels_for_targets",
    "label_realization",
    "LABEL_M",
    "C_ROLES",
]

#: A label is realized when every declared contact of one of its readings is this close (m).
LABEL_M = 0.02

#: A target's distance is the least distance from R's region vertices to C's region surface
#: (`surface_distance` on C's `region_faces`): exact for the mesh, where the nearest pair
#: of vertices would be up to half an edge (1 to 2 cm on a shoulder) too long.

#: How a label's persons map onto C: "a" (C is the archetype's person A), "b", or "auto".
C_ROLES = ("a", "b", "auto")


@dataclass(frozen=True)
class ContactTarget:
    """R's region `r_region` must come within 1 cm of C's region `c_region`."""

    c_region: str
    r_region: str

    @property
    def spec(self) -> str:
        """The target as `parse_touch` reads it: ``"c_region:r_region"``."""
        return f"{self.c_region}:{self.r_region}"


def region_names() -> list[str]:
    """The surface regions a target may name (``regions.toml``), sorted."""
    from gnochi_core.body.regions import load_region_table

    return sorted(load_region_table())


def _check_region(name, role: str, known: list[str]) -> str:
    if not isinstance(name, str) or name not in known:
        raise ValueError(f"unknown region {name!r} for {role}; valid regions: {', '.join(known)}")
    return name


def parse_touch(spec) -> list[ContactTarget]:
    """Targets from ``"c_region:r_region[,c_region:r_region...]"``, a (c_region, r_region)
    pair, a `ContactTarget`, or a list of these. ValueError lists the valid regions."""
    known = region_names()
    if isinstance(spec, ContactTarget):
        items = [spec]
    elif isinstance(spec, str):
        items = [s.strip() for s in spec.split(",") if s.strip()]
        if not items:
            raise ValueError("empty touch target; write C_REGION:R_REGION")
    elif isinstance(spec, tuple) and len(spec) == 2 and all(isinstance(s, str) for s in spec):
        items = [spec]
    else:
        try:
            items = list(spec)
        except TypeError:
            raise ValueError(
                f"a touch target is 'C_REGION:R_REGION' or a (c_region, r_region) pair, "
                f"got {spec!r}"
            ) from None
    out = []
    for it in items:
        if isinstance(it, ContactTarget):
            pair = (it.c_region, it.r_region)
        elif isinstance(it, str):
            parts = it.split(":")
            if len(parts) != 2:
                raise ValueError(
                    f"touch target {it!r} must be C_REGION:R_REGION, e.g. "
                    f"left_shoulder_top:right_palm; valid regions: {', '.join(known)}"
                )
            pair = (parts[0].strip(), parts[1].strip())
        elif isinstance(it, (tuple, list)) and len(it) == 2:
            pair = (it[0], it[1])
        else:
            raise ValueError(
                f"a touch target is 'C_REGION:R_REGION' or a (c_region, r_region) pair, got {it!r}"
            )
        out.append(
            ContactTarget(
                _check_region(pair[0], "C (the posed character)", known),
                _check_region(pair[1], "R (the reaction)", known),
            )
        )
    if not out:
        raise ValueError("no touch target given; write C_REGION:R_REGION")
    return out


def label_names() -> list[str]:
    """The interaction labels (archetype names of ``archetypes.toml``), in file order."""
    from gnochi_core.synth.spec import load_archetypes

    return list(load_archetypes())


def label_targets(label: str, c_role: str = "a", mirrored: bool = False) -> list[ContactTarget]:
    """A label's declared contacts as targets, with C playing person `c_role` ("a" or "b")
    of the archetype; mirrored: the left-right mirror (the synthesizer's mirrored pairs)."""
    from gnochi_core.body.regions import mirror_region_name
    from gnochi_core.synth.spec import load_archetypes

    arch = load_archetypes()
    if label not in arch:
        raise ValueError(f"unknown interaction label {label!r}; valid labels: {', '.join(arch)}")
    if c_role not in ("a", "b"):
        raise ValueError(f"c_role must be 'a' or 'b' here, got {c_role!r}")
    out = []
    for con in arch[label].contacts:
        a, b = con.a, con.b
        if mirrored:
            a, b = mirror_region_name(a), mirror_region_name(b)
        t = ContactTarget(a, b) if c_role == "a" else ContactTarget(b, a)
        if t not in out:
            out.append(t)
    return out


def touch_alternatives(spec, c_role: str = "auto") -> list[tuple[str, list[ContactTarget]]]:
    """The readings of a touch request, each ``(name, targets)``; the refine realizes one.

    spec: an interaction label (`label_names`), or explicit targets (`parse_touch`: one
    reading, named "touch"). For a label, c_role "a" / "b" gives that role, mirrored and
    not ("a", "a mirrored"); "auto" gives all four (readings that coincide are kept once)."""
    if c_role not in C_ROLES:
        raise ValueError(f"c_role must be one of {C_ROLES}, got {c_role!r}")
    if isinstance(spec, str) and ":" not in spec and "," not in spec:
        labels = label_names()
        if spec in labels:
            roles = ("a", "b") if c_role == "auto" else (c_role,)
            out, seen = [], []
            for role in roles:
                for mirrored in (False, True):
                    ts = label_targets(spec, role, mirrored)
                    key = sorted(t.spec for t in ts)
                    if key not in seen:
                        seen.append(key)
                        out.append((f"{spec}:{role}{' mirrored' if mirrored else ''}", ts))
            return out
        raise ValueError(
            f"{spec!r} is neither an interaction label nor a C_REGION:R_REGION target; "
            f"labels: {', '.join(labels)}; regions: {', '.join(region_names())}"
        )
    return [("touch", parse_touch(spec))]


def labels_for_targets(spec, labels=None) -> list[str]:
    """The interaction labels whose declared contacts include every target of `spec`
    (explicit targets, `parse_touch`) in one of their readings (C as person a or b,
    mirrored or not): the interactions in which a person would make that touch.
    labels: the labels to consider (default: all of `label_names`), order kept."""
    wanted = {t.spec for t in parse_touch(spec)}
    out = []
    for label in label_names() if labels is None else labels:
        readings = touch_alternatives(label, "auto")
        if any(wanted <= {t.spec for t in targets} for _, targets in readings):
            out.append(label)
    return out


def label_realization(
    verts_c: np.ndarray,
    verts_r: np.ndarray,
    faces: np.ndarray,
    regions: dict,
    label: str,
    c_role: str = "auto",
    within_m: float = LABEL_M,
) -> dict:
    """Whether R realizes the interaction `label` against C: for each reading of the label
    (`touch_alternatives`: C as person a or b, mirrored or not), the distance of each declared
    contact (R's region vertices to the surface of C's region, `surface_distance`); the
    reading with the smallest worst contact is kept. verts_c, verts_r: (V, 3) posed vertices;
    regions: {name: vertex indices}. Returns {reading, distances_m, worst_m, realized}."""
    faces = np.asarray(faces)
    best = None
    for name, targets in touch_alternatives(label, c_role):
        d = []
        for t in targets:
            tri = verts_c[faces[region_faces(faces, regions[t.c_region])]]
            d.append(surface_distance(verts_r[np.asarray(regions[t.r_region])], tri))
        if best is None or max(d) < max(best[1]):
            best = (name, d)
    worst = float(max(best[1]))
    return {
        "reading": best[0],
        "distances_m": [float(x) for x in best[1]],
        "worst_m": worst,
        "realized": worst <= within_m,
    }


# ---------------------------------------------------------------------------- distances
def region_faces(faces: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Indices of the faces with a vertex in the region idx: the region's surface."""
    f = np.asarray(faces)
    return np.flatnonzero(np.isin(f, np.asarray(idx)).any(1))


def _point_triangle_d2(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(n, m) squared distances of points p (n, 3) to triangles tri (m, 3, 3): the projection
    onto the plane where it falls inside the triangle, else the nearest of the three edges."""
    a, b, c = (tri[None, :, k] for k in range(3))
    x = p[:, None, :]
    ab, ac, ap = b - a, c - a, x - a
    d00 = (ab * ab).sum(-1)
    d01 = (ab * ac).sum(-1)
    d11 = (ac * ac).sum(-1)
    d20 = (ap * ab).sum(-1)
    d21 = (ap * ac).sum(-1)
    den = np.maximum(d00 * d11 - d01 * d01, 1e-30)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    inside = (v >= 0) & (w >= 0) & (v + w <= 1)
    off = ap - v[..., None] * ab - w[..., None] * ac
    best = np.where(inside, (off * off).sum(-1), np.inf)
    for s, e in ((a, b), (b, c), (c, a)):
        se = e - s
        t = np.clip(((x - s) * se).sum(-1) / np.maximum((se * se).sum(-1), 1e-30), 0.0, 1.0)
        q = x - s - t[..., None] * se
        best = np.minimum(best, (q * q).sum(-1))
    return best


def surface_distance(points: np.ndarray, tri: np.ndarray) -> float:
    """min over points (n, 3) of the distance (m) to the surface of triangles tri (m, 3, 3).

    The nearest pair of a point and a corner bounds the answer from above (U). A triangle
    lies within L of each of its corners (L: its longest edge), so a point, or a triangle,
    whose every corner is farther than U + L from every triangle, or from every point, is
    farther than U: only the pairs left are measured (`surface_distance_reference` measures
    every pair; tests check that the two agree)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(tri, dtype=np.float64).reshape(-1, 3, 3)
    if len(p) == 0 or len(t) == 0:
        return float("inf")
    corners = t.reshape(-1, 3)
    d2 = (p * p).sum(1)[:, None] - 2.0 * (p @ corners.T) + (corners * corners).sum(1)[None]
    dc = np.sqrt(np.maximum(d2, 0.0)).reshape(len(p), len(t), 3).min(2)  # (n, m) nearest corner
    edge = np.sqrt(((t - np.roll(t, 1, axis=1)) ** 2).sum(-1)).max(1)  # (m,) longest edge
    upper = float(dc.min())
    keep = dc <= upper + edge[None] + 1e-9
    rows = np.flatnonzero(keep.any(1))
    cols = np.flatnonzero(keep.any(0))
    d2 = _point_triangle_d2(p[rows], t[cols])
    return float(np.sqrt(min(float(d2.min()), upper * upper)))


def surface_distance_reference(points: np.ndarray, tri: np.ndarray) -> float:
    """The slow, obvious twin of `surface_distance`: every point against every triangle."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(tri, dtype=np.float64).reshape(-1, 3, 3)
    return float(np.sqrt(_point_triangle_d2(p, t).min()))
