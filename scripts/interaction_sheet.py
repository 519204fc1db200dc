"""One real pose x several interaction labels as a contact sheet (docs/results.md, variant e).

For a real CMU pose of the benchmark set (`--pose`, a name of gnochi_core/assets/poses_real)
and each label (`--labels`, default the first six of the weights' vocabulary), `--samples`
reactions are decoded for that label from label-conditioned weights (variant e), with the
exact refine (which also makes the label's declared contacts) unless `--no-refine`. Each tile
names the label, whether the label is realized (`synth.contacts.label_realization`: every
declared contact within 2 cm) before and after the refine, and the exact-lattice Inter.

    .venv/bin/python scripts/interaction_sheet.py --weights runs/default --pose 13_05_f3 \\
        --png docs/img/interactions_13_05_f3.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--weights", type=Path, help="weights folder with cvae_e.npz (default: shipped)"
    )
    ap.add_argument("--pose", required=True, help="a pose name of the real-pose benchmark set")
    ap.add_argument("--labels", help="comma-separated labels (default: the first six)")
    ap.add_argument("--samples", type=int, default=1, help="reactions per label")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-refine", action="store_true")
    ap.add_argument("--png", type=Path, required=True)
    a = ap.parse_args()

    from gnochi_core.body.regions import body_regions
    from gnochi_core.copilot.copilot import Copilot
    from gnochi_core.io.real_poses import load_real_poses
    from gnochi_core.render import GREEN, PURPLE
    from gnochi_core.render.grid import render_grid
    from gnochi_core.render.png import write_png
    from gnochi_core.synth.contacts import label_realization

    cp = Copilot.from_files(weights=a.weights)
    labels = cp.interactions()[1:]
    if not labels:
        raise SystemExit("these weights are not label-conditioned: train variant e first")
    wanted = [x.strip() for x in a.labels.split(",")] if a.labels else labels[:6]
    for x in wanted:
        cp.check_interaction(x)
    real = dict(load_real_poses())
    if a.pose not in real:
        raise SystemExit(f"unknown pose {a.pose!r}; e.g. {', '.join(list(real)[:5])}")
    pose_c = real[a.pose]
    regions = body_regions(cp.body.data)
    vc = cp.body.forward(pose_c.axis_angle, pose_c.transl).vertices
    mesh_c = {"vertices": vc, "faces": cp.body.faces, "color": PURPLE, "name": "conditioning"}
    scenes, tiles, rows = [], [], []
    for label in wanted:
        raw = cp.generate(pose_c, n=a.samples, seed=a.seed, interaction=label, refine=False)
        done = (
            raw
            if a.no_refine
            else cp.generate(pose_c, n=a.samples, seed=a.seed, interaction=label, refine=True)
        )
        for r0, r in zip(raw, done, strict=True):
            v0 = cp.body.forward(r0.pose.axis_angle, r0.pose.transl).vertices
            vr = cp.body.forward(r.pose.axis_angle, r.pose.transl).vertices
            before = label_realization(vc, v0, cp.body.faces, regions, label)
            after = label_realization(vc, vr, cp.body.faces, regions, label)
            inter = r.info.get("refine_inter_cm3", r.inter_cm3)
            rows.append(
                {
                    "label": label,
                    "index": r.index,
                    "realized_before": before["realized"],
                    "realized_after": after["realized"],
                    "worst_before_m": before["worst_m"],
                    "worst_after_m": after["worst_m"],
                    "inter_cm3": inter,
                }
            )
            mesh_r = {"vertices": vr, "faces": cp.body.faces, "color": GREEN, "name": label}
            scenes.append([mesh_c, mesh_r])
            mark = lambda ok: "yes" if ok else "no"  # noqa: E731
            tiles.append(
                f"{label} {mark(before['realized'])}->{mark(after['realized'])} {inter:.1f}cm3"
            )
    a.png.parent.mkdir(parents=True, exist_ok=True)
    write_png(a.png, render_grid(scenes, ncols=min(3, len(scenes)), labels=tiles))
    print(json.dumps({"pose": a.pose, "png": str(a.png), "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
