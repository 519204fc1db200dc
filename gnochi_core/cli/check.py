"""`gnochi check --pair P [--json] [--body open] [--voxel H] [--metrics auto|exact|estimate]`:
the contact metrics of a pair.

Keys (docs/contracts.md, "CLI verbs", `check`): inter_cm3, iou, min_distance_m, contact,
self_inter_cm3, plus the extras of `gnochi_core.collision.metrics.check.check_pair` and pair,
body, seconds, metrics.

`--metrics exact` is the exact check (needs libigl and scipy, the [train] extra). `estimate`
is the numpy fast estimate on the open body's part SDF (`collision.metrics.estimate`), as
`gnochi generate` reports it: Inter, IoU, min distance and contact, with the capsule
distances and mesh volumes; the self-intersection is not estimated (null). `auto` (the
default) is exact where libigl is installed, else the estimate, and says so on stderr. The
output carries `metrics: "exact" | "estimate"`.
A bad pair file (wrong format string, NaN, a missing field) is a ValueError from
`read_pair`, which `gnochi` prints as one line with exit status 2.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from gnochi_core.cli.argtypes import number, require_extra

log = logging.getLogger(__name__)

#: docs/contracts.md, "Metrics": the metrics use a voxel grid of <= 5 mm.
MAX_VOXEL = 0.005
#: What the exact check imports.
EXACT_MODULES = ("igl", "scipy")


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
        type=number("--voxel", lo=0, lo_open=True, unit="metres"),
        default=MAX_VOXEL,
        help=f"voxel edge in metres (<= {MAX_VOXEL}; default {MAX_VOXEL})",
    )
    p.add_argument(
        "--metrics",
        choices=("auto", "exact", "estimate"),
        default="auto",
        help="exact needs the [train] extra (libigl); estimate is the numpy fast SDF "
        "(open body); auto: exact where libigl is installed",
    )


def _read_pair(path: Path):
    """`read_pair` with the errors of a damaged file as ValueErrors naming it."""
    import zipfile

    from gnochi_core.io.posefile import read_pair
    from gnochi_core.util.files import check_input_file

    check_input_file(path, "pair file")
    try:
        return read_pair(path)
    except zipfile.BadZipFile as e:
        raise ValueError(
            f"{path}: not a readable pair file: it is truncated or damaged ({e}); re-create it"
        ) from None
    except RecursionError:
        raise ValueError(
            f"{path}: JSON nested too deeply to be a pair file; re-create the file"
        ) from None
    except OverflowError:
        raise ValueError(
            f"{path}: a number in the pair file is too large for a pose; fix or re-create it"
        ) from None


def _mode(choice: str) -> str:
    if choice == "estimate":
        return "estimate"
    if choice == "exact":
        require_extra(EXACT_MODULES, "--metrics exact (the exact voxel check)")
        return "exact"
    try:
        require_extra(EXACT_MODULES, "the exact check")
    except ValueError as e:
        log.info("gnochi check: %s; reporting the numpy estimate instead", e)
        return "estimate"
    return "exact"


def run(args) -> dict:
    from gnochi_core.body.model import Body
    from gnochi_core.body.registry import load_body_data
    from gnochi_core.collision.metrics.lattice import LatticeTooLarge

    if not (0 < args.voxel <= MAX_VOXEL):
        raise ValueError(f"--voxel must be in (0, {MAX_VOXEL}] metres, got {args.voxel}")
    pair = _read_pair(args.pair)
    spec = args.body if args.body is not None else pair.body
    body = Body(load_body_data(spec))
    mode = _mode(args.metrics)
    t0 = time.perf_counter()
    try:
        if mode == "exact":
            from gnochi_core.collision.metrics.check import check_pair

            result = check_pair(body, pair.a, pair.b, voxel=args.voxel)
        else:
            result = estimate_check(body, spec, pair.a, pair.b, args.voxel)
    except LatticeTooLarge as e:
        raise ValueError(
            f"--voxel {args.voxel:g}: {e}; pass --voxel {e.min_voxel:.3g} or larger"
        ) from None
    result.update(
        pair=str(args.pair), body=str(spec), seconds=time.perf_counter() - t0, metrics=mode
    )
    log.debug("checked %s in %.3f s (%s)", args.pair, result["seconds"], mode)
    return result


def estimate_check(body, spec, pose_a, pose_b, voxel: float) -> dict:
    """The check's keys from the numpy estimate (`estimate_pair`); self-intersection is None."""
    import numpy as np

    from gnochi_core.collision.capsules import capsule_distance_matrix, fit_capsules, pose_capsules
    from gnochi_core.collision.metrics.check import in_contact
    from gnochi_core.collision.metrics.estimate import estimate_pair, mesh_volume
    from gnochi_core.collision.sdf.asset import load_part_sdf

    sdf = load_part_sdf()
    if sdf.num_vertices != body.num_vertices:
        raise ValueError(
            f"--body {spec}: the numpy estimate uses the open body's part SDF "
            f"({sdf.num_vertices} vertices) and cannot measure this {body.num_vertices}-vertex "
            "body; the exact check can: pip install 'gnochi[train]'"
        )
    out_a = body.forward(pose_a.axis_angle, pose_a.transl)
    out_b = body.forward(pose_b.axis_angle, pose_b.transl)
    est = estimate_pair(sdf, body, out_a, out_b, voxel=voxel)
    caps = body.data.capsules
    caps = np.asarray(fit_capsules(body.data) if caps is None else caps)
    seg, rad = pose_capsules(caps, np.stack([out_a.transforms, out_b.transforms]))
    D = capsule_distance_matrix(seg[0], rad, seg[1], rad)
    return {
        "inter_cm3": float(est["inter_cm3"]),
        "iou": float(est["iou"]),
        "min_distance_m": float(est["min_distance_m"]),
        "contact": in_contact(est["min_distance_m"], est["inter_cm3"]),
        "self_inter_cm3": None,
        "self_inter_a_cm3": None,
        "self_inter_b_cm3": None,
        "volume_a_cm3": mesh_volume(out_a.vertices, body.faces) * 1e6,
        "volume_b_cm3": mesh_volume(out_b.vertices, body.faces) * 1e6,
        "capsule_min_d_m": float(D.min()),
        "capsule_overlaps": int((D < 0).sum()),
        "voxel_m": float(voxel),
    }


