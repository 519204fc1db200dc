"""Timing helpers shared by every `gnochi bench` area: medians, single-thread, same-run baselines."""

from __future__ import annotations

import statistics
import time
from contextlib import contextmanager


@contextmanager
def one_core():
    """Pin BLAS/torch to one thread for the duration (bench figures are one-core figures)."""
    try:
        from threadpoolctl import threadpool_limits  # optional
    except ImportError:
        threadpool_limits = None
    torch_threads = None
    try:
        import sys

        if "torch" in sys.modules:
            import torch

            torch_threads = torch.get_num_threads()
            torch.set_num_threads(1)
    except Exception:  # noqa: BLE001 - torch is optional here
        torch_threads = None
    if threadpool_limits is not None:
        with threadpool_limits(1):
            yield
    else:
        yield
    if torch_threads is not None:
        import torch

        torch.set_num_threads(torch_threads)


def median_time(fn, repeat: int = 7, warmup: int = 1) -> float:
    """Median wall time (s) of fn() over `repeat` runs after `warmup` runs."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def figure(
    median: float, unit: str, baseline: str, baseline_median: float, higher_is_better: bool
) -> dict:
    """One bench figure in the layout of docs/contracts.md ("Bench figures"); `ratio` > 1
    always means "ours is better"."""
    if higher_is_better:
        ratio = median / baseline_median if baseline_median else float("inf")
    else:
        ratio = baseline_median / median if median else float("inf")
    return {
        "median": median,
        "unit": unit,
        "baseline": baseline,
        "baseline_median": baseline_median,
        "ratio": ratio,
    }
