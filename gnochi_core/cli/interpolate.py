"""`gnochi interpolate --pose P --seed-a A --seed-b B --steps K --out O`: a latent filmstrip.

z_a and z_b are the first latents of seeds A and B (as `gnochi generate --seed A` sample 0);
the K steps slerp between them (t = 0 .. 1). Writes step_NN.json and filmstrip.png. O must be
new, empty or an earlier `gnochi interpolate` output, which is replaced only with --overwrite
(its steps beyond the new count are removed); a folder holding anything else is refused.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from gnochi_core.cli.argtypes import whole


def add_arguments(p):
    p.add_argument(
        "--pose", required=True, help="conditioning pose file, or a shipped example name"
    )
    p.add_argument("--seed-a", type=whole("--seed-a", 0, 4294967295), required=True)
    p.add_argument("--seed-b", type=whole("--seed-b", 0, 4294967295), required=True)
    p.add_argument("--steps", type=whole("--steps", 2, 1000), default=8)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--no-fix", dest="fix", action="store_false")
    p.add_argument("--weights", default=None)
    p.add_argument("--body", default="open")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an earlier interpolate output in --out (its stale steps are removed)",
    )


_OWN = re.compile(r"^(?:step_\d{2,}\.json|filmstrip\.png)$")


def run(args) -> dict:
    from gnochi_core.cli.generate import pose_inputs
    from gnochi_core.copilot.copilot import Copilot
    from gnochi_core.io.examples import resolve_pose
    from gnochi_core.io.posefile import write_pose
    from gnochi_core.render import GREEN, PURPLE
    from gnochi_core.render.grid import render_grid
    from gnochi_core.render.png import write_png
    from gnochi_core.util.outputs import plan_output_folder

    if not 2 <= args.steps <= 64:
        raise ValueError(f"--steps must be between 2 and 64, got {args.steps}")
    plan = plan_output_folder(
        args.out,
        flag="--out",
        verb="interpolate",
        overwrite=args.overwrite,
        owns=lambda rel: bool(_OWN.match(rel)),
        inputs=pose_inputs(args),
    )
    pose_c = resolve_pose(args.pose)
    cp = Copilot.from_files(body=args.body, weights=args.weights)
    z_a = cp.sample_latents(1, args.seed_a)[0]
    z_b = cp.sample_latents(1, args.seed_b)[0]
    ts = np.linspace(0.0, 1.0, args.steps)
    names = [f"step_{i:02d}.json" for i in range(args.steps)] + ["filmstrip.png"]
    plan.prepare(names)
    zs = np.stack([Copilot.interpolate(z_a, z_b, t) for t in ts])
    aa, tr = cp.decode_poses(pose_c, zs, fix=args.fix)
    oc = cp.body.forward(pose_c.axis_angle, pose_c.transl)
    mesh_c = {"vertices": oc.vertices, "faces": cp.body.faces, "color": PURPLE}
    scenes, steps = [], []
    from gnochi_core.pose import Pose

    for i, t in enumerate(ts):
        pose = Pose(aa[i], tr[i], body=pose_c.body)
        write_pose(args.out / f"step_{i:02d}.json", pose)
        vr = cp.body.forward(aa[i], tr[i]).vertices
        scenes.append([mesh_c, {"vertices": vr, "faces": cp.body.faces, "color": GREEN}])
        steps.append({"t": float(t), "file": f"step_{i:02d}.json"})
    img = render_grid(
        scenes, ncols=args.steps, labels=[f"t={t:.2f}" for t in ts], shared_camera=True
    )
    write_png(args.out / "filmstrip.png", img)
    return {
        "pose": str(args.pose),
        "seed_a": args.seed_a,
        "seed_b": args.seed_b,
        "steps": steps,
        "png": str(args.out / "filmstrip.png"),
        "out": str(args.out),
    }


def format_text(r: dict) -> str:
    return (
        f"{len(r['steps'])} steps from seed {r['seed_a']} to seed {r['seed_b']} on {r['pose']}\n"
        f"wrote {r['out']}/step_*.json and {r['png']}"
    )
