"""The Touch and Interaction options: which region of C the reaction must touch, with which
of its own regions, which interaction label it is decoded for, and how each candidate did
(bpy-free: the panel's menus, the operator and the batch use it).

The touch refine is the Copilot's (`gnochi_core.copilot.contact_refine`): with ``touch=``
"C_REGION:R_REGION" the exact refine also brings R's region within 1 cm of C's, or reports
per target why not. The panel names C's region (`c_region_items`) and R's (`r_region_items`):
a region of R, or `NEAREST_PALM`, which picks per candidate the palm nearer C's region on the
decoded reaction, before any refine (`generate`).

The Interaction menu (`interaction_items`) lists the Copilot's `interactions`: "any" (the
copilot draws a label per candidate), then the labels of label-conditioned weights. With a
label and the refine, the refine also brings R into the label's declared contacts; a Touch
target, when set, replaces them (the label still conditions the decoder).
"""

from __future__ import annotations

import numpy as np

from gnochi_core.synth.contacts import region_faces, region_names, surface_distance

NONE = "NONE"
NEAREST_PALM = "NEAREST_PALM"
ANY = "any"
PALMS = ("right_palm", "left_palm")
#: R's regions the panel offers besides the nearest palm.
R_REGIONS = ("right_palm", "left_palm", "right_hand_back", "left_hand_back")


def nice_name(region: str) -> str:
    """'left_shoulder_top' -> 'Left shoulder top' (regions and interaction labels)."""
    return region.replace("_", " ").capitalize()


def interaction_items(cp) -> list[tuple[str, str, str]]:
    """The Interaction menu for Copilot `cp` (None: not loaded): "any" first, then its
    labels, each named like "Hand on shoulder" with its one-line description as the tooltip."""
    names = [ANY] if cp is None else cp.interactions()
    docs = {} if cp is None else cp.interaction_docs()
    items = []
    for name in names:
        doc = docs.get(name, "")
        if name == ANY:
            doc = (doc or "Let the copilot choose the interaction from the pose") + (
                " (each candidate draws its own label)" if len(names) > 1 else ""
            )
        else:
            doc = f"{doc} With the exact refine, R is also brought into these contacts ({name})"
        items.append((name, nice_name(name), doc.strip()))
    return items


def c_region_items() -> list[tuple[str, str, str]]:
    """The Touch menu: None, then every surface region of C (`regions.toml`)."""
    items = [(NONE, "None", "No contact target: the reactions as the model proposes them")]
    items += [
        (
            name,
            nice_name(name),
            f"R touches C's {nice_name(name).lower()}: the exact refine brings R's region "
            f"within 1 cm of it, or says why it cannot (region {name})",
        )
        for name in region_names()
    ]
    return items


def r_region_items() -> list[tuple[str, str, str]]:
    """The menu of R's touching region: the nearest palm, or one region."""
    items = [
        (
            NEAREST_PALM,
            "Nearest palm",
            "Per candidate, R's palm (right or left) nearer C's region before the refine",
        )
    ]
    items += [
        (name, nice_name(name), f"R's {nice_name(name).lower()} (region {name})")
        for name in R_REGIONS
    ]
    return items


# ------------------------------------------------------------------------ generating
def palm_distances(cp, pose_c, aa_r: np.ndarray, tr_r: np.ndarray, c_region: str) -> np.ndarray:
    """(n, len(PALMS)) distance (m) from each reaction's palm regions to C's region surface,
    measured as the touch refine measures a target (`touch.surface_distance`)."""
    body, regions = cp.body, cp.regions
    faces = np.asarray(body.faces)
    verts_c = np.asarray(body.forward(pose_c.axis_angle, pose_c.transl).vertices)
    tris = verts_c[faces[region_faces(faces, regions[c_region])]]
    out = np.empty((len(aa_r), len(PALMS)))
    for i, (aa, t) in enumerate(zip(aa_r, tr_r)):
        v = np.asarray(body.forward(aa, t).vertices)
        out[i] = [surface_distance(v[regions[p]], tris) for p in PALMS]
    return out


def generate(
    cp,
    pose_c,
    *,
    n,
    seed,
    fix,
    refine,
    c_region=None,
    r_region=NEAREST_PALM,
    interaction=ANY,
):
    """The candidates for one click: `Copilot.generate` for `interaction`, with the touch
    target C's `c_region` touched by R's `r_region` (None: no target; a target turns the
    refine on and replaces the label's contacts).

    With `NEAREST_PALM` each candidate is decoded once (no refine) to find its palm nearer
    C's region, then the candidates of each palm and label are refined together towards it;
    every candidate keeps its index, its latent and its label of ``generate(pose_c, n, seed,
    interaction=interaction)``."""
    if c_region is None or c_region == NONE:
        return cp.generate(pose_c, n=n, seed=seed, fix=fix, refine=refine, interaction=interaction)
    if r_region != NEAREST_PALM:
        return cp.generate(
            pose_c,
            n=n,
            seed=seed,
            fix=fix,
            refine=True,
            touch=f"{c_region}:{r_region}",
            interaction=interaction,
        )
    plain = cp.generate(pose_c, n=n, seed=seed, fix=fix, refine=False, interaction=interaction)
    aa = np.stack([r.pose.axis_angle for r in plain])
    tr = np.stack([r.pose.transl for r in plain])
    nearest = palm_distances(cp, pose_c, aa, tr, c_region).argmin(1)
    labels = np.array([r.interaction for r in plain])
    z = np.stack([r.z for r in plain])
    out = [None] * n
    for k, palm in enumerate(PALMS):
        for label in dict.fromkeys(labels[nearest == k]):
            idx = np.flatnonzero((nearest == k) & (labels == label))
            group = cp.decode_many(
                pose_c,
                z[idx],
                fix=fix,
                refine=True,
                touch=f"{c_region}:{palm}",
                interaction=str(label),
            )
            for i, r in zip(idx, group):
                _ = r.prior_energy  # read against the group's energies before the index changes
                r.index = int(i)
                out[i] = r
    return out


# ------------------------------------------------------------------------ reporting
def outcome(info: dict) -> dict | None:
    """A reaction's touch outcome from its refine info (a Touch target's, or an interaction
    label's contacts): {target, met, met_count, count, distance_m, reason} (every target met;
    how many of how many; the largest distance after the refine; the reasons of the unmet
    ones), or None when no target was asked."""
    targets = info.get("targets")
    if not targets:
        return None
    reasons = []
    for t in targets:
        if not t["met"] and t["reason"] and t["reason"] not in reasons:
            reasons.append(t["reason"])
    return {
        "target": ",".join(f"{t['c_region']}:{t['r_region']}" for t in targets),
        "met": all(bool(t["met"]) for t in targets),
        "met_count": sum(bool(t["met"]) for t in targets),
        "count": len(targets),
        "distance_m": max(float(t["distance_after_m"]) for t in targets),
        "reason": "; ".join(reasons) or ("" if all(t["met"] for t in targets) else "not met"),
    }


def describe(target: str) -> str:
    """'left_shoulder_top:right_palm' -> "right palm on C's left shoulder top"."""
    parts = []
    for one in target.split(","):
        c, _, r = one.partition(":")
        parts.append(f"{nice_name(r).lower()} on C's {nice_name(c).lower()}")
    return ", ".join(parts)


def outcome_text(met: bool, distance_m: float, reason: str) -> str:
    """One line for a candidate's touch: 'met (0.3 cm)' or 'not met (4.2 cm): why'."""
    if met:
        return f"met ({100 * distance_m:.1f} cm)"
    return f"not met ({100 * distance_m:.1f} cm): {reason or 'not met'}"
