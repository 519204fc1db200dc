"""`gnochi generate --pose P --samples N --seed S --out O [--no-fix] [--refine]`.

Writes into O: sample_NNN.json (R's world pose, gnochi-pose/1), sample_NNN.glb (C purple + R
green), sheet.png (all samples), summary.json (the --json object). Existing files in O are
never overwritten unless --overwrite is given.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

log = logging.getLogger(__name__)


def add_arguments(p):
    p.add_argument("--pose", required=True, help="conditioning pose file, or a shipped example name")
    p.add_argument("--samples", type=int, default=8, help="number of reactions (1..1000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--no-fix", dest="fix", action="store_false", help="skip CapFix")
    p.add_argument("--refine", action="store_true", help="exact SDF refine of R (C held fixed)")
    p.add_argument("--weights", default=None, help="weights folder (default: the shipped weights)")
    p.add_argument("--body", default="open", help="'open' (default), 'smpl', or a body file")
    p.add_argument("--metrics", choices=("auto", "exact", "estimate"), default="auto",
                   help="exact voxel metrics need the [train] extra (igl); estimate is numpy-only")
    p.add_argument("--no-png", dest="png", action="store_false", help="skip the contact sheet")
    p.add_argument("--overwrite", action="store_true", help="replace files of an earlier run in --out")


def pair_metrics(body, pose_c, pose_r, mode: str, estimate: dict | None = None) -> dict:
    """Inter, IoU, min distance, contact: exact (igl) when available/asked, else the estimate."""
    if mode in ("auto", "exact"):
        try:
            from gnochi_core.collision.metrics import check_pair

            m = check_pair(body, pose_c, pose_r)
        except ImportError as e:  # igl is in the [train] extra, not in the numpy-only runtime
            if mode == "exact":
                raise ValueError(f"--metrics exact needs the [train] extra ({e}); pip install -e '.[train]'") from None
        else:
            return {k: m[k] for k in ("inter_cm3", "iou", "min_distance_m", "contact")} | {"metrics": "exact"}
    return dict(estimate) | {"metrics": "estimate"}


def prepare_out(out: Path, names: list[str], overwrite: bool) -> None:
    out.mkdir(parents=True, exist_ok=True)
    clash = [n for n in names if (out / n).exists()]
    if clash and not overwrite:
        raise FileExistsError(f"{out} already holds {clash[0]} (and {len(clash) - 1} more); "
                              "choose another --out or pass --overwrite")


def run(args) -> dict:
    from gnochi_core.copilot import Copilot
    from gnochi_core.data.examples import resolve_pose
    from gnochi_core.data.posefile import write_pose
    from gnochi_core.render import GREEN, PURPLE
    from gnochi_core.render.glb import write_glb
    from gnochi_core.util import atomic_write_json

    pose_c = resolve_pose(args.pose)
    t0 = time.perf_counter()
    cp = Copilot.from_files(body=args.body, weights=args.weights)
    reactions = cp.generate(pose_c, n=args.samples, seed=args.seed, fix=args.fix, refine=args.refine)
    seconds = time.perf_counter() - t0
    names = [f"sample_{i:03d}{ext}" for i in range(len(reactions)) for ext in (".json", ".glb")]
    names += ["summary.json"] + (["sheet.png"] if args.png else [])
    prepare_out(args.out, names, args.overwrite)

    oc = cp.body.forward(pose_c.axis_angle, pose_c.transl)
    mesh_c = {"vertices": oc.vertices, "faces": cp.body.faces, "color": PURPLE, "name": "conditioning"}
    samples, scenes, labels = [], [], []
    for r in reactions:
        vr = cp.body.forward(r.pose.axis_angle, r.pose.transl).vertices
        mesh_r = {"vertices": vr, "faces": cp.body.faces, "color": GREEN, "name": "reaction"}
        est = {"inter_cm3": r.inter_cm3, "iou": r.iou, "min_distance_m": r.min_distance_m,
               "contact": r.contact}
        m = pair_metrics(cp.body, pose_c, r.pose, args.metrics, est)
        d = r.to_dict() | m
        samples.append(d)
        write_pose(args.out / f"sample_{r.index:03d}.json", r.pose)
        write_glb(args.out / f"sample_{r.index:03d}.glb", [mesh_c, mesh_r])
        scenes.append([mesh_c, mesh_r])
        labels.append(f"#{r.index} {m['inter_cm3']:.0f}cm3 {100 * m['min_distance_m']:.1f}cm")
    result = {"pose": str(args.pose), "seed": args.seed, "fix": args.fix, "refine": args.refine,
              "samples": samples, "seconds": seconds, "out": str(args.out)}
    if args.png:
        from gnochi_core.render.grid import render_grid
        from gnochi_core.render.png import write_png

        ncols = min(4, len(scenes))
        write_png(args.out / "sheet.png", render_grid(scenes, ncols=ncols, labels=labels))
        result["png"] = str(args.out / "sheet.png")
    atomic_write_json(args.out / "summary.json", result)
    return result


def format_text(r: dict) -> str:
    head = f"{'#':>3} {'Inter cm3':>10} {'IoU e3':>8} {'min dist cm':>12} {'contact':>8} {'prior E':>8}"
    lines = [f"{len(r['samples'])} reactions to {r['pose']} (seed {r['seed']}, "
             f"CapFix {'on' if r['fix'] else 'off'}, refine {'on' if r['refine'] else 'off'}) "
             f"in {r['seconds']:.2f} s; metrics: {r['samples'][0]['metrics']}", head]
    for s in r["samples"]:
        lines.append(f"{s['index']:3d} {s['inter_cm3']:10.2f} {1e3 * s['iou']:8.3f} "
                     f"{100 * s['min_distance_m']:12.2f} {'yes' if s['contact'] else 'no':>8} "
                     f"{s['prior_energy']:8.2f}")
    lines.append(f"wrote {r['out']}/sample_*.json, sample_*.glb" + (", sheet.png" if "png" in r else ""))
    return "\n".join(lines)
