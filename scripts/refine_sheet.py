"""Before / after the exact refine on real poses, as a contact sheet (docs/results.md).

For `--poses` real CMU poses of the benchmark set (evenly spaced over it) one reaction each
(seed = the pose's index, `Copilot.generate`, CapFix on), two tiles side by side: R as
decoded ("before") and R after the refine ("after"; with `--touch`, the touch refine, whose
labelled weights draw the label among those that make the touch). Each tile says the exact
lattice Inter and whether R touches C; an "after" tile with a touch target says whether it
was met. C purple, R green.

    .venv/bin/python scripts/refine_sheet.py --poses 6 --touch left_shoulder_top:right_palm \\
        --png docs/img/refine_before_after.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, help="a weights folder (default: the shipped ones)")
    ap.add_argument("--poses", type=int, default=6)
    ap.add_argument("--touch", help="a touch target or label for the refine (default: none)")
    ap.add_argument("--png", type=Path, required=True)
    a = ap.parse_args()

    from gnochi_core.copilot.copilot import Copilot
    from gnochi_core.copilot.refine import Refiner
    from gnochi_core.io.real_poses import load_real_poses
    from gnochi_core.render import GREEN, PURPLE
    from gnochi_core.render.grid import render_grid
    from gnochi_core.render.png import write_png

    cp = Copilot.from_files(weights=a.weights)
    real = load_real_poses()
    idx = np.unique(np.round(np.linspace(0, len(real) - 1, a.poses)).astype(int))
    scenes, tiles, rows = [], [], []
    for i in idx:
        name, pose_c = real[int(i)]
        (r0,) = cp.generate(pose_c, n=1, seed=int(i), refine=False)
        (r1,) = cp.generate(pose_c, n=1, seed=int(i), refine=True, touch=a.touch)
        vc = cp.body.forward(pose_c.axis_angle, pose_c.transl).vertices
        mesh_c = {"vertices": vc, "faces": cp.body.faces, "color": PURPLE, "name": name}
        ref = Refiner(cp.body, cp.part_sdf, cp.skin_faces, pose_c)
        row = {"pose": name, "label_before": r0.interaction, "label_after": r1.interaction}
        for key, r in (("before", r0), ("after", r1)):
            inter = ref.inter(r.pose.axis_angle, r.pose.transl)
            touch = ref.touching(r.pose.axis_angle, r.pose.transl, inter)
            row[f"inter_{key}_cm3"], row[f"contact_{key}"] = inter, bool(touch)
            v = cp.body.forward(r.pose.axis_angle, r.pose.transl).vertices
            scenes.append([mesh_c, {"vertices": v, "faces": cp.body.faces, "color": GREEN}])
            text = f"{name} {key} {inter:.0f}CM3 {'TOUCH' if touch else 'APART'}"
            if key == "after" and a.touch:
                met = all(t["met"] for t in r.info.get("targets", []))
                row["touch_met"] = met
                text += " MET" if met else " MISSED"
            tiles.append(text)
        rows.append(row)
    a.png.parent.mkdir(parents=True, exist_ok=True)
    write_png(a.png, render_grid(scenes, ncols=4, labels=tiles, label_scale=1))
    print(json.dumps({"png": str(a.png), "touch": a.touch, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