def format_text(r: dict) -> str:
    if r["self_inter_cm3"] is None:
        self_row = "not estimated (the exact check measures it: pip install 'gnochi[train]')"
    else:
        self_row = (
            f"{r['self_inter_cm3']:.1f} cm³ (a {r['self_inter_a_cm3']:.1f}, "
            f"b {r['self_inter_b_cm3']:.1f})"
        )
    rows = [
        ("intersection volume", f"{r['inter_cm3']:.1f} cm³"),
        ("IoU", f"{r['iou']:.5f}"),
        ("min surface distance", f"{r['min_distance_m'] * 100:.2f} cm"),
        ("contact", "yes" if r["contact"] else "no"),
        ("self-intersection", self_row),
        (
            "capsule overlap",
            f"min D {r['capsule_min_d_m'] * 100:.2f} cm, {r['capsule_overlaps']} of 576 pairs < 0",
        ),
    ]
    w = max(len(k) for k, _ in rows)
    kind = (
        "exact"
        if r.get("metrics", "exact") == "exact"
        else "estimate: numpy fast SDF, not the exact check"
    )
    head = (
        f"check {r['pair']} (body {r['body']}, {r['voxel_m'] * 1000:g} mm voxels, "
        f"{r['seconds']:.2f} s); metrics: {kind}"
    )
    return "\n".join([head] + [f"  {k:<{w}}  {v}" for k, v in rows])
