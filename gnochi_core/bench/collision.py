"""`gnochi bench collision`: collision figures, each with a baseline measured in the same run.

- ``capsules`` (body pairs/s, higher is better): capsules posed from FK transforms plus the
  24x24 distance matrix, batched, numpy, float32 (`capsule_distance_matrix`). Baseline: the
  plain vectorized float64 version (`capsule_distance_plain`), same posing.
- ``inter_exact`` (s/pair, lower is better): exact Inter + IoU of one posed pair on the 5 mm
  lattice (`volume.intersection_volume` and both mesh volumes). Baseline: every centre of the
  5 mm grid over the bounding-box overlap through libigl's fast winding number, both meshes;
  it is timed on a slice of that grid and scaled to the whole grid (the per-point cost is
  linear; both trees are built once).
- ``collision.sdf.fast`` and ``resolve``: `gnochi_core.bench.sdf.bench_figures(repeat)` and
  `gnochi_core.bench.resolver.bench_resolve(repeat)`.

Pairs are hug-like: the open body's "hug_open" pose with per-joint noise, B turned 180° about
Y and 0.30-0.40 m in front of A, so arms and torsos overlap. One core (`bench.run` pins BLAS
and torch; the process is pinned to one CPU here where the OS allows it).
"""

from __future__ import annotations

import logging
import os
from contextlib import contextmanager

import numpy as np

from gnochi_core.bench.resolver import bench_resolve
from gnochi_core.bench.sdf import bench_figures
from gnochi_core.bench.timing import figure, median_time

log = logging.getLogger(__name__)

__all__ = ["run", "hug_pairs", "bench_capsules", "bench_inter_exact"]


def hug_pairs(n: int, seed: int = 0, sigma: float = 0.05):
    """n hug-like pairs: axis_angle (n, 2, 24, 3), transl (n, 2, 3), world coordinates."""
    from gnochi_core.io.examples import resolve_pose

    rng = np.random.default_rng(seed)
    hug = np.asarray(resolve_pose("hug_open").axis_angle)
    aa = np.broadcast_to(hug, (n, 2, 24, 3)).copy()
    aa[:, :, 1:] += rng.normal(0.0, sigma, (n, 2, 23, 3))
    aa[:, 0, 0] = 0.0
    aa[:, 1, 0] = 0.0
    aa[:, 1, 0, 1] = np.pi + rng.normal(0.0, 0.1, n)  # B faces A
    tr = np.zeros((n, 2, 3))
    tr[:, 1, 2] = rng.uniform(0.30, 0.40, n)
    tr[:, 1, 0] = rng.normal(0.0, 0.02, n)
    return aa, tr


@contextmanager
def _one_cpu():
    """Pin this thread (and threads it starts, e.g. libigl's) to one CPU, where supported."""
    get = getattr(os, "sched_getaffinity", None)
    if get is None:
        yield
        return
    old = get(0)
    try:
        os.sched_setaffinity(0, {min(old)})
    except OSError:
        yield
        return
    try:
        yield
    finally:
        os.sched_setaffinity(0, old)


