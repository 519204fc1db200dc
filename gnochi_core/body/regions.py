"""Named surface regions of a body (right palm, left shoulder top, upper back, ...).

Regions are data: ``gnochi_core/body/regions.toml`` declares each one by skinning weights,
rest normals and rest-position bounds (see that file). `body_regions(data)` turns the table
into vertex index sets for one body, once (cached per BodyData object), so the same names
work on the open body and on a user's SMPL.

- `load_region_table(path=None) -> dict[str, RegionSpec]`
- `body_regions(data, table=None) -> dict[str, np.ndarray]`: sorted vertex indices per region
- `mirror_region_name(name)`: "left_palm" <-> "right_palm" (midline names map to themselves)
- `rest_vertex_normals(data) -> (V, 3)`: area-weighted unit normals of the rest mesh
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gnochi_core.body.skeleton import joint_index
from gnochi_core.util.files import read_versioned

__all__ = [
    "REGIONS_FORMAT",
    "RegionSpec",
    "load_region_table",
    "body_regions",
    "mirror_region_name",
    "rest_vertex_normals",
    "default_regions_path",
]

REGIONS_FORMAT = "gnochi-regions/1"
_KEYS = {"joints", "normal", "min_cos", "origin", "x", "y", "z"}


@dataclass(frozen=True)
class RegionSpec:
    """One region rule. joints: dominant-weight joints; normal (3,) or None and min_cos;
    origin: joint the bounds are measured from; bounds: ((lo, hi) or None) for x, y, z."""

    name: str
    joints: tuple[int, ...]
    normal: tuple[float, float, float] | None = None
    min_cos: float = 0.5
    origin: int | None = None
    bounds: tuple = (None, None, None)


def default_regions_path() -> Path:
    return Path(__file__).resolve().parent / "regions.toml"


def mirror_region_name(name: str) -> str:
    """Swap a "left_" / "right_" prefix; other names are their own mirror."""
    for a, b in (("left_", "right_"), ("right_", "left_")):
        if name.startswith(a):
            return b + name[len(a) :]
    return name


def load_region_table(path: str | Path | None = None) -> dict[str, RegionSpec]:
    """Parse a ``gnochi-regions/1`` TOML table; ValueError names the bad entry."""
    p = Path(path) if path is not None else default_regions_path()
    raw = read_versioned(p, REGIONS_FORMAT, "region table")
    raw.pop("format")
    out = {}
    for name, e in raw.items():
        if not isinstance(e, dict):
            raise ValueError(f"{p}: region {name!r} must be a table")
        extra = sorted(set(e) - _KEYS)
        if extra:
            raise ValueError(f"{p}: region {name!r} has unknown keys {extra}")
        try:
            joints = tuple(joint_index(j) for j in e["joints"])
        except KeyError:
            raise ValueError(f"{p}: region {name!r} needs joints = [...]") from None
        normal = e.get("normal")
        if normal is not None:
            nv = np.asarray(normal, dtype=np.float64)
            if nv.shape != (3,) or np.linalg.norm(nv) == 0:
                raise ValueError(f"{p}: region {name!r}: normal must be a non-zero [x, y, z]")
            normal = tuple(float(v) for v in nv / np.linalg.norm(nv))
        bounds = []
        for c in "xyz":
            b = e.get(c)
            if b is not None and not (len(b) == 2 and b[0] <= b[1]):
                raise ValueError(f"{p}: region {name!r}: {c} must be [lo, hi]")
            bounds.append(None if b is None else (float(b[0]), float(b[1])))
        origin = e.get("origin")
        out[name] = RegionSpec(
            name=name,
            joints=joints,
            normal=normal,
            min_cos=float(e.get("min_cos", 0.5)),
            origin=None if origin is None else joint_index(origin),
            bounds=tuple(bounds),
        )
    for name in out:
        if mirror_region_name(name) not in out:
            raise ValueError(f"{p}: region {name!r} has no mirror {mirror_region_name(name)!r}")
    return out


def rest_vertex_normals(data) -> np.ndarray:
    """(V, 3) unit area-weighted normals of the rest mesh (faces wound outward)."""
    v, f = data.v_template, data.faces
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def select_region(spec: RegionSpec, data, normals=None, rest_joints=None) -> np.ndarray:
    """Sorted vertex indices of one region on one body (rest T-pose)."""
    v = data.v_template
    if normals is None:
        normals = rest_vertex_normals(data)
    if rest_joints is None:
        rest_joints = data.J_regressor @ v
    keep = np.isin(data.weights.argmax(1), spec.joints)
    if spec.normal is not None:
        keep &= normals @ np.asarray(spec.normal) >= spec.min_cos
    if any(b is not None for b in spec.bounds):
        rel = v - (rest_joints[spec.origin] if spec.origin is not None else 0.0)
        for k, b in enumerate(spec.bounds):
            if b is not None:
                keep &= (rel[:, k] >= b[0]) & (rel[:, k] <= b[1])
    return np.flatnonzero(keep)


_CACHE: dict[int, tuple[weakref.ref, str, dict]] = {}


def body_regions(
    data, table: dict[str, RegionSpec] | None = None, table_path: str | Path | None = None
) -> dict[str, np.ndarray]:
    """{region name: sorted vertex indices (read-only)} for `data` (a BodyData).

    Cached per BodyData object and table path when `table` is not given. Raises ValueError if
    a region selects fewer than 8 vertices on this body (its rule does not fit the body).
    """
    key = id(data)
    tag = str(table_path or default_regions_path())
    if table is None:
        hit = _CACHE.get(key)
        if hit is not None and hit[0]() is data and hit[1] == tag:
            return hit[2]
    specs = table if table is not None else load_region_table(table_path)
    normals = rest_vertex_normals(data)
    rest = data.J_regressor @ data.v_template
    out = {}
    for name, spec in specs.items():
        idx = select_region(spec, data, normals, rest)
        if len(idx) < 8:
            raise ValueError(
                f"region {name!r} selects {len(idx)} vertices on this body; widen its rule in {tag}"
            )
        idx.flags.writeable = False
        out[name] = idx
    if table is None:
        _CACHE[key] = (weakref.ref(data), tag, out)
    return out
