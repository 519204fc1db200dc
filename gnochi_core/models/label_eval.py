"""Label realization per interaction (`gnochi eval --labels`): for a label-conditioned cVAE,
how often a reaction decoded for label L makes L's declared contacts (``archetypes.toml``)
within 2 cm, before any refine.

For each label, `poses` conditioning poses (evenly spaced over the OOD set) get `samples`
reactions each, the same latents for every label (seeded by `seed`), through CapFix when the
weights have one. `realize(verts_c, verts_r, label) -> {"realized", "worst_m", ...}` measures one
reaction (`synth.contacts.label_realization`, injected by the CLI: this layer does not import
the copilot).
"""

from __future__ import annotations

import numpy as np

from gnochi_core.body.model import Body
from gnochi_core.body.rotations import axis_angle_to_matrix
from gnochi_core.models.evaluate import conditioning_pose, reaction_pose
from gnochi_core.models.features import to_6d

__all__ = ["label_realization_rows", "label_table_markdown"]


def label_realization_rows(
    models, ood_aa: np.ndarray, body: Body, realize, poses: int = 24, samples: int = 2, seed=0
) -> dict:
    """{label: {rate, realized, n, worst_m_median}, ..., "mean": the mean rate over labels}."""
    labels = models.labels
    if not labels:
        raise ValueError("label realization needs label-conditioned weights (variant e)")
    k = min(int(poses), len(ood_aa))
    idx = np.unique(np.round(np.linspace(0, len(ood_aa) - 1, k)).astype(int))
    aa = np.asarray(ood_aa, np.float64)[idx]
    theta = to_6d(axis_angle_to_matrix(aa[:, 1:]))
    p0 = body.rest_joints()[0]
    z = np.random.default_rng([int(seed), 3]).standard_normal((len(idx), samples, models.latent))
    verts_c = []
    for i in range(len(idx)):
        aa_c, t_c = conditioning_pose(theta[i], p0)
        verts_c.append(body.forward(aa_c, t_c).vertices)
    out = {}
    for slot, label in enumerate(labels):
        lab = models.label_input(np.full(samples, slot))
        hits, worst = [], []
        for i in range(len(idx)):
            th, rot, tr = models.react(theta[i], z[i], fix=True, label=lab)
            aa_r, t_r = reaction_pose(th, rot, tr, p0)
            verts_r = body.forward(aa_r, t_r).vertices
            for j in range(samples):
                r = realize(verts_c[i], verts_r[j], label)
                hits.append(bool(r["realized"]))
                worst.append(float(r["worst_m"]))
        out[label] = {
            "rate": float(np.mean(hits)),
            "realized": int(np.sum(hits)),
            "n": len(hits),
            "worst_m_median": float(np.median(worst)),
        }
    out["mean"] = float(np.mean([out[x]["rate"] for x in labels]))
    return out


def label_table_markdown(rows: dict) -> str:
    """{variant: label rows} as a Markdown table, one line per label."""
    lines = []
    for variant, r in rows.items():
        lines += [
            f"Label realization, variant ({variant}): declared contacts within 2 cm, no refine",
            "",
            "| label | realized | rate | median worst contact (cm) |",
            "|---|---:|---:|---:|",
        ]
        for label, v in r.items():
            if label == "mean":
                continue
            lines.append(
                f"| {label} | {v['realized']}/{v['n']} | {100 * v['rate']:.1f}% "
                f"| {100 * v['worst_m_median']:.1f} |"
            )
        lines += [f"| **mean over labels** | | **{100 * r['mean']:.1f}%** | |", ""]
    return "\n".join(lines)
