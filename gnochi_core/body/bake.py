"""Bake the open SMPL-compatible body from the `anny` package (the `[bake]` extra).

Anny (NAVER Corp., Apache-2.0 code; CC0 MakeHuman/MPFB2 assets) is a phenotype-driven body with
104 bones, Z up, facing -Y, resting in an A-pose. The bake turns it into SMPL's data layout:

1. Evaluate Anny's rest mesh and bone heads for the mean phenotype and a few phenotype offsets.
2. Change frame to SMPL's: (x, y, z)_smpl = (x, z, -y)_anny (Y up, facing +Z, left = +X).
3. Fold the 104 bones into SMPL's 24 joints (`BONE_TO_JOINT`): twist and finger bones merge
   into their SMPL joint, spine05..spine01 spread over pelvis/spine1-3. Skinning weights add up.
4. Fit a sparse non-negative joint regressor over vertices (NNLS across all the shapes), so
   joint locations follow shape changes the way SMPL's J_regressor does.
5. Re-pose the A-pose into a T-pose with the merged rig: shoulders, elbows and wrists are turned
   so that each arm segment points straight out along +-X, then the body is put on the floor
   (min y = 0) with the pelvis over the origin.
6. Shape directions (betas) are central differences of the T-posed phenotype offsets.

The numpy-only runtime never imports this module; `scripts/bake_open_body.py` runs it.
"""

from __future__ import annotations

import logging

import numpy as np

from gnochi_core.body.data import BodyData
from gnochi_core.body.kinematics import forward_kinematics, lbs, regress_joints, skinning_transforms
from gnochi_core.body.rotations import rotation_between_vectors
from gnochi_core.body.skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS

log = logging.getLogger(__name__)

# Anny bone -> SMPL joint. Bones not named here fall through `_bone_joint` rules below.
BONE_TO_JOINT: dict[str, str] = {
    "root": "pelvis",
    "pelvis.L": "pelvis",
    "pelvis.R": "pelvis",
    "spine05": "pelvis",
    "spine04": "spine1",
    "spine03": "spine1",
    "spine02": "spine2",
    "spine01": "spine3",
    "neck01": "neck",
    "neck02": "neck",
    "neck03": "neck",
    "head": "head",
    "eye.L": "head",
    "eye.R": "head",
}
_SIDE_RULES: tuple[tuple[str, str], ...] = (
    ("upperleg", "hip"),
    ("lowerleg", "knee"),
    ("foot", "ankle"),
    ("toe", "foot"),
    ("clavicle", "collar"),
    ("shoulder01", "collar"),
    ("upperarm", "shoulder"),
    ("lowerarm", "elbow"),
    ("wrist", "wrist"),
    ("metacarpal", "wrist"),
    ("finger1-", "wrist"),
    ("finger", "hand"),
)

# SMPL joint -> the Anny bone heads whose mean places it.
JOINT_FROM_HEADS: dict[str, tuple[str, ...]] = {
    "pelvis": ("root",),
    "spine1": ("spine04",),
    "spine2": ("spine02",),
    "spine3": ("spine01",),
    "neck": ("neck01",),
    "head": ("head",),
}
_SIDE_HEADS: dict[str, tuple[str, ...]] = {
    "hip": ("upperleg01",),
    "knee": ("lowerleg01",),
    "ankle": ("foot",),
    "foot": ("toe1-1", "toe2-1", "toe3-1", "toe4-1", "toe5-1"),
    "collar": ("clavicle",),
    "shoulder": ("upperarm01",),
    "elbow": ("lowerarm01",),
    "wrist": ("wrist",),
    "hand": ("finger2-1", "finger3-1", "finger4-1", "finger5-1"),
}

