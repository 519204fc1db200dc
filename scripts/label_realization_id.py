"""Label realization of variant e on data-set conditioning poses (docs/results.md): for pairs
of one split that realize their label (the shard's ``label_realized``), decode a reaction for
that label from the pair's A and measure the label (`synth.contacts.label_realization`, 2 cm),
with latents z = 0 and z ~ N(0, I), CapFix on and off. No refine.

    .venv/bin/python scripts/label_realization_id.py --weights runs/default --data data/default
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", help="weights folder with cvae_e.npz (default: shipped)")
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="test", choices=("train", "test"))
    ap.add_argument("--pairs", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()

    from gnochi_core.copilot.copilot import Copilot
    from gnochi_core.io.dataset_folder import load_dataset
    from gnochi_core.models.features import group_labels
    from gnochi_core.pose import Pose
    from gnochi_core.synth.contacts import label_realization

    ds = load_dataset(a.data, split=a.split)
    labels = group_labels(ds.manifest, ds.group_names)
    cp = Copilot.from_files(weights=a.weights)
    order = np.random.default_rng(a.seed).permutation(len(ds))
    idx = [i for i in order if ds["label_realized"][i] and labels[ds["group"][i]] != "any"]
    idx = idx[: a.pairs]
    faces = np.asarray(cp.body.faces)
    for name, scale, fix in (("z=0, CapFix", 0.0, True), ("z=0, no CapFix", 0.0, False),
                             ("z~N(0,I), CapFix", 1.0, True), ("z~N(0,I), no CapFix", 1.0, False)):  # fmt: skip
        worst = []
        for i in idx:
            label = labels[ds["group"][i]]
            pc = Pose(ds["a_axis_angle"][i], ds["a_transl"][i])
            z = scale * np.random.default_rng([a.seed, int(i)]).standard_normal(cp.latent)
            r = cp.decode(pc, z, fix=fix, interaction=label)
            vc = cp.body.forward(pc.axis_angle, pc.transl).vertices
            vr = cp.body.forward(r.pose.axis_angle, r.pose.transl).vertices
            worst.append(label_realization(vc, vr, faces, cp.regions, label)["worst_m"])
        w = np.array(worst)
        print(f"{name}: realized {np.mean(w <= 0.02):.1%} of {len(w)}, "
              f"median worst contact {100 * np.median(w):.1f} cm")  # fmt: skip


if __name__ == "__main__":
    main()
