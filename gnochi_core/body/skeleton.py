"""SMPL's 24-joint skeleton: names, parents and the conventions every module shares.

Frame: metres, Y up, the body faces +Z, its left side is +X (SMPL's frame).
Rotations are parent-local; joint 0 (pelvis) holds the global orientation.
"""

from __future__ import annotations

import numpy as np

JOINT_NAMES: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
)
NUM_JOINTS = 24
#: The 21 body joints the pose prior sees (SMPL body_pose without the two hands).
BODY_JOINTS: tuple[int, ...] = tuple(range(1, 22))
PARENTS = np.array(
    [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21],
    dtype=np.int64,
)
JOINT_INDEX: dict[str, int] = {n: i for i, n in enumerate(JOINT_NAMES)}


def mirror_index() -> np.ndarray:
    """(24,) index of each joint's left/right twin (itself on the midline)."""
    out = np.arange(NUM_JOINTS)
    for i, n in enumerate(JOINT_NAMES):
        for a, b in (("left_", "right_"), ("right_", "left_")):
            if n.startswith(a):
                out[i] = JOINT_INDEX[b + n[len(a) :]]
    return out


def joint_index(name: str) -> int:
    """Index of a joint by SMPL name; a clear error for unknown names."""
    try:
        return JOINT_INDEX[name]
    except KeyError:
        raise ValueError(
            f"unknown joint name {name!r}; expected one of SMPL's 24 joints: {', '.join(JOINT_NAMES)}"
        ) from None