#: Phenotypes turned into linear shape directions; beta = +1 means phenotype 0.5 + PHENO_STEP.
BETA_PHENOTYPES: tuple[str, ...] = ("height", "weight", "muscle", "gender", "proportions")
PHENO_STEP = 0.2
# Arm chain turned to the T-pose, each segment (joint -> child) aligned with +-X.
_TPOSE_CHAIN = (("shoulder", "elbow"), ("elbow", "wrist"), ("wrist", "hand"))

ANNY_TO_SMPL = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])


def _bone_joint(label: str) -> str:
    if label in BONE_TO_JOINT:
        return BONE_TO_JOINT[label]
    stem, _, side = label.partition(".")
    prefix = {"L": "left_", "R": "right_"}.get(side)
    if prefix is None:
        raise ValueError(f"no SMPL joint for Anny bone {label!r}; extend BONE_TO_JOINT")
    for key, joint in _SIDE_RULES:
        if stem.startswith(key):
            return prefix + joint
    raise ValueError(f"no SMPL joint for Anny bone {label!r}; extend _SIDE_RULES")


def _joint_heads(labels: list[str]) -> list[list[int]]:
    out = []
    for name in JOINT_NAMES:
        if name in JOINT_FROM_HEADS:
            bones = JOINT_FROM_HEADS[name]
        else:
            side, _, part = name.partition("_")
            bones = tuple(f"{b}.{side[0].upper()}" for b in _SIDE_HEADS[part])
        out.append([labels.index(b) for b in bones])
    return out


def merge_weights(bone_idx: np.ndarray, bone_w: np.ndarray, labels: list[str]) -> np.ndarray:
    """(V, k) sparse Anny weights -> (V, 24) SMPL weights, rows normalised."""
    to_joint = np.array([JOINT_INDEX[_bone_joint(b)] for b in labels])
    W = np.zeros((bone_idx.shape[0], NUM_JOINTS))
    np.add.at(W, (np.arange(bone_idx.shape[0])[:, None], to_joint[bone_idx]), bone_w)
    return W / W.sum(1, keepdims=True)


def fit_joint_regressor(
    verts: np.ndarray, joints: np.ndarray, n_candidates: int = 1500, sum_weight: float = 10.0
) -> np.ndarray:
    """Sparse convex regressor (24, V) with R @ verts[s] ~= joints[s] for every shape s.

    verts: (S, V, 3), joints: (S, 24, 3). For each joint, NNLS over the nearest vertices with a
    heavy row enforcing sum(w) = 1, so the result is a convex combination.
    """
    from scipy.optimize import nnls

    S, V, _ = verts.shape
    R = np.zeros((NUM_JOINTS, V))
    for j in range(NUM_JOINTS):
        d = np.linalg.norm(verts[0] - joints[0, j], axis=1)
        cand = np.argsort(d)[:n_candidates]
        A = verts[:, cand, :].transpose(0, 2, 1).reshape(S * 3, len(cand))
        b = joints[:, j, :].reshape(S * 3)
        A = np.vstack([A, sum_weight * np.ones((1, len(cand)))])
        b = np.concatenate([b, [sum_weight]])
        w, _ = nnls(A, b, maxiter=50 * len(cand))
        w[w < 1e-6] = 0.0
        R[j, cand] = w / w.sum()
    return R


def tpose_rotations(joints: np.ndarray) -> np.ndarray:
    """Local rotations (24, 3, 3) turning the rest arms into a T-pose (arms along +-X)."""
    rot = np.tile(np.eye(3), (NUM_JOINTS, 1, 1))
    world = np.tile(np.eye(3), (NUM_JOINTS, 1, 1))
    for side, sign in (("left_", 1.0), ("right_", -1.0)):
        for a, b in _TPOSE_CHAIN:
            ja, jb = JOINT_INDEX[side + a], JOINT_INDEX[side + b]
            parent_world = world[PARENTS[ja]]
            d = parent_world @ (joints[jb] - joints[ja])
            turn = rotation_between_vectors(d / np.linalg.norm(d), np.array([sign, 0.0, 0.0]))
            world[ja] = turn @ parent_world
            rot[ja] = parent_world.T @ world[ja]  # the next joint's parent is ja
    return rot


