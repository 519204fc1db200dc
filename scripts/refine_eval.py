"""(d) + the exact refine on `gnochi eval`'s ID conditioning poses and latents (seed 0).

Each sample is decoded with CapFix (the shipped weights, `Copilot.decode_many`), then
refined (`refine=True`: the resolver, then the rigid backstop where it falls short), and
both are checked exactly (5 mm voxels, igl). Rows record the refine's stage, its rigid
move and its own Inter (which should equal the check's), and the seconds per sample.
docs/results.md ("Beyond the paper") was made with two processes and a summary:

    python scripts/refine_eval.py --data data/default --part 0 --parts 2 --out out/refine_0.json &
    python scripts/refine_eval.py --data data/default --part 1 --parts 2 --out out/refine_1.json
    python scripts/refine_eval.py --summary out/refine_0.json out/refine_1.json

Needs the [train] extra (igl) for the exact check.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from pathlib import Path

import numpy as np


def run(data: str, part: int, parts: int, samples: int, out: Path) -> None:
    from gnochi_core.collision.metrics.check import check_pair
    from gnochi_core.copilot.copilot import Copilot
    from gnochi_core.models.evaluate import EvalConfig, conditioning_pose, id_inputs
    from gnochi_core.models.train.data import load_split
    from gnochi_core.pose import Pose

    cfg = EvalConfig()
    cp = Copilot.default()
    p0 = cp.body.rest_joints()[0]
    sel, f, z, _ = id_inputs(load_split(data, "test"), p0, cp.latent, cfg)  # `gnochi eval`'s own
    rows, t0 = [], time.time()
    for i in range(part, len(sel), parts):
        aa_c, t_c = conditioning_pose(f.theta_c[i], p0)
        pc = Pose(np.asarray(aa_c), np.asarray(t_c))
        raw = cp.decode_many(pc, z[i, :samples])
        t1 = time.time()
        ref = cp.decode_many(pc, z[i, :samples], refine=True)
        per = (time.time() - t1) / len(ref)  # decode + refine, per sample (the pose's mean)
        for a, b in zip(raw, ref):
            ca, cb = check_pair(cp.body, pc, a.pose), check_pair(cp.body, pc, b.pose)
            rows.append(
                {
                    "pose": int(i),
                    "inter_before": ca["inter_cm3"],
                    "contact_before": bool(ca["contact"]),
                    "inter_after": cb["inter_cm3"],
                    "contact_after": bool(cb["contact"]),
                    "dist_after": cb["min_distance_m"],
                    "steps": b.info.get("refine_steps"),
                    "stage": b.info.get("refine_stage"),
                    "backstop_m": b.info.get("refine_backstop_m"),
                    "inter_refine": b.info.get("refine_inter_cm3"),
                    "refine_s": per,
                }
            )
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "seconds": time.time() - t0}))
    print(f"part {part}: {len(rows)} samples in {time.time() - t0:.0f} s -> {out}")


def summary(files: list[Path]) -> None:
    rows = [r for p in files for r in json.loads(p.read_text())["rows"]]
    ib, ia = (np.array([r[k] for r in rows]) for k in ("inter_before", "inter_after"))
    cb, ca = (np.array([r[k] for r in rows]) for k in ("contact_before", "contact_after"))
    st = np.array([r["steps"] for r in rows])
    print(f"{len(rows)} samples. (d): Inter {ib.mean():.1f} cm³, contact {cb.mean():.1%}")
    print(
        f"(d) + refine: Inter {ia.mean():.2f} cm³ (max {ia.max():.1f}), <= 1 cm³ {(ia <= 1).mean():.1%}, "
        f"contact {ca.mean():.1%}, kept {ca[cb].mean():.1%} ({ca[cb].sum()}/{cb.sum()}), "
        f"steps median {np.median(st):.0f} max {st.max()}"
    )
    if all("stage" in r for r in rows):  # files written since the backstop
        stages = Counter(r["stage"] for r in rows)
        moved = np.array([r["backstop_m"] for r in rows if r["backstop_m"] > 0])
        sec = np.array([r["refine_s"] for r in rows])
        agree = np.mean([r["inter_refine"] == r["inter_after"] for r in rows])
        print("stages: " + ", ".join(f"{k} {v}" for k, v in stages.most_common()))
        if len(moved):
            print(
                f"rigid moves: {len(moved)}, median {np.median(moved) * 100:.1f} cm, max {moved.max() * 100:.1f} cm"
            )
        print(
            f"decode + refine: {sec.mean():.2f} s per sample (pose means: max {sec.max():.2f} s); "
            f"refine's own Inter = the exact check's for {agree:.1%}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", help="data set folder (its test split is ID)")
    ap.add_argument("--part", type=int, default=0)
    ap.add_argument("--parts", type=int, default=1)
    ap.add_argument("--samples", type=int, default=10, help="samples per pose (at most 10)")
    ap.add_argument("--out", type=Path, default=Path("out/refine_eval.json"))
    ap.add_argument("--summary", nargs="+", type=Path, help="summarise these result files instead")
    a = ap.parse_args()
    if a.summary:
        summary(a.summary)
    elif not a.data:
        ap.error("--data is required (or --summary FILES)")
    else:
        run(a.data, a.part, a.parts, a.samples, a.out)


if __name__ == "__main__":
    main()
