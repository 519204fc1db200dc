"""`gnochi check --pair P [--json] [--body open]`: the exact contact metrics of a pair.

Keys (docs/contracts.md, "CLI verbs", `check`): inter_cm3, iou, min_distance_m, contact,
self_inter_cm3, plus the extras of `gnochi_core.collision.metrics.check.check_pair` and pair,
body, seconds.
A bad pair file (wrong format string, NaN, a missing field) is a ValueError from
`read_pair`, which `gnochi` prints as one line with exit status 2.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

log = logging.getLogger(__name__)

#: docs/contracts.md, "Metrics": the metrics use a voxel grid of <= 5 mm.
MAX_VOXEL = 0.005


def add_arguments(p):
    p.add_argument(
        "--pair",
        required=True,
        type=Path,
        help="pair file: gnochi-pair/1 .json or .npz, both poses in world coordinates",
    )
    p.add_argument(
        "--body",
        default=None,
        help="'open', 'smpl' (GNOCHI_SMPL_PATH) or a body .npz/.pkl "
        "(default: the body the pair names)",
    )
    p.add_argument(
        "--voxel",
        type=float,
        default=MAX_VOXEL,
        help=f"voxel edge in metres (<= {MAX_VOXEL}; default {MAX_VOXEL})",
    )


def run(args) -> dict:
    from gnochi_core.body.model import Body
    from gnochi_core.body.registry import load_body_data
    from gnochi_core.collision.metrics.check import check_pair
    from gnochi_core.io.posefile import read_pair

    if not (0 < args.voxel <= MAX_VOXEL):
        raise ValueError(f"--voxel must be in (0, {MAX_VOXEL}] metres, got {args.voxel}")
    pair = read_pair(args.pair)
    spec = args.body if args.body is not None else pair.body
    body = Body(load_body_data(spec))
    t0 = time.perf_counter()
    try:
        result = check_pair(body, pair.a, pair.b, voxel=args.voxel)
    except ImportError as e:  # libigl (the [train] extra) is needed for the exact check
        raise ValueError(f"the exact check needs libigl: {e}") from None
    result.update(pair=str(args.pair), body=str(spec), seconds=time.perf_counter() - t0)
    log.debug("checked %s in %.3f s", args.pair, result["seconds"])
    return result


def format_text(r: dict) -> str:
    rows = [
        ("intersection volume", f"{r['inter_cm3']:.1f} cm³"),
        ("IoU", f"{r['iou']:.5f}"),
        ("min surface distance", f"{r['min_distance_m'] * 100:.2f} cm"),
        ("contact", "yes" if r["contact"] else "no"),
        (
            "self-intersection",
            f"{r['self_inter_cm3']:.1f} cm³ (a {r['self_inter_a_cm3']:.1f}, "
            f"b {r['self_inter_b_cm3']:.1f})",
        ),
        (
            "capsule overlap",
            f"min D {r['capsule_min_d_m'] * 100:.2f} cm, {r['capsule_overlaps']} of 576 pairs < 0",
        ),
    ]
    w = max(len(k) for k, _ in rows)
    head = f"check {r['pair']} (body {r['body']}, {r['voxel_m'] * 1000:g} mm voxels, {r['seconds']:.2f} s)"
    return "\n".join([head] + [f"  {k:<{w}}  {v}" for k, v in rows])
