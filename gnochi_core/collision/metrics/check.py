"""The exact pair check (docs/contracts.md, "Metrics"): Inter, IoU, min distance, contact,
self-intersection.

``check_pair(body, pose_a, pose_b)`` returns, in the `check` contract's keys:

- ``inter_cm3``: V(A ∩ B) in cm³ on the 5 mm lattice (exact winding numbers, `volume`).
- ``iou``: V(A∩B) / (V(A) + V(B) − V(A∩B)), with V(A), V(B) exact mesh volumes.
- ``min_distance_m``: smallest surface-to-surface distance; negative when the bodies
  intersect (minus the deepest vertex penetration). When Inter > 0 but no vertex is inside
  the other body (a graze thinner than a voxel), it is reported as 0.0, never positive.
- ``contact``: min distance <= 1 cm or Inter > 0.
- ``self_inter_cm3``: both bodies' self-intersection volume between non-adjacent parts,
  summed (`self_inter_a_cm3`, `self_inter_b_cm3` give each; see
  `volume.self_intersection_volume` for the definition and `SELF_GROUPS` for the parts).

Extra keys: ``volume_a_cm3``, ``volume_b_cm3``, ``capsule_min_d_m`` (the smallest entry of the
capsule distance matrix D), ``capsule_overlaps`` (how many of D's 576 entries are < 0),
``voxel_m``.

Everything is measured on the body's main skin (its largest connected component): the open
body's eyes and teeth are separate closed shells inside the head and would count twice.
`PairChecker(body)` does the per-body set-up once for many pairs.
"""

from __future__ import annotations

import weakref

import numpy as np

from gnochi_core.body.skeleton import JOINT_INDEX, NUM_JOINTS
from gnochi_core.collision.metrics.distance import min_surface_distance
from gnochi_core.collision.metrics.lattice import VOXEL, column_crossings
from gnochi_core.collision.metrics.volume import (
    intersection_volume_crossings,
    iou,
    mesh_volume,
    self_intersection_volume,
)

__all__ = [
    "CONTACT_M",
    "SELF_GROUPS",
    "SELF_ADJACENT",
    "PairChecker",
    "check_pair",
    "pair_checker",
    "in_contact",
    "group_adjacency",
    "joint_groups",
    "CHECK_KEYS",
]

#: docs/contracts.md, "Metrics": a pair is in contact when its min distance is <= 1 cm or
#: Inter > 0.
CONTACT_M = 0.01


def in_contact(min_distance_m: float, inter) -> bool:
    """The contact rule: the bodies are within CONTACT_M of each other, or they overlap."""
    return bool(min_distance_m <= CONTACT_M or inter > 0)


#: The `check` verb's contract keys (docs/contracts.md, "CLI verbs").
CHECK_KEYS = ("inter_cm3", "iou", "min_distance_m", "contact", "self_inter_cm3")

#: Body regions for self-intersection: the torso with head, collars and neck, then three
#: segments per limb. Overlap inside one region, or between two adjacent regions, is the
#: folding of natural bending (armpit, elbow, hip, knee); other overlaps are reported.
SELF_GROUPS: dict[str, tuple[str, ...]] = {
    "torso": (
        "pelvis",
        "spine1",
        "spine2",
        "spine3",
        "neck",
        "head",
        "left_collar",
        "right_collar",
    ),
    "left_upper_arm": ("left_shoulder",),
    "left_forearm": ("left_elbow",),
    "left_hand": ("left_wrist", "left_hand"),
    "right_upper_arm": ("right_shoulder",),
    "right_forearm": ("right_elbow",),
    "right_hand": ("right_wrist", "right_hand"),
    "left_thigh": ("left_hip",),
    "left_shin": ("left_knee",),
    "left_foot": ("left_ankle", "left_foot"),
    "right_thigh": ("right_hip",),
    "right_shin": ("right_knee",),
    "right_foot": ("right_ankle", "right_foot"),
}
#: Adjacent region pairs (a chain per limb, hanging off the torso).
SELF_ADJACENT: tuple[tuple[str, str], ...] = tuple(
    pair
    for side in ("left", "right")
    for pair in (
        ("torso", f"{side}_upper_arm"),
        (f"{side}_upper_arm", f"{side}_forearm"),
        (f"{side}_forearm", f"{side}_hand"),
        ("torso", f"{side}_thigh"),
        (f"{side}_thigh", f"{side}_shin"),
        (f"{side}_shin", f"{side}_foot"),
    )
)


def joint_groups() -> np.ndarray:
    """(24,) region index (into SELF_GROUPS' order) of each joint."""
    out = np.full(NUM_JOINTS, -1, dtype=np.int64)
    for g, joints in enumerate(SELF_GROUPS.values()):
        for name in joints:
            out[JOINT_INDEX[name]] = g
    if (out < 0).any():  # pragma: no cover - a table edit that forgot a joint
        raise ValueError("SELF_GROUPS must cover all 24 joints")
    return out


def group_adjacency() -> np.ndarray:
    """(G, G) bool: True on the diagonal and for the SELF_ADJACENT pairs."""
    names = list(SELF_GROUPS)
    adj = np.eye(len(names), dtype=bool)
    for a, b in SELF_ADJACENT:
        i, j = names.index(a), names.index(b)
        adj[i, j] = adj[j, i] = True
    return adj