def bench_capsules(repeat: int = 7, n_pairs: int = 4096, n_baseline: int = 512) -> dict:
    from gnochi_core.body.model import Body
    from gnochi_core.body.registry import load_body_data
    from gnochi_core.collision.capsules import (
        capsule_distance_matrix,
        capsule_distance_plain,
        fit_capsules,
        pose_capsules,
    )

    data = load_body_data("open")
    caps = data.capsules if data.capsules is not None else fit_capsules(data)
    aa, tr = hug_pairs(n_pairs, seed=1)
    G = Body(data).forward(aa, tr).transforms  # FK is the body's cost, not the capsules'
    Ga, Gb = np.ascontiguousarray(G[:, 0]), np.ascontiguousarray(G[:, 1])
    Gab, Gbb = Ga[:n_baseline], Gb[:n_baseline]

    def ours():
        sa, ra = pose_capsules(caps, Ga)
        sb, rb = pose_capsules(caps, Gb)
        return capsule_distance_matrix(sa, ra, sb, rb, dtype=np.float32)

    def base():
        sa, ra = pose_capsules(caps, Gab)
        sb, rb = pose_capsules(caps, Gbb)
        return capsule_distance_plain(sa, ra, sb, rb)

    err = float(np.abs(ours()[:n_baseline] - base()).max())
    t = median_time(ours, repeat)
    tb = median_time(base, max(3, repeat // 2))
    out = figure(
        n_pairs / t,
        "pairs/s",
        "plain vectorized numpy, float64",
        n_baseline / tb,
        higher_is_better=True,
    )
    out.update(pairs=n_pairs, dtype="float32", max_abs_diff_m=err)
    return out


def bench_inter_exact(repeat: int = 7, n_pairs: int = 4, slice_points: int = 200_000) -> dict:
    import igl

    from gnochi_core.body.model import Body
    from gnochi_core.body.registry import load_body_data
    from gnochi_core.collision.metrics.lattice import VOXEL, lattice_points
    from gnochi_core.collision.metrics.volume import intersection_volume, iou, mesh_volume
    from gnochi_core.collision.sdf.exact import mesh_components

    data = load_body_data("open")
    faces = np.asarray(data.faces)
    f = np.ascontiguousarray(faces[mesh_components(faces)[0]])
    aa, tr = hug_pairs(n_pairs, seed=2)
    V = Body(data).forward(aa, tr).vertices
    pairs = [(np.ascontiguousarray(V[i, 0]), np.ascontiguousarray(V[i, 1])) for i in range(n_pairs)]

    def ours(va, vb):
        inter = intersection_volume(va, f, vb, f, VOXEL)
        return inter, iou(inter, mesh_volume(va, f), mesh_volume(vb, f))

    per_pair = [median_time(lambda p=p: ours(*p), repeat) for p in pairs]
    inter = [ours(*p)[0] * 1e6 for p in pairs]
    # baseline: the whole bounding-box-overlap grid through the fast winding number
    base = []
    for va, vb in pairs[: max(1, min(2, n_pairs))]:
        lo, hi = np.maximum(va.min(0), vb.min(0)), np.minimum(va.max(0), vb.max(0))
        grid = lattice_points(lo, hi, VOXEL)
        q = np.ascontiguousarray(grid[:: max(1, len(grid) // slice_points)])
        one = np.ascontiguousarray(grid[:1])

        def both(q, va=va, vb=vb):
            return igl.fast_winding_number(va, f, q), igl.fast_winding_number(vb, f, q)

        build = median_time(lambda one=one: both(one), 3)
        sl = median_time(lambda q=q: both(q), 3)
        base.append(build + max(sl - build, 0.0) * len(grid) / len(q))
    out = figure(
        float(np.median(per_pair)),
        "s/pair",
        "5 mm bbox-overlap grid, igl fast winding number (sliced, scaled)",
        float(np.median(base)),
        higher_is_better=False,
    )
    out.update(pairs=n_pairs, voxel_m=VOXEL, inter_cm3_median=float(np.median(inter)))
    return out


def run(repeat: int = 7) -> dict:
    """{figure: figure dict} for the collision area (see the module docstring)."""
    os.environ.setdefault("IGL_NUM_THREADS", "1")  # read by libigl at its first parallel loop
    out = {}
    with _one_cpu():
        out["capsules"] = bench_capsules(repeat)
        log.info("capsules: %.0f pairs/s", out["capsules"]["median"])
        out["inter_exact"] = bench_inter_exact(repeat)
        log.info("inter_exact: %.3f s/pair", out["inter_exact"]["median"])
        figs = dict(bench_figures(repeat))
        figs["resolve"] = bench_resolve(repeat)
        for k, fig in figs.items():
            out[k] = fig
            log.info("%s: %.4g %s", k, fig["median"], fig["unit"])
    return out
