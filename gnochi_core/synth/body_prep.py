"""What the synthesizer precomputes once per body: rest joints, capsules, regions and the
surface samples its contact terms use."""

from __future__ import annotations

import numpy as np

from gnochi_core.body.joint_limits import load_joint_limits
from gnochi_core.body.regions import (
    body_regions,
    load_region_table,
    rest_vertex_normals,
)
from gnochi_core.body.skeleton import mirror_index


# ------------------------------------------------------------------------------ body prep
def _fps(points: np.ndarray, k: int, start: int = 0) -> np.ndarray:
    """Farthest point sampling: k indices into points (N, 3), spread evenly."""
    n = len(points)
    if k >= n:
        return np.arange(n)
    out = np.empty(k, dtype=np.int64)
    out[0] = start
    d = np.linalg.norm(points - points[start], axis=1)
    for i in range(1, k):
        out[i] = int(np.argmax(d))
        d = np.minimum(d, np.linalg.norm(points - points[out[i]], axis=1))
    return out


class BodyPrep:
    """Everything the synthesizer needs of one body, computed once."""

    SURFACE = 700
    REGION = 40

    def __init__(self, body):
        from gnochi_core.body.model import Body

        data = body.data if isinstance(body, Body) else body
        if data.capsules is None:  # e.g. a user's SMPL: fit the capsule proxies once
            from gnochi_core.collision.capsules import fit_capsules

            data = data.with_capsules(fit_capsules(data))
            body = Body(data)
        self.body = body if isinstance(body, Body) else Body(data)
        self.data = data
        # the pair files' "body" field: "open", or "smpl" for a user's SMPL model
        self.body_name = data.kind if data.kind in ("open", "smpl") else "open"
        self.rest_joints = self.body.rest_joints()
        self.rest_vertices = self.body.rest_vertices()
        self.normals = rest_vertex_normals(data)
        self.regions = body_regions(data)
        self.region_table = load_region_table()
        self.surface = _fps(self.rest_vertices, self.SURFACE)
        # exactly REGION samples per region (small regions repeat some), for padded batches
        self.samples = {
            name: np.resize(idx[_fps(self.rest_vertices[idx], self.REGION)], self.REGION)
            for name, idx in self.regions.items()
        }
        self.limits = load_joint_limits()
        self.mirror = mirror_index()
        from gnochi_core.collision.sdf.exact import mesh_components

        # the main skin only (eyes and teeth are separate shells), as collision.metrics does
        self.skin_faces = np.ascontiguousarray(data.faces[mesh_components(data.faces)[0]])

    def region_tree(self, name: str, vertices: np.ndarray):
        from scipy.spatial import cKDTree

        return cKDTree(vertices[self.regions[name]])


_PREPS: dict[int, tuple[object, BodyPrep]] = {}


def prepare_body(body) -> BodyPrep:
    if body is None or isinstance(body, str):
        from gnochi_core.body.registry import load_body_data

        body = load_body_data(body or "open")
    hit = _PREPS.get(id(body))
    if hit is not None and hit[0] is body:
        return hit[1]
    p = BodyPrep(body)
    if len(_PREPS) > 4:
        _PREPS.clear()
    _PREPS[id(body)] = (body, p)
    return p
