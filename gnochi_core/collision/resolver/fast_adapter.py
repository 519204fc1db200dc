"""Glue between the resolver and the numpy per-part SDF grids of `collision.sdf.fast` (numpy only)."""

from __future__ import annotations

import numpy as np

__all__ = ["load_part_sdf", "fast_query"]

_LOADED: dict = {}


def load_part_sdf(body):
    """The shipped PartSDF when it was baked for this body, cached per asset file.

    Raises ImportError (no `collision.sdf.fast`), FileNotFoundError (no asset) or ValueError (the asset
    belongs to another body: other vertex count)."""
    from gnochi_core.collision.sdf.asset import load_part_sdf as _load
    from gnochi_core.collision.sdf.asset import part_sdf_path

    path = part_sdf_path()
    if not path.is_file():
        raise FileNotFoundError(f"part SDF asset not found: {path}")
    key = (str(path), path.stat().st_mtime_ns)
    sdf = _LOADED.get(key)
    if sdf is None:
        sdf = _load(path)
        _LOADED.clear()
        _LOADED[key] = sdf
    if sdf.num_vertices != body.num_vertices:
        raise ValueError(
            f"the shipped part SDF was baked for a {sdf.num_vertices}-vertex body, "
            f"this body has {body.num_vertices}; bake one for it or use sdf='exact'"
        )
    return sdf


def fast_query(part_sdf, posed, points: np.ndarray, parts=None, blend: bool = True):
    """(d (n,), outward unit normals (n, 3)) of world points against a posed body; parts:
    (n, 24) bool of the parts each point may be tested against (None = all). Points no
    allowed part covers get the grid's `far` distance (no contact). blend=False: rigid parts
    (`PartSDF.pose`)."""
    key = "fast" if blend else "rigid"
    pp = posed.cache.get(key)
    if pp is None:
        pp = part_sdf.pose(posed.G, blend=blend)
        posed.cache[key] = pp
    if len(points) == 0:
        return np.zeros(0), np.zeros((0, 3))
    d, g = pp.sdf_and_grad(points, parts=parts)
    return np.asarray(d, dtype=np.float64), np.asarray(g, dtype=np.float64)
