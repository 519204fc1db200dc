"""`gnochi bench [collision|generate|train|all]`: medians plus a baseline measured in the same run.

Each area is a module `gnochi_core.bench.<area>` with `run(repeat: int) -> {FIGURE: figure}`
(see gnochi_core.bench.timing.figure for the layout).
"""

from __future__ import annotations

import importlib

from gnochi_core.cli.argtypes import whole

AREAS = ("collision", "generate", "train")


def add_arguments(p):
    p.add_argument("area", nargs="?", default="all", choices=AREAS + ("all",))
    p.add_argument(
        "--repeat",
        type=whole("--repeat", 1, 1000),
        default=7,
        help="timed runs per figure (median reported; 1..1000)",
    )


def run(args) -> dict:
    if args.repeat < 1:
        raise ValueError("--repeat must be >= 1")
    from gnochi_core.bench.timing import one_core

    areas = AREAS if args.area == "all" else (args.area,)
    out = {}
    with one_core():
        for area in areas:
            try:
                mod = importlib.import_module(f"gnochi_core.bench.{area}")
            except ModuleNotFoundError as e:
                if e.name != f"gnochi_core.bench.{area}" or args.area != "all":
                    raise
                continue
            out.update(mod.run(args.repeat))
    return out


def format_text(r: dict) -> str:
    lines = [f"{'figure':22s} {'median':>12s} {'unit':8s} {'baseline':>12s}  ratio  (baseline)"]
    for k, f in r.items():
        lines.append(
            f"{k:22s} {f['median']:12.4g} {f['unit']:8s} {f['baseline_median']:12.4g}  "
            f"{f['ratio']:5.1f}x ({f['baseline']})"
        )
    return "\n".join(lines)
