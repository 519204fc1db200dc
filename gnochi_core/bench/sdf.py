"""Benchmark of the fast SDF: one-core points/s, fast path against two same-run baselines.

`bench_sdf_fast(repeat)` measures, on ~100k points within 3 cm of a posed open body:

- ``fast``: `PosedPartSDF.sdf` (culling, rigid answers, blend-zone walks);
- ``naive``: every point through all 24 grids rigidly, minimum of the values
  (`sdf_naive_min`: no culling, and wrong near joints);
- ``exact``: libigl (AABB distance + fast winding number sign, `collision.sdf.exact.MeshSDF`), tree
  build included, on a 20k-point subset.

Clock: ``time.process_time`` (CPU seconds of this process, every thread), so the figures are
per-core throughput even where BLAS or igl would spread over several cores. igl is asked for
one thread (``IGL_NUM_THREADS=1``, read at its first parallel loop).
"""

from __future__ import annotations

import os
import statistics
import time

import numpy as np

__all__ = ["bench_sdf_fast", "bench_figures"]


def _rate(fn, n: int, repeat: int) -> float:
    fn()  # warm-up (lazy posed mesh, caches)
    times = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return n / max(statistics.median(times), 1e-9)


def bench_sdf_fast(
    repeat: int = 5, n_points: int = 100_000, seed: int = 0, exact_points: int = 20_000
) -> dict:
    """Medians of points/s: {"fast", "naive", "exact"} plus the setup cost of one pose (ms)."""
    os.environ.setdefault("IGL_NUM_THREADS", "1")
    from gnochi_core.body.model import Body
    from gnochi_core.body.registry import load_body_data
    from gnochi_core.collision.sdf.asset import load_part_sdf
    from gnochi_core.collision.sdf.fast import sdf_naive_min
    from gnochi_core.collision.sdf.validate import random_plausible_poses, sample_near_surface

    if repeat < 1:
        raise ValueError("repeat must be >= 1")
    body = load_body_data("open")
    sdf = load_part_sdf()
    out = Body(body).forward(random_plausible_poses(1, seed)[0])
    P = sample_near_surface(out.vertices, body.faces, n_points, np.random.default_rng(seed))
    P = P.astype(np.float32)
    G = out.transforms
    t0 = time.process_time()
    for _ in range(repeat):
        posed = sdf.pose(G)
        posed._posed_mesh()
    pose_ms = (time.process_time() - t0) / repeat * 1e3
    res = {
        "fast": _rate(lambda: posed.sdf(P), len(P), repeat),
        "naive": _rate(lambda: sdf_naive_min(sdf, P, G), len(P), max(1, min(repeat, 3))),
        "points": int(len(P)),
        "pose_setup_ms": pose_ms,
        "clock": "process_time",
    }
    try:
        from gnochi_core.collision.sdf.exact import MeshSDF

        Pe = P[:exact_points].astype(np.float64)
        res["exact"] = _rate(
            lambda: MeshSDF(out.vertices, body.faces).query(Pe), len(Pe), max(1, min(repeat, 3))
        )
    except ImportError:  # igl is optional at runtime
        res["exact"] = float("nan")
    return res


def bench_figures(repeat: int = 5) -> dict:
    """``{"sdf_fast": figure}`` in the `gnochi bench` layout (baseline: the naive min)."""
    from gnochi_core.bench.timing import figure

    r = bench_sdf_fast(repeat)
    fig = figure(
        r["fast"],
        "points/s",
        "all 24 grids, no culling (naive min)",
        r["naive"],
        higher_is_better=True,
    )
    fig["exact_igl"] = r["exact"]
    fig["pose_setup_ms"] = r["pose_setup_ms"]
    return {"sdf_fast": fig}
