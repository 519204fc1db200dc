"""The paper's Figure 3 for a built dataset: base pair, augmented pair, resolved pair.

    python scripts/dataset_figure.py --data data/default --out docs/img/dataset_fig3.png

For each archetype asked for, it takes a base pair stored in the dataset (variant 0), draws
per-joint noise from the dataset's own noise table, projects it as the dataset's config says,
and resolves it with the dataset's resolver options: the same `augment` stages the builder
runs. Each row shows the three stages (A purple, B green) with the exact Inter of each. The
noise draw is the first of `--tries` seeds whose augmented pair intersects (so the row shows
the resolver at work); the chosen seed is printed and written in the row's label, so nothing is
hidden.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from gnochi_core.body.model import Body
from gnochi_core.body.registry import load_body_data
from gnochi_core.dataset.augment import (
    apply_noise,
    check_contact,
    load_noise_table,
    noise_axis_angle,
    screen_exact,
)
from gnochi_core.dataset.label_hold import contact_hold
from gnochi_core.dataset.plan import default_stages
from gnochi_core.dataset.presets import BuildConfig
from gnochi_core.io.dataset_folder import load_dataset
from gnochi_core.pose import Pose
from gnochi_core.render import GREEN, PURPLE
from gnochi_core.render.grid import render_grid
from gnochi_core.render.png import write_png

DEFAULT_ARCHETYPES = "hug,dance_hold,hand_on_shoulder,back_to_back"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, type=Path, help="a built dataset folder")
    ap.add_argument("--out", required=True, type=Path, help="PNG to write")
    ap.add_argument("--archetypes", default=DEFAULT_ARCHETYPES, help="comma-separated archetypes")
    ap.add_argument("--tries", type=int, default=20, help="noise seeds tried per row")
    ap.add_argument("--json", type=Path, help="also write the rows' numbers here")
    args = ap.parse_args(argv)

    ds = load_dataset(args.data)
    config = BuildConfig.from_dict(ds.manifest["config"])
    stages = default_stages(config)
    table = load_noise_table(config.noise_table) if config.noise_table else load_noise_table()
    body = Body(load_body_data(ds.manifest.get("body", "open")))
    variant = np.asarray(ds["variant"])
    groups = [ds.manifest["groups"][g] for g in ds.group_names]
    scenes, labels, rows = [], [], []
    for arch in [a.strip() for a in args.archetypes.split(",") if a.strip()]:
        idx = [
            i
            for i in np.flatnonzero(variant == 0)
            if groups[ds["group"][i]].get("archetype") == arch
        ]
        if not idx:
            print(f"no base pair of archetype {arch!r} in {args.data}; skipped", file=sys.stderr)
            continue
        base = ds.pair(int(idx[0]))
        hold = None  # the build's hold: no noise on the joints that carry the label's contacts
        if config.hold_contacts:
            hold = contact_hold(body, base.a, base.b, arch)[0][..., None]
        for seed in range(args.tries):
            rng = np.random.default_rng([seed, int(idx[0])])
            noise = noise_axis_angle(rng, table, (2,))
            if hold is not None:
                noise = np.where(hold, 0.0, noise)
            noisy = apply_noise(np.stack([base.a.axis_angle, base.b.axis_angle]), noise)
            if stages.project is not None:
                noisy = np.stack([stages.project(p) for p in noisy])
            a, b = Pose(noisy[0], base.a.transl), Pose(noisy[1], base.b.transl)
            scr = screen_exact(body, a, b)
            if scr["inter_cm3"] > 0 or seed == args.tries - 1:
                break
        a2, b2, info = stages.resolve(body, a, b) if scr["inter_cm3"] > 0 else (a, b, {"steps": 0})
        after = check_contact(body, a2, b2)
        row = {
            "archetype": arch,
            "base_index": int(idx[0]),
            "noise_seed": seed,
            "inter_base_cm3": float(ds["inter_cm3"][idx[0]]),
            "inter_augmented_cm3": float(scr["inter_cm3"]),
            "inter_resolved_cm3": float(after["inter_cm3"]),
            "min_distance_resolved_cm": 100 * float(after["min_distance_m"]),
            "resolver_steps": int(info.get("steps", 0)),
        }
        rows.append(row)
        print(json.dumps(row))
        for pa, pb, lab in (
            (base.a, base.b, f"{arch} BASE {row['inter_base_cm3']:.0f} CM3"),
            (a, b, f"NOISY S{seed} {row['inter_augmented_cm3']:.0f} CM3"),
            (a2, b2, f"RESOLVED {row['inter_resolved_cm3']:.1f} CM3"),
        ):
            scenes.append(
                [
                    {
                        "vertices": body.forward(p.axis_angle, p.transl).vertices,
                        "faces": body.faces,
                        "color": c,
                    }
                    for p, c in ((pa, PURPLE), (pb, GREEN))
                ]
            )
            labels.append(lab.upper().replace("_", " "))
    if not scenes:
        raise SystemExit("no rows: none of the archetypes is in the dataset")
    write_png(args.out, render_grid(scenes, ncols=3, cell=(300, 420), labels=labels, supersample=2))
    print(f"wrote {args.out}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except (
        FileNotFoundError,
        ValueError,
    ) as e:  # a wrong --data or archetype: say so, no traceback
        print(f"dataset_figure: error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