def repose(
    verts: np.ndarray, weights: np.ndarray, joints: np.ndarray, rot: np.ndarray
) -> np.ndarray:
    """LBS of (V, 3) rest vertices by local rotations (24, 3, 3) around `joints`."""
    G, _ = forward_kinematics(rot, joints, PARENTS)
    return lbs(verts, weights, skinning_transforms(G, joints))


def _to_floor(v: np.ndarray, regressor: np.ndarray) -> np.ndarray:
    pelvis = regressor[0] @ v
    return v - np.array([pelvis[0], v[:, 1].min(), pelvis[2]])


def bake_open_body(anny_model=None) -> BodyData:
    """Run the whole bake; returns the BodyData that ships as assets/open_body.npz."""
    import anny
    import torch

    m = anny_model if anny_model is not None else anny.Anny()
    labels = list(m.bone_labels)
    heads_of = _joint_heads(labels)

    phenos = [{}]
    for p in BETA_PHENOTYPES:
        phenos += [{p: 0.5 + PHENO_STEP}, {p: 0.5 - PHENO_STEP}]
    rng = np.random.default_rng(0)
    fit_phenos = phenos + [
        {
            p: float(x)
            for p, x in zip(
                BETA_PHENOTYPES, rng.uniform(0.3, 0.7, len(BETA_PHENOTYPES)), strict=True
            )
        }
        for _ in range(6)
    ]
    verts, joints = [], []
    with torch.no_grad():
        for ph in fit_phenos:
            out = m(phenotype_kwargs=ph)
            v = out["rest_vertices"][0].double().numpy() @ ANNY_TO_SMPL.T
            h = out["rest_bone_heads"][0].double().numpy() @ ANNY_TO_SMPL.T
            verts.append(v)
            joints.append(np.stack([h[ix].mean(0) for ix in heads_of]))
    verts, joints = np.stack(verts), np.stack(joints)
    faces = np.asarray(m.get_triangular_faces().numpy(), dtype=np.int64)

    weights = merge_weights(
        m.vertex_bone_indices.numpy(), m.vertex_bone_weights.double().numpy(), labels
    )
    regressor = fit_joint_regressor(verts, joints)
    fit_err = np.abs(np.einsum("jv,svc->sjc", regressor, verts) - joints).max()
    log.info("joint regressor max error over %d shapes: %.2e m", len(verts), fit_err)

    j_a = regress_joints(regressor, verts[0])
    rot = tpose_rotations(j_a)

    def tposed(v):
        return _to_floor(repose(v, weights, regress_joints(regressor, v), rot), regressor)

    v_template = tposed(verts[0])
    dirs = [
        (tposed(verts[1 + 2 * k]) - tposed(verts[2 + 2 * k])) / 2.0
        for k in range(len(BETA_PHENOTYPES))
    ]
    shapedirs = np.stack(dirs, axis=-1)

    from gnochi_core.body.rotations import matrix_to_axis_angle

    meta = {
        "source": f"anny {getattr(anny, '__version__', '?')} (rig 'anny', topology 'anny', phenotypes 0.5)",
        "attribution": (
            "Baked from Anny by NAVER Corp. (Apache-2.0 code, https://github.com/naver/anny) "
            "with MakeHuman / MPFB2 assets (CC0). See assets_readme.md."
        ),
        "beta_step": f"beta=+1 is phenotype 0.5+{PHENO_STEP}",
        "joint_regressor_fit_error_m": float(fit_err),
        "tpose_axis_angle": np.round(matrix_to_axis_angle(rot), 6).tolist(),
    }
    return BodyData(
        v_template=v_template,
        faces=faces,
        weights=weights,
        J_regressor=regressor,
        shapedirs=shapedirs,
        kind="open",
        beta_names=BETA_PHENOTYPES,
        meta=meta,
    )
