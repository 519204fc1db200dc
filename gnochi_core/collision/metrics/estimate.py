"""Fast numpy estimates of a pair's contact metrics, for the Copilot's diagnostics and Blender.

The exact metrics (`gnochi_core.collision.metrics.check`, winding numbers through igl) are what
evaluation and tests report; these estimates need numpy alone and use the articulated part
SDF (`collision.sdf.fast`):

- min distance: the smallest signed distance of either body's vertices to the other body
  (negative = deepest penetration); when no vertex is within the SDF's ~4 cm band, the
  nearest vertex-to-vertex distance over a vertex subsample.
- Inter: the intersection C ∩ R is bounded by the surface points of each body inside the other,
  so it lies within reach of the penetrating vertices. Those vertices mark 2 cm cells (dilated
  by one cell); the 5 mm voxels of the marked cells are tested against both SDFs. Only voxels
  near the overlap are ever queried, however far apart the rest of the bodies are.
- IoU: Inter / (V(C) + V(R) - Inter), with exact mesh volumes.
"""

from __future__ import annotations

import numpy as np

from gnochi_core.collision.metrics.lattice import check_lattice_memory


def mesh_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume (m³) of a closed, outward-oriented mesh (divergence theorem)."""
    t = vertices[faces]
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)


_OFFSETS = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3)


#: Peak bytes per overlap voxel: its centre and the two part-SDF queries made on it
#: (measured: 226 at 2 mm on the open body).
BYTES_PER_VOXEL = 256


def _overlap_voxels(points: np.ndarray, voxel: float, cell: float) -> np.ndarray:
    """Centres of the `voxel` grid inside the `cell` cells holding `points`, dilated by one cell.
    Refuses (`LatticeTooLarge`) a grid whose memory estimate is over the lattice limit."""
    k = max(1, int(round(cell / voxel)))
    cell = k * voxel
    cells = np.unique(np.floor(points / cell).astype(np.int64), axis=0)
    cells = np.unique((cells[:, None, :] + _OFFSETS[None]).reshape(-1, 3), axis=0)
    check_lattice_memory(
        float(len(cells)) * k**3, BYTES_PER_VOXEL, voxel, 3, "the estimate's overlap voxels"
    )
    sub = np.stack(np.meshgrid(*[np.arange(k)] * 3, indexing="ij"), -1).reshape(-1, 3)
    return ((cells[:, None, :] * k + sub[None]).reshape(-1, 3) + 0.5) * voxel


def _subsample_min_distance(va: np.ndarray, vb: np.ndarray, k: int = 1500) -> float:
    ia = np.linspace(0, len(va) - 1, min(k, len(va))).astype(int)
    ib = np.linspace(0, len(vb) - 1, min(k, len(vb))).astype(int)
    a, b = va[ia], vb[ib]
    best = np.inf
    for s in range(0, len(a), 256):
        d2 = ((a[s : s + 256, None, :] - b[None]) ** 2).sum(-1)
        best = min(best, float(d2.min()))
    return float(np.sqrt(best))


def _gaps(part_sdf, posed_c, posed_r, out_c, out_r):
    """(signed distances of R's vertices to C, of C's to R, the min distance estimate)."""
    d_r_in_c = posed_c.sdf(out_r.vertices)
    d_c_in_r = posed_r.sdf(out_c.vertices)
    dmin = float(min(d_r_in_c.min(), d_c_in_r.min()))
    if dmin >= 0.9 * float(getattr(part_sdf, "far", 1.0)):
        dmin = _subsample_min_distance(out_c.vertices, out_r.vertices)
    return d_r_in_c, d_c_in_r, dmin


def estimate_min_distance(part_sdf, out_c, out_r, posed_c=None) -> float:
    """`estimate_pair`'s min distance alone (m); posed_c: C's posed part SDF, when the caller
    keeps it (C fixed against many R)."""
    posed_c = part_sdf.pose(out_c.transforms) if posed_c is None else posed_c
    return _gaps(part_sdf, posed_c, part_sdf.pose(out_r.transforms), out_c, out_r)[2]


def estimate_pair(part_sdf, body, out_c, out_r, voxel: float = 0.005, cell: float = 0.02) -> dict:
    """{min_distance_m, inter_cm3, iou} for two posed bodies (BodyOutput of `Body.forward`)."""
    posed_c = part_sdf.pose(out_c.transforms)
    posed_r = part_sdf.pose(out_r.transforms)
    d_r_in_c, d_c_in_r, dmin = _gaps(part_sdf, posed_c, posed_r, out_c, out_r)
    inside = np.concatenate([out_r.vertices[d_r_in_c < 0], out_c.vertices[d_c_in_r < 0]])
    inter = 0.0
    if len(inside):
        grid = _overlap_voxels(inside, voxel, cell)
        in_c = posed_c.sdf(grid) < 0
        if in_c.any():
            inter = float((posed_r.sdf(grid[in_c]) < 0).sum()) * voxel**3 * 1e6
    vc = mesh_volume(out_c.vertices, body.faces) * 1e6
    vr = mesh_volume(out_r.vertices, body.faces) * 1e6
    return {"min_distance_m": dmin, "inter_cm3": inter, "iou": inter / max(vc + vr - inter, 1e-9)}
