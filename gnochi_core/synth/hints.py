"""Base pose hints for the interaction synthesizer: from segment directions to SMPL rotations.

A hint describes one person in their own frame (metres, Y up, facing +Z, left = +X) the way an
animator blocks a pose: where each limb segment points, which way a palm faces, how much the
spine bends. `hint_pose(hint, rest_joints)` turns it into parent-local axis-angle (24, 3).

Hint keys (all optional; see gnochi_core/synth/archetypes.toml for examples):

- ``root``: [x, y, z] axis-angle of the pelvis (a lean; the facing yaw comes from placement).
  Limb directions below are in the person's frame whatever the lean; limbs without a hint
  keep their rest pose relative to their parent (so they lean with the root)
- ``spine``: [x, y, z] axis-angle split evenly over spine1, spine2, spine3 (x > 0 bends forward)
- ``joints``: {joint name: [x, y, z]} local axis-angle for any other joint (neck, head, collar)
- ``left_arm`` / ``right_arm``: {upper, fore: directions; hand: direction (default: fore);
  palm: direction the palm faces; curl: finger curl in degrees}
- ``left_leg`` / ``right_leg``: {thigh, shin: directions; foot: "flat" (default) or a toe
  direction}

Elbows and knees are built as hinges (the shoulder or hip carries the twist that puts the bend
in the right plane), forearm twist goes on the elbow and the rest of the hand turn on the
wrist, so the result respects the joint-limit table when the directions are reasonable.
"""

from __future__ import annotations

import numpy as np

from gnochi_core.body.rotations import (
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    rotation_between_vectors,
)
from gnochi_core.body.skeleton import JOINT_INDEX, PARENTS, joint_index

__all__ = ["hint_pose", "HINT_KEYS", "ARM_KEYS", "LEG_KEYS", "perturb_hint", "mirror_hint"]

HINT_KEYS = {"root", "spine", "joints", "left_arm", "right_arm", "left_leg", "right_leg"}
ARM_KEYS = {"upper", "fore", "hand", "palm", "curl"}
LEG_KEYS = {"thigh", "shin", "foot"}
_FORWARD = np.array([0.0, 0.0, 1.0])
_BACKWARD = -_FORWARD
_PALM_REST = np.array([0.0, -1.0, 0.0])  # T-pose palms face down


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    if not n > 1e-9:
        raise ValueError(f"hint direction {v.tolist()} has zero length")
    return v / n


def _perp(v: np.ndarray, axis: np.ndarray) -> np.ndarray | None:
    """v made perpendicular to the unit `axis` and normalized; None when (nearly) parallel."""
    p = v - (v @ axis) * axis
    n = np.linalg.norm(p)
    return p / n if n > 1e-6 else None


