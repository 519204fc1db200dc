"""Write the shipped example conditioning poses (gnochi_core/assets/poses/*.json).

Each pose is given as world directions of the arm segments (upper arm, forearm; the hand follows
the forearm) for a body facing +Z, plus optional extra joint rotations. Segment directions become
parent-local rotations by minimal turns along the chain, starting from the T-pose.
"""

from pathlib import Path

import numpy as np

from gnochi_core.body.model import Body
from gnochi_core.body.registry import load_body_data
from gnochi_core.body.rotations import matrix_to_axis_angle, rotation_between_vectors
from gnochi_core.body.skeleton import JOINT_INDEX, PARENTS
from gnochi_core.io.posefile import write_pose
from gnochi_core.pose import Pose

OUT = Path(__file__).resolve().parents[1] / "gnochi_core" / "assets" / "poses"

DOWN_L = ((0.15, -1.0, 0.05), (0.12, -1.0, 0.25))


def mirror(segs):
    return tuple((-x, y, z) for x, y, z in segs)


POSES = {
    "standing": {"left": DOWN_L, "right": mirror(DOWN_L)},
    "reach_forward": {"left": DOWN_L, "right": ((-0.12, 0.0, 1.0), (-0.1, 0.05, 1.0))},
    "hug_open": {
        "left": ((0.75, -0.15, 0.65), (-0.05, 0.0, 1.0)),
        "right": mirror(((0.75, -0.15, 0.65), (-0.05, 0.0, 1.0))),
    },
    "dance_frame": {
        "left": ((0.85, -0.35, 0.3), (0.15, 0.95, 0.25)),
        "right": ((-0.45, -0.35, 0.85), (0.6, 0.0, 0.8)),
        "extra": {"left_knee": (0.12, 0, 0), "right_knee": (0.05, 0, 0)},
    },
    "high_five": {"left": DOWN_L, "right": ((-0.55, 0.55, 0.6), (-0.15, 0.95, 0.3))},
    "handshake": {"left": DOWN_L, "right": ((-0.15, -0.8, 0.5), (0.1, -0.15, 1.0))},
    "hand_on_shoulder": {"left": DOWN_L, "right": ((-0.05, 0.15, 1.0), (0.35, 0.1, 0.95))},
    "arms_crossed_back": {
        "left": ((0.3, -0.9, -0.3), (-0.6, -0.2, -0.5)),
        "right": mirror(((0.3, -0.9, -0.3), (-0.6, -0.2, -0.5))),
    },
}


def arm_rotations(joints, side, segs):
    """Local rotations for shoulder, elbow, wrist so the segments point along `segs`."""
    chain = [f"{side}_shoulder", f"{side}_elbow", f"{side}_wrist", f"{side}_hand"]
    targets = [segs[0], segs[1], segs[1]]
    out = {}
    parent_world = np.eye(3)
    for (a, b), tgt in zip(zip(chain, chain[1:]), targets):
        ja, jb = JOINT_INDEX[a], JOINT_INDEX[b]
        rest = joints[jb] - joints[ja]
        d = parent_world @ rest
        t = np.asarray(tgt, float)
        world = (
            rotation_between_vectors(d / np.linalg.norm(d), t / np.linalg.norm(t)) @ parent_world
        )
        out[ja] = parent_world.T @ world
        parent_world = world
    return out


def main():
    body = Body(load_body_data("open"))
    joints = body.rest_joints()
    OUT.mkdir(parents=True, exist_ok=True)
    for name, spec in POSES.items():
        aa = np.zeros((24, 3))
        for side in ("left", "right"):
            for j, R in arm_rotations(joints, side, spec[side]).items():
                assert PARENTS[j] >= 0
                aa[j] = matrix_to_axis_angle(R)
        for jn, v in spec.get("extra", {}).items():
            aa[JOINT_INDEX[jn]] = v
        write_pose(OUT / f"{name}.json", Pose(axis_angle=aa, transl=np.zeros(3)))
        print("wrote", OUT / f"{name}.json")


if __name__ == "__main__":
    main()
