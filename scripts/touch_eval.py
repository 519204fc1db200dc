"""The exact refine and the touch refine on real poses (the Q12 tables of docs/results.md).

For `--poses` real CMU poses (evenly spaced over the shipped benchmark set) and `--samples`
reactions each (seed = the pose's index), decoded with the shipped weights or `--weights`
(CapFix on; labelled weights draw "any" labels as `Copilot.generate` does, and for the touch
refine among the labels that make the touch, `Copilot.touch_labels`):

- the plain refine (`Copilot.refine`): exact lattice Inter, contact (part-SDF estimate), prior
  energy before and after, seconds;
- with `--touch T` also the touch refine with that target (or label): met per target, the
  reasons of the misses, the stage, the joint change and root move, the turn, seconds.

    .venv/bin/python scripts/touch_eval.py --poses 24 --samples 2 --touch left_shoulder_top:right_palm --out out/touch.json
    .venv/bin/python scripts/touch_eval.py --summary out/touch.json
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from pathlib import Path

import numpy as np


def run(
    poses: int, samples: int, touch: str | None, turn: bool, out: Path, weights, variant
) -> None:
    from gnochi_core.copilot.copilot import Copilot
    from gnochi_core.io.real_poses import load_real_poses
    from gnochi_core.pose import Pose

    real = load_real_poses()
    idx = np.unique(np.round(np.linspace(0, len(real) - 1, poses)).astype(int))
    cp = Copilot.from_files(weights=weights, variant=variant)
    cp.touch_turn = turn
    among = cp.touch_labels(touch) if touch else []
    rows = []
    for i in idx:
        name, pose_c = real[i]
        z = cp.sample_latents(samples, int(i))
        # the plain refine's R as `generate` decodes it for "any"; the touch refine's R with
        # the labels the touch draws among (the same latents; the same R without labels)
        free = cp.choose_labels(pose_c, samples, rng=np.random.default_rng([int(i), 1]))
        aa, t = cp.decode_poses(pose_c, z, labels=free)
        steered = cp.choose_labels(
            pose_c, samples, rng=np.random.default_rng([int(i), 1]), among=among
        )
        aa_t, t_t = cp.decode_poses(pose_c, z, labels=steered) if among else (aa, t)

        for k in range(samples):
            pose_r = Pose(aa[k], t[k])
            e0 = float(cp.prior_energy(aa[k : k + 1])[0])
            t0 = time.perf_counter()
            plain, info = cp.refine(pose_c, pose_r)
            row = {
                "pose": name,
                "sample": k,
                "label": free[k],
                "plain_seconds": time.perf_counter() - t0,
                "plain_inter_cm3": info["refine_inter_cm3"],
                "plain_stage": info["refine_stage"],
                "plain_contact": bool(cp.measure(pose_c, plain)["contact"]),
                "energy_before": e0,
                "energy_plain": float(cp.prior_energy(plain.axis_angle[None])[0]),
            }
            if touch:
                t0 = time.perf_counter()
                r, ti = cp.refine(pose_c, Pose(aa_t[k], t_t[k]), touch=touch)
                row.update(
                    touch_label=steered[k],
                    touch_seconds=time.perf_counter() - t0,
                    touch_stage=ti["touch_stage"],
                    touch_met=[bool(x["met"]) for x in ti["targets"]],
                    touch_reasons=[x["reason"] for x in ti["targets"]],
                    touch_inter_cm3=ti["refine_inter_cm3"],
                    touch_turn_deg=ti.get("touch_turn_deg", 0.0),
                    touch_joint_change_rad=ti["touch_joint_change_rad"],
                    touch_root_move_m=ti["touch_root_move_m"],
                    energy_touch=float(cp.prior_energy(r.axis_angle[None])[0]),
                )
            rows.append(row)
            print(json.dumps(row), flush=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"touch": touch, "turn": turn, "rows": rows}, indent=1))


def summary(files: list[Path]) -> dict:
    rows, touch = [], None
    for f in files:
        d = json.loads(f.read_text())
        rows += d["rows"]
        touch = d["touch"]
    n = len(rows)
    out = {
        "reactions": n,
        "plain_inter_le_1": float(np.mean([r["plain_inter_cm3"] <= 1.0 for r in rows])),
        "plain_contact": float(np.mean([r["plain_contact"] for r in rows])),
        "energy_before": float(np.mean([r["energy_before"] for r in rows])),
        "energy_plain": float(np.mean([r["energy_plain"] for r in rows])),
        "plain_seconds_median": float(np.median([r["plain_seconds"] for r in rows])),
        "plain_stages": dict(Counter(r["plain_stage"] for r in rows)),
    }
    if touch:
        met = [all(r["touch_met"]) for r in rows]
        out.update(
            touch=touch,
            touch_met=float(np.mean(met)),
            touch_labels=dict(Counter(r.get("touch_label", "any") for r in rows)),
            touch_inter_le_1=float(np.mean([r["touch_inter_cm3"] <= 1.0 for r in rows])),
            energy_touch=float(np.mean([r["energy_touch"] for r in rows])),
            touch_seconds_median=float(np.median([r["touch_seconds"] for r in rows])),
            turned=int(sum(abs(r["touch_turn_deg"]) > 0 for r in rows)),
            touch_joint_change_deg=float(
                np.degrees(np.mean([r["touch_joint_change_rad"] for r in rows]))
            ),
            touch_root_move_m=float(np.mean([r["touch_root_move_m"] for r in rows])),
            miss_reasons=dict(
                Counter(
                    x.split(":")[0]
                    for r in rows
                    for x, m in zip(r["touch_reasons"], r["touch_met"])
                    if not m
                )
            ),
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=24)
    ap.add_argument("--samples", type=int, default=2)
    ap.add_argument("--touch", help="a touch target or label (default: the plain refine only)")
    ap.add_argument("--no-turn", action="store_true", help="the touch refine may not turn R")
    ap.add_argument("--weights", help="a weights folder (default: the shipped weights)")
    ap.add_argument("--variant", help="the cVAE variant in --weights (default: e where present)")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--summary", nargs="+", type=Path, help="summarize earlier --out files")
    a = ap.parse_args()
    if a.summary:
        print(json.dumps(summary(a.summary), indent=1))
        return
    if a.out is None:
        ap.error("--out is required unless --summary")
    run(a.poses, a.samples, a.touch, not a.no_turn, a.out, a.weights, a.variant)
    print(json.dumps(summary([a.out]), indent=1))


if __name__ == "__main__":
    main()