def _frame(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Orthonormal columns [a, b, a x b] from unit a and unit b perpendicular to a."""
    return np.stack([a, b, np.cross(a, b)], axis=1)


def _rot_about(axis: np.ndarray, angle: float) -> np.ndarray:
    return axis_angle_to_matrix(_unit(axis) * angle)


def _signed_angle(u: np.ndarray, v: np.ndarray, axis: np.ndarray) -> float:
    """Angle turning u to v about `axis` (u, v projected on the plane normal to axis)."""
    return float(np.arctan2(np.cross(u, v) @ axis, u @ v))


def _global_rotations(local: np.ndarray, upto: int) -> np.ndarray:
    """World rotation (3, 3) of joint `upto` from local rotation matrices (24, 3, 3)."""
    chain = []
    j = upto
    while j >= 0:
        chain.append(j)
        j = int(PARENTS[j])
    R = np.eye(3)
    for j in reversed(chain):
        R = R @ local[j]
    return R


def _two_bone(local, rest, names, seg1, seg2, bend_rest):
    """Hinge IK for joint chain (root, mid, end): seg1, seg2 world directions (unit).

    The root's world rotation maps [rest bone, rest bend direction] to [seg1, bend] with bend
    the part of seg2 perpendicular to seg1; the mid joint then turns about its hinge axis.
    Writes local[root], local[mid]; returns (root world R, mid world R)."""
    j0, j1, j2 = (JOINT_INDEX[n] for n in names)
    P = _global_rotations(local, int(PARENTS[j0]))
    r1 = _unit(rest[j1] - rest[j0])
    r2 = _unit(rest[j2] - rest[j1])
    b0 = _perp(bend_rest, r1)
    bend = _perp(seg2, seg1)
    if bend is None:  # straight limb: keep the rest bend direction, turned minimally
        bend = _perp(rotation_between_vectors(r1, seg1) @ b0, seg1)
    G0 = _frame(seg1, bend) @ _frame(r1, b0).T
    local[j0] = P.T @ G0
    hinge = np.cross(r1, b0)  # local hinge axis (rest frame of the root joint)
    phi = _signed_angle(G0 @ r2, seg2, G0 @ hinge)
    G1 = G0 @ _rot_about(hinge, phi)
    # the rest limb is not quite straight, so the hinge leaves a small off-plane error: fix it
    G1 = rotation_between_vectors(G1 @ r2, seg2) @ G1
    local[j1] = G0.T @ G1
    return G0, G1


def _arm(local, rest, side: str, spec: dict):
    upper = _unit(spec["upper"])
    fore = _unit(spec.get("fore", spec["upper"]))
    names = (f"{side}_shoulder", f"{side}_elbow", f"{side}_wrist")
    _, G_el = _two_bone(local, rest, names, upper, fore, _FORWARD)
    jw, jh, je = JOINT_INDEX[f"{side}_wrist"], JOINT_INDEX[f"{side}_hand"], JOINT_INDEX[names[1]]
    r_h = _unit(rest[jh] - rest[jw])
    p0 = _perp(_PALM_REST, r_h)
    hand = _unit(spec.get("hand", fore))
    cur_hand = G_el @ r_h
    if "palm" in spec:
        palm = _perp(_unit(spec["palm"]), hand)
        if palm is None:
            raise ValueError(f"{side}_arm: palm direction is parallel to the hand direction")
    else:
        palm = _perp(rotation_between_vectors(cur_hand, hand) @ (G_el @ p0), hand)
    target = _frame(hand, palm) @ _frame(r_h, p0).T  # world rotation of the hand segment
    wrist_local = G_el.T @ target
    # move the twist about the forearm axis from the wrist to the elbow (pronation)
    r_f = _unit(rest[jw] - rest[je])
    twist = _twist_angle(wrist_local, r_f)
    local[je] = local[je] @ _rot_about(r_f, twist)
    local[jw] = _rot_about(r_f, -twist) @ wrist_local
    curl = np.radians(float(spec.get("curl", 0.0)))
    if curl:
        # fingers curl toward the palm: about the hand's local axis palm x bone
        local[jh] = _rot_about(np.cross(r_h, p0), curl)


def _twist_angle(R: np.ndarray, axis: np.ndarray) -> float:
    """Twist of rotation R about unit `axis` (swing-twist decomposition)."""
    from gnochi_core.body.rotations import matrix_to_quat

    q = matrix_to_quat(R)
    return float(2.0 * np.arctan2(q[:3] @ axis, q[3]))


def _leg(local, rest, side: str, spec: dict):
    names = (f"{side}_hip", f"{side}_knee", f"{side}_ankle")
    rest_thigh = rest[JOINT_INDEX[names[1]]] - rest[JOINT_INDEX[names[0]]]
    thigh = _unit(spec.get("thigh", rest_thigh))
    shin = _unit(spec.get("shin", thigh))
    _, G_knee = _two_bone(local, rest, names, thigh, shin, _BACKWARD)
    ja, jf = JOINT_INDEX[f"{side}_ankle"], JOINT_INDEX[f"{side}_foot"]
    foot = spec.get("foot", "flat")
    if isinstance(foot, str):
        if foot != "flat":
            raise ValueError(f"{side}_leg.foot must be 'flat' or a direction, got {foot!r}")
        target = np.eye(3)  # the rest foot, level and pointing forward
    else:
        r_f = rest[jf] - rest[ja]
        target = rotation_between_vectors(r_f, _unit(foot))
    local[ja] = G_knee.T @ target


def hint_pose(hint: dict, rest_joints: np.ndarray) -> np.ndarray:
    """(24, 3) parent-local axis-angle for a hint dict (see the module docstring).

    rest_joints: (24, 3) the body's rest joints (segment rest directions come from them).
    """
    unknown = sorted(set(hint) - HINT_KEYS)
    if unknown:
        raise ValueError(f"unknown hint keys {unknown}; expected some of {sorted(HINT_KEYS)}")
    rest = np.asarray(rest_joints, dtype=np.float64)
    local = np.repeat(np.eye(3)[None], 24, axis=0)
    if "root" in hint:
        local[0] = axis_angle_to_matrix(np.asarray(hint["root"], dtype=np.float64))
    if "spine" in hint:
        s = axis_angle_to_matrix(np.asarray(hint["spine"], dtype=np.float64) / 3.0)
        for n in ("spine1", "spine2", "spine3"):
            local[JOINT_INDEX[n]] = s
    for name, v in hint.get("joints", {}).items():
        local[joint_index(name)] = axis_angle_to_matrix(np.asarray(v, dtype=np.float64))
    # limb directions are in the person's frame (facing +Z), whatever the root's lean
    for side in ("left", "right"):
        leg = hint.get(f"{side}_leg")
        if leg is not None:
            _check_keys(leg, LEG_KEYS, f"{side}_leg")
            _leg(local, rest, side, leg)
        arm = hint.get(f"{side}_arm")
        if arm is not None:
            _check_keys(arm, ARM_KEYS, f"{side}_arm")
            if "upper" not in arm:
                raise ValueError(f"{side}_arm needs an 'upper' direction")
            _arm(local, rest, side, arm)
    return matrix_to_axis_angle(local)


def _check_keys(d: dict, allowed: set, where: str) -> None:
    extra = sorted(set(d) - allowed)
    if extra:
        raise ValueError(f"{where}: unknown keys {extra}; expected some of {sorted(allowed)}")


# ---------------------------------------------------------------------------- variation
def _jitter_dir(rng: np.random.Generator, d, deg: float) -> list[float]:
    """Turn direction d by a random rotation of about `deg` degrees (Gaussian per axis)."""
    if deg <= 0:
        return list(map(float, d))
    R = axis_angle_to_matrix(rng.normal(0.0, np.radians(deg) / np.sqrt(3.0), size=3))
    return (R @ _unit(d)).tolist()


def perturb_hint(
    hint: dict,
    rng: np.random.Generator,
    arm_deg: float = 0.0,
    leg_deg: float = 0.0,
    spine_deg: float = 0.0,
    *,
    head_deg: float | None = None,
    free_arms: tuple = (),
    free_arm_deg: float | None = None,
    stance_deg: float = 0.0,
    rest_joints: np.ndarray | None = None,
) -> dict:
    """A copy of `hint` with every segment direction turned by random small rotations
    (arm_deg for arms, leg_deg for legs) and the root, spine and head joints jittered.

    head_deg: the neck and head jitter (default spine_deg). free_arms: sides ("left",
    "right") whose arm makes no contact; their directions turn by free_arm_deg (default
    arm_deg). stance_deg: both legs turn out (or in) about the forward axis by one angle drawn
    uniformly in [-stance_deg, stance_deg], which widens or narrows the stance; a leg the hint
    leaves out starts from its rest direction (rest_joints (24, 3) needed then). Draws for a
    key at 0 (or at its default) are skipped, so adding keys keeps earlier streams."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in hint.items()}
    for side in ("left", "right"):
        a_deg = arm_deg if free_arm_deg is None or side not in free_arms else free_arm_deg
        for key, deg, fields in (
            (f"{side}_arm", a_deg, ("upper", "fore", "hand", "palm")),
            (f"{side}_leg", leg_deg, ("thigh", "shin")),
        ):
            if key in out:
                for f in fields:
                    if f in out[key]:
                        out[key][f] = _jitter_dir(rng, out[key][f], deg)
    sd = np.radians(spine_deg)
    hd = sd if head_deg is None else np.radians(head_deg)
    if sd > 0:
        out["spine"] = (
            np.asarray(out.get("spine", (0, 0, 0)), float) + rng.normal(0, sd, 3)
        ).tolist()
    if hd > 0:
        joints = dict(out.get("joints", {}))
        for n in ("neck", "head"):
            joints[n] = (
                np.asarray(joints.get(n, (0, 0, 0)), float) + rng.normal(0, hd, 3)
            ).tolist()
        out["joints"] = joints
    if stance_deg > 0:
        theta = np.radians(rng.uniform(-stance_deg, stance_deg))
        for side, sign in (("left", 1.0), ("right", -1.0)):
            leg = out.get(f"{side}_leg", {})
            out[f"{side}_leg"] = _spread_leg(leg, side, sign * theta, rest_joints)
    return out


def _spread_leg(leg: dict, side: str, angle: float, rest_joints) -> dict:
    """`leg` with thigh and shin turned about the forward axis by `angle` (> 0: toward +X)."""
    out = dict(leg)
    R = _rot_about(_FORWARD, angle)
    for f, (j0, j1) in (("thigh", ("hip", "knee")), ("shin", ("knee", "ankle"))):
        d = out.get(f)
        if d is None:
            if f == "shin" and "thigh" in leg:
                d = leg["thigh"]  # hint_pose's default: a straight knee
            elif rest_joints is None:
                raise ValueError(f"{side}_leg has no {f}: stance jitter needs rest_joints")
            else:
                r = np.asarray(rest_joints, dtype=np.float64)
                d = r[JOINT_INDEX[f"{side}_{j1}"]] - r[JOINT_INDEX[f"{side}_{j0}"]]
        out[f] = (R @ _unit(d)).tolist()
    return out


def _mirror_vec(v):
    return [-float(v[0]), float(v[1]), float(v[2])]


def _mirror_aa(v):
    return [float(v[0]), -float(v[1]), -float(v[2])]


def _swap(name: str) -> str:
    for a, b in (("left_", "right_"), ("right_", "left_")):
        if name.startswith(a):
            return b + name[len(a) :]
    return name


def mirror_hint(hint: dict) -> dict:
    """The left-right mirror of a hint (reflection x -> -x): sides swap, directions reflect,
    axis-angles map (x, y, z) -> (x, -y, -z)."""
    out = {}
    for k, v in hint.items():
        if k in ("root", "spine"):
            out[k] = _mirror_aa(v)
        elif k == "joints":
            out[k] = {_swap(n): _mirror_aa(a) for n, a in v.items()}
        else:  # limbs
            out[_swap(k)] = {
                f: (_mirror_vec(x) if not isinstance(x, (str, int, float)) else x)
                for f, x in v.items()
            }
    return out
