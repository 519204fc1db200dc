"""`gnochi bench generate` runs end to end (no timing is asserted: speed is the bench's job)."""

from __future__ import annotations

import pytest

pytest.importorskip("torch")
pytest.importorskip("igl")


def test_bench_generate_runs_and_reports_every_figure():
    from gnochi_core.bench.generate import run

    out = run(repeat=1)
    assert set(out) == {
        "generate_10",
        "interpolate_decode",
        "refine",
        "refine_touch",
        "diagnostics",
    }
    for fig in out.values():
        assert fig["median"] > 0 and fig["baseline_median"] > 0
    met, n = (int(x) for x in out["refine_touch"]["met"].split("/"))
    assert n == 3 and 0 <= met <= n
