"""`gnochi body --pose P --out X.glb --png X.png`: pose the body, write a mesh and a picture."""

from __future__ import annotations

import logging
from pathlib import Path

log = logging.getLogger(__name__)


def add_arguments(p):
    p.add_argument(
        "--pose", required=True, help="pose file (gnochi-pose/1 .json or .npz), or an example name"
    )
    p.add_argument("--out", type=Path, help="write the posed mesh here (.glb)")
    p.add_argument("--png", type=Path, help="write a picture here (.png)")
    p.add_argument(
        "--body",
        default="open",
        help="'open' (default), 'smpl' (GNOCHI_SMPL_PATH) or a body .npz/.pkl",
    )
    p.add_argument("--renderer", default="auto", choices=("auto", "numpy", "blender"))
    p.add_argument("--overwrite", action="store_true", help="replace existing --out / --png files")


def run(args) -> dict:
    import numpy as np

    from gnochi_core.body.model import Body
    from gnochi_core.body.registry import load_body_data
    from gnochi_core.io.examples import resolve_pose
    from gnochi_core.render import GREY, render_png
    from gnochi_core.render.glb import write_glb
    from gnochi_core.util.outputs import check_output_file

    if args.out is None and args.png is None:
        raise ValueError("nothing to write: give --out X.glb and/or --png X.png")
    if args.out is not None and args.out.suffix.lower() != ".glb":
        raise ValueError(f"--out must end in .glb, got {args.out}")
    inputs = [Path(args.pose), Path(args.body)]  # names that are no file clash with nothing
    for flag, path in (("--out", args.out), ("--png", args.png)):
        if path is not None:
            check_output_file(path, flag=flag, overwrite=args.overwrite, inputs=inputs)
    pose = resolve_pose(args.pose)
    body = Body(load_body_data(args.body))
    out = body.forward(pose.axis_angle, pose.transl)
    mesh = {"vertices": out.vertices, "faces": body.faces, "color": GREY, "name": "body"}
    result = {
        "pose": str(args.pose),
        "vertices": int(out.vertices.shape[0]),
        "height_m": float(np.ptp(out.vertices[:, 1])),
        "bbox_min": out.vertices.min(0),
        "bbox_max": out.vertices.max(0),
    }
    if args.out is not None:
        write_glb(args.out, [mesh])
        result["glb"] = str(args.out)
        log.info("wrote %s", args.out)
    if args.png is not None:
        result["renderer"] = render_png(args.png, [mesh], backend=args.renderer)
        result["png"] = str(args.png)
        log.info("wrote %s", args.png)
    return result


def format_text(r: dict) -> str:
    lines = [f"posed {r['pose']}: {r['vertices']} vertices, height {r['height_m']:.3f} m"]
    for k in ("glb", "png"):
        if k in r:
            lines.append(f"  {k}: {r[k]}")
    return "\n".join(lines)
