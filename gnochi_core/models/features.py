"""Network features of a data set's pairs (numpy): C-relative coordinates in 6D.

For each pair (A, B) in world coordinates, `gnochi_core.body.relative.to_relative` with C = A,
R = B (and, with `both_roles`, also C = B, R = A) gives θ_C, θ_R (23 joints), r_R, t_R; the
rotations become flattened 6D (the first two matrix columns, C order).

Interaction labels: a pair's label is its group's archetype when the group is synthesized
(source "synth"), else "any" (BVH takes, Hi4D: no declared interaction). `label_vocabulary`
lists a data set's labels in ``archetypes.toml`` order; `PairFeatures.label` holds each pair's
slot in a vocabulary (its length for "any").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gnochi_core.body.kinematics import forward_kinematics
from gnochi_core.body.relative import to_relative
from gnochi_core.body.rotations import axis_angle_to_matrix
from gnochi_core.collision.capsules import capsule_distance_matrix, pose_capsules
from gnochi_core.models.config import ANY_LABEL

__all__ = [
    "PairFeatures",
    "pair_features",
    "to_6d",
    "capsule_distances_world",
    "group_labels",
    "label_vocabulary",
]

_FIELDS = ("theta_c", "theta_r", "r_r", "t_r", "variant", "group", "source_index", "label")


def to_6d(mat: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 6) flattened C-order first two columns."""
    return np.ascontiguousarray(mat[..., :, :2]).reshape(mat.shape[:-2] + (6,))


@dataclass(frozen=True)
class PairFeatures:
    """theta_c, theta_r (N, 23, 6); r_r (N, 6); t_r (N, 3) float32; variant, group,
    source_index, label (N,) ints (label: the slot in the vocabulary given to
    `pair_features`, all "any" (0) without one)."""

    theta_c: np.ndarray
    theta_r: np.ndarray
    r_r: np.ndarray
    t_r: np.ndarray
    variant: np.ndarray
    group: np.ndarray
    source_index: np.ndarray
    label: np.ndarray

    def __len__(self) -> int:
        return int(self.t_r.shape[0])

    def take(self, idx) -> "PairFeatures":
        return PairFeatures(*(getattr(self, f)[idx] for f in _FIELDS))


def group_labels(manifest: dict, group_names) -> list[str]:
    """The interaction label of each group: its archetype if synthesized, else "any"."""
    out = []
    for g in group_names:
        info = manifest["groups"][g]
        out.append(info.get("archetype") if info.get("source") == "synth" else ANY_LABEL)
    return out


def label_vocabulary(ds) -> tuple[str, ...]:
    """The labels of a data set's pairs (not "any"), in ``archetypes.toml`` order (labels
    the file does not list follow, sorted)."""
    from gnochi_core.synth.spec import load_archetypes

    present = set(group_labels(ds.manifest, ds.group_names)[g] for g in np.unique(ds["group"]))
    present.discard(ANY_LABEL)
    order = [a for a in load_archetypes() if a in present]
    return tuple(order + sorted(present - set(order)))


def pair_features(
    ds,
    rest_pelvis,
    both_roles: bool = False,
    variant0_only: bool = False,
    labels: tuple[str, ...] = (),
) -> PairFeatures:
    """Features of every pair of a `io.dataset_folder.Dataset` (optionally base pairs only);
    `labels`: the vocabulary `PairFeatures.label` indexes (labels outside it read "any").
    A pair's label is its group's, or "any" where the pair does not make that label's
    declared contacts (the shard's ``label_realized``)."""
    a_aa, a_t = ds["a_axis_angle"], ds["a_transl"]
    b_aa, b_t = ds["b_axis_angle"], ds["b_transl"]
    variant, group = ds["variant"], ds["group"]
    realized = np.asarray(ds["label_realized"], bool)
    slot = {name: i for i, name in enumerate(labels)}
    per_group = np.array(
        [slot.get(n, len(labels)) for n in group_labels(ds.manifest, ds.group_names)],
        dtype=np.int64,
    )
    idx = np.arange(len(ds))
    if variant0_only:
        keep = variant == 0
        a_aa, a_t, b_aa, b_t, variant, group, idx, realized = (
            x[keep] for x in (a_aa, a_t, b_aa, b_t, variant, group, idx, realized)
        )
    roles = [(a_aa, a_t, b_aa, b_t)]
    if both_roles:
        roles.append((b_aa, b_t, a_aa, a_t))
    parts = []
    for ca, ct, ra, rt in roles:
        rel = to_relative(ca, ct, ra, rt, rest_pelvis)
        parts.append(
            (
                to_6d(axis_angle_to_matrix(rel.theta_c)),
                to_6d(axis_angle_to_matrix(rel.theta_r)),
                to_6d(rel.r_r),
                rel.t_r,
            )
        )
    cat = [np.concatenate([p[i] for p in parts]).astype(np.float32) for i in range(4)]
    k = len(roles)
    label = per_group[group] if len(per_group) else np.zeros(len(group), np.int64)
    label = np.where(realized, label, len(labels))
    return PairFeatures(
        cat[0],
        cat[1],
        cat[2],
        cat[3],
        np.tile(variant, k),
        np.tile(group, k),
        np.tile(idx, k),
        np.tile(label, k),
    )


def capsule_distances_world(
    aa_a, t_a, aa_b, t_b, rest_joints, parents, capsules, chunk: int = 4096
) -> np.ndarray:
    """(N, 24, 24) capsule distance matrices of N world pairs (rows: A's capsules)."""
    out = []
    for s in range(0, len(aa_a), chunk):
        segs = []
        for aa, t in (
            (aa_a[s : s + chunk], t_a[s : s + chunk]),
            (aa_b[s : s + chunk], t_b[s : s + chunk]),
        ):
            G, _ = forward_kinematics(
                axis_angle_to_matrix(np.asarray(aa, np.float64)), rest_joints, parents
            )
            G = G.copy()
            G[..., :3, 3] += np.asarray(t, np.float64)[:, None, :]
            segs.append(pose_capsules(capsules, G)[0])
        rad = capsules[:, 6]
        out.append(capsule_distance_matrix(segs[0], rad, segs[1], rad))
    return np.concatenate(out) if out else np.zeros((0, 24, 24))