def _pose_arrays(pose) -> tuple[np.ndarray, np.ndarray]:
    for name in ("axis_angle", "transl"):
        if not hasattr(pose, name):
            raise ValueError(
                f"a pose needs axis_angle (24, 3) and transl (3,); got {type(pose).__name__}"
            )
    return np.asarray(pose.axis_angle, dtype=np.float64), np.asarray(pose.transl, dtype=np.float64)


class PairChecker:
    """PairChecker(body, voxel=0.005): the exact check of many pairs on one body.

    body: a `Body` (or a `BodyData`, wrapped in one). The per-body set-up (main skin, face
    regions, capsules) is done here once; calling the checker on (pose_a, pose_b) returns the
    check dict. Poses are `Pose` objects (or anything with axis_angle and transl)."""

    def __init__(self, body, voxel: float = VOXEL):
        from gnochi_core.body.data import BodyData
        from gnochi_core.body.model import Body
        from gnochi_core.collision.capsules import fit_capsules
        from gnochi_core.collision.sdf.exact import mesh_components

        if isinstance(body, BodyData):
            body = Body(body)
        if not isinstance(body, Body):
            raise ValueError(f"check_pair needs a Body or BodyData, got {type(body).__name__}")
        self.body = body
        self.voxel = float(voxel)
        faces = np.asarray(body.faces, dtype=np.int64)
        main = mesh_components(faces)[0]
        self.faces = np.ascontiguousarray(faces[main])
        w = np.asarray(body.data.weights)
        face_joint = w[self.faces].sum(1).argmax(1)
        self.face_group = joint_groups()[face_joint]
        self.adjacency = group_adjacency()
        caps = body.data.capsules
        self.capsules = np.asarray(fit_capsules(body.data) if caps is None else caps)

    def pose(self, pose_a, pose_b):
        """Both bodies posed in one batched call: vertices (2, V, 3), G (2, 24, 4, 4)."""
        aa_a, t_a = _pose_arrays(pose_a)
        aa_b, t_b = _pose_arrays(pose_b)
        out = self.body.forward(np.stack([aa_a, aa_b]), np.stack([t_a, t_b]))
        return np.asarray(out.vertices, np.float64), np.asarray(out.transforms, np.float64)

    def self_intersection_m3(self, vertices: np.ndarray, crossings=None) -> float:
        """Self-intersection volume (m³) of one posed body between non-adjacent regions."""
        return self_intersection_volume(
            vertices, self.faces, self.face_group, self.adjacency, self.voxel, crossings
        )

    def __call__(self, pose_a, pose_b) -> dict:
        from gnochi_core.collision.capsules import capsule_distance_matrix, pose_capsules

        V, G = self.pose(pose_a, pose_b)
        va, vb = V[0], V[1]
        f = self.faces
        # each body's crossings with the lattice columns, once: Inter and self-intersection
        ca, cb = column_crossings(va, f, self.voxel), column_crossings(vb, f, self.voxel)
        inter = intersection_volume_crossings(ca, cb)
        vol_a, vol_b = mesh_volume(va, f), mesh_volume(vb, f)
        dmin = min_surface_distance(va, f, vb, f)
        if inter > 0:
            dmin = min(dmin, 0.0)
        self_a, self_b = self.self_intersection_m3(va, ca), self.self_intersection_m3(vb, cb)
        seg, rad = pose_capsules(self.capsules, G)
        D = capsule_distance_matrix(seg[0], rad, seg[1], rad)
        return {
            "inter_cm3": inter * 1e6,
            "iou": iou(inter, vol_a, vol_b),
            "min_distance_m": float(dmin),
            "contact": in_contact(dmin, inter),
            "self_inter_cm3": (self_a + self_b) * 1e6,
            "self_inter_a_cm3": self_a * 1e6,
            "self_inter_b_cm3": self_b * 1e6,
            "volume_a_cm3": vol_a * 1e6,
            "volume_b_cm3": vol_b * 1e6,
            "capsule_min_d_m": float(D.min()),
            "capsule_overlaps": int((D < 0).sum()),
            "voxel_m": self.voxel,
        }


_CHECKERS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def check_pair(body, pose_a, pose_b, voxel: float = VOXEL) -> dict:
    """The exact check of one pair (see the module docstring for the keys).

    body: a `Body` or `BodyData`; pose_a, pose_b: `Pose` (world coordinates). The per-body
    set-up is cached for a `Body` (weakly, per voxel size); a `BodyData` is set up each call,
    so for many pairs pass a `Body` or build one `PairChecker`."""
    from gnochi_core.body.model import Body

    if not isinstance(body, Body):
        return PairChecker(body, voxel)(pose_a, pose_b)
    per_body = _CHECKERS.setdefault(body, {})
    checker = per_body.get(float(voxel))
    if checker is None:
        checker = per_body[float(voxel)] = PairChecker(body, voxel)
    return checker(pose_a, pose_b)


def pair_checker(body, voxel: float = VOXEL):
    """A callable (pose_a, pose_b) -> check dict with the per-body set-up done once."""
    checker = PairChecker(body, voxel)
    return lambda a, b: dict(checker(a, b))
