"""`bench_resolve(repeat)`: the resolver's bench figure (wired into `gnochi bench collision`).

Times the penalty resolver on the interpenetrating test pairs of `resolver_cases` (the same
pairs the tests use) and reports the median seconds per pair with the step counts. The
baseline, measured in the same run, is the same resolver with culling off: every vertex of
each body is queried against the other body at every step instead of only the vertices near
it (inside its bounding box, near its capsules, and not provably far since the last query).
The baseline is slow (~10x), so it runs on the first `baseline_pairs` pairs only, and
``ratio`` compares it with our median on those same pairs (``median_baseline_pairs``).
"""

from __future__ import annotations

import statistics
import time

import numpy as np

__all__ = ["bench_resolve", "time_cases"]


def time_cases(resolver, cases, repeat: int = 1) -> tuple[list[float], list[int], list[bool]]:
    """Per case: the median wall time (s) over `repeat` runs, the steps and convergence."""
    secs, steps, conv = [], [], []
    for _, pair in cases:
        times = []
        for _ in range(max(1, int(repeat))):
            t0 = time.perf_counter()
            r = resolver.resolve(pair.a.axis_angle, pair.a.transl, pair.b.axis_angle, pair.b.transl)
            times.append(time.perf_counter() - t0)
        secs.append(statistics.median(times))
        steps.append(int(r.steps))
        conv.append(bool(r.converged))
    return secs, steps, conv


def bench_resolve(
    repeat: int = 3,
    *,
    n_pairs: int = 24,
    seed: int = 0,
    sdf: str = "auto",
    baseline: bool = True,
    baseline_pairs: int = 4,
    cases=None,
) -> dict:
    """The `resolve` figure: median s per pair over `n_pairs` test pairs, each timed `repeat`
    times (median), with the step counts; the no-culling baseline runs each pair once.
    cases: [(name, Pair)] to time instead of `make_resolve_cases(n_pairs, seed)`.

    Returns the bench layout of docs/contracts.md ("Bench figures") ``{"median", "unit",
    "baseline", "baseline_median", "ratio"}`` plus ``steps_median``, ``steps_max``, ``pairs``, ``converged`` and ``sdf``."""
    from dataclasses import replace

    from gnochi_core.bench.resolver_cases import make_resolve_cases
    from gnochi_core.bench.timing import figure
    from gnochi_core.body.model import Body
    from gnochi_core.body.registry import load_body_data
    from gnochi_core.collision.resolver.solver import Resolver, ResolverConfig

    body = Body(load_body_data("open"))
    if cases is None:
        cases = make_resolve_cases(body, n=n_pairs, seed=seed)
    config = ResolverConfig(sdf=sdf)
    ours = Resolver(body, config)
    kind = ours.backend.kind  # build the back end (loads the SDF grids) outside the timing
    secs, steps, conv = time_cases(ours, cases, repeat)
    med = float(np.median(secs))
    nb = max(1, min(int(baseline_pairs), len(cases)))
    if baseline:
        base = Resolver(body, replace(config, cull=False, max_queries=0), backend=ours.backend)
        bsecs, _, _ = time_cases(base, cases[:nb], 1)
        bmed = float(np.median(bsecs))
    else:
        bmed = float("nan")
    ours_nb = float(np.median(secs[:nb]))
    out = figure(
        med,
        "s/pair",
        f"same resolver, every vertex queried (no culling), first {nb} pairs",
        bmed,
        higher_is_better=False,
    )
    out["ratio"] = bmed / ours_nb if ours_nb > 0 else float("inf")  # like for like: same pairs
    out.update(
        {
            "steps_median": float(np.median(steps)),
            "steps_max": int(max(steps)),
            "pairs": len(cases),
            "converged": int(sum(conv)),
            "sdf": kind,
            "median_baseline_pairs": ours_nb,
            "baseline_pairs": nb,
        }
    )
    return out
