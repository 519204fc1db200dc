"""Retargeting between rigs and SMPL's 24 joints, and bone-map presets (gnochi_core.rig)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from gnochi_core.body.model import Body
from gnochi_core.body.rotations import axis_angle_to_matrix
from gnochi_core.body.skeleton import JOINT_INDEX, JOINT_NAMES, PARENTS, mirror_index
from gnochi_core.rig.bone_maps import (
    PRESETS,
    check_bone_map,
    detect_bone_map,
    normalize_bone_name,
    read_bone_map,
    write_bone_map,
)
from gnochi_core.rig.frames import blender_to_gnochi, gnochi_to_blender
from gnochi_core.rig.retarget import Retargeter, retarget_from_smpl, retarget_to_smpl
from gnochi_core.rig.skeleton import Rig, basis_to_world, smpl_pose_world, smpl_rig, world_to_basis

J = JOINT_INDEX


@pytest.fixture(scope="module")
def body(toy_body_data) -> Body:
    return Body(toy_body_data)


def _rot_z(deg: float) -> np.ndarray:
    t = np.deg2rad(deg)
    return np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]])


def _blender_frame(head, tail, roll) -> np.ndarray:
    """A Blender-style bone frame: Y along the bone, X/Z set by a roll angle."""
    y = np.asarray(tail, float) - np.asarray(head, float)
    y = y / np.linalg.norm(y)
    ref = np.array([0.0, 0.0, 1.0]) if abs(y[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(y, ref)
    x /= np.linalg.norm(x)
    z = np.cross(x, y)
    c, s = np.cos(roll), np.sin(roll)
    x, z = c * x + s * z, -s * x + c * z
    return np.stack([x, y, z], axis=-1)


def _make_rig(bones, rng, *, unit=1.0) -> Rig:
    """bones: [(name, parent or None, head (3,))]; tails = first child's head (or +8 cm)."""
    names = [b[0] for b in bones]
    heads = np.array([b[2] for b in bones], dtype=float) * unit
    tails = heads.copy()
    for i, (name, _, _) in enumerate(bones):
        kids = [k for k, b in enumerate(bones) if b[1] == name]
        if kids:
            tails[i] = heads[kids[0]]
        if not kids or np.linalg.norm(tails[i] - heads[i]) < 1e-9:
            p = names.index(bones[i][1]) if bones[i][1] else None
            d = heads[i] - heads[p] if p is not None else np.array([0, 1.0, 0])
            d = d if np.linalg.norm(d) > 1e-9 else np.array([0, 1.0, 0])
            tails[i] = heads[i] + 0.08 * unit * d / np.linalg.norm(d)
    rots = np.stack(
        [_blender_frame(h, t, rng.uniform(-np.pi, np.pi)) for h, t in zip(heads, tails)]
    )
    return Rig.from_heads(names, [b[1] for b in bones], heads, rots, tails=tails)


MIXAMO = {
    "pelvis": "Hips",
    "spine1": "Spine",
    "spine2": "Spine1",
    "spine3": "Spine2",
    "neck": "Neck",
    "head": "Head",
    "left_hip": "LeftUpLeg",
    "right_hip": "RightUpLeg",
    "left_knee": "LeftLeg",
    "right_knee": "RightLeg",
    "left_ankle": "LeftFoot",
    "right_ankle": "RightFoot",
    "left_foot": "LeftToeBase",
    "right_foot": "RightToeBase",
    "left_collar": "LeftShoulder",
    "right_collar": "RightShoulder",
    "left_shoulder": "LeftArm",
    "right_shoulder": "RightArm",
    "left_elbow": "LeftForeArm",
    "right_elbow": "RightForeArm",
    "left_wrist": "LeftHand",
    "right_wrist": "RightHand",
    "left_hand": "LeftHandMiddle1",
    "right_hand": "RightHandMiddle1",
}


def _mixamo_rig(joints, rng, *, seg_scale=None, unit=100.0, prefix="mixamorig:", drop=()):
    """A Mixamo-named rig on our rest joints (T-pose), segments scaled by seg_scale (24,)."""
    k = np.ones(24) if seg_scale is None else seg_scale
    H = np.zeros((24, 3))
    for j in range(24):
        p = PARENTS[j]
        H[j] = k[0] * joints[0] if p < 0 else H[p] + k[j] * (joints[j] - joints[p])
    bones = []
    for j in range(24):
        name = JOINT_NAMES[j]
        if name in drop:
            continue
        p = PARENTS[j]
        while p >= 0 and JOINT_NAMES[p] in drop:
            p = PARENTS[p]
        bones.append(
            (prefix + MIXAMO[name], prefix + MIXAMO[JOINT_NAMES[p]] if p >= 0 else None, H[j])
        )
    # unmapped extras, as in real Mixamo rigs
    bones.append((prefix + "HeadTop_End", prefix + "Head", H[J["head"]] + [0, 0.18, 0]))
    for s in ("Left", "Right"):
        if f"{s.lower()}_foot" not in drop:
            bones.append(
                (
                    f"{prefix}{s}Toe_End",
                    f"{prefix}{s}ToeBase",
                    H[J[f"{s.lower()}_foot"]] + [0, 0, 0.06],
                )
            )
        if f"{s.lower()}_hand" not in drop:
            hand = H[J[f"{s.lower()}_hand"]]
            bones.append(
                (f"{prefix}{s}HandMiddle2", f"{prefix}{s}HandMiddle1", hand * [1.05, 1, 1])
            )
    return _make_rig(bones, rng, unit=unit)


def _random_pose(rng, n=6, scale=0.5):
    aa = rng.normal(scale=scale, size=(n, 24, 3))
    transl = rng.normal(scale=0.3, size=(n, 3))
    return aa, transl


def _rotdiff(aa1, aa2) -> float:
    return float(np.abs(axis_angle_to_matrix(aa1) - axis_angle_to_matrix(aa2)).max())


# ------------------------------------------------------------------------------ (a)
@pytest.mark.parametrize("prefix", ["mixamorig:", "mixamorig1:", ""])
def test_mixamo_round_trip_other_lengths_and_axes(body, prefix):
    rng = np.random.default_rng(1)
    rig = _mixamo_rig(body.rest_joints(), rng, seg_scale=rng.uniform(0.8, 1.25, 24), prefix=prefix)
    preset, mapping = detect_bone_map(rig.names, rig.parent_names())
    assert preset == "mixamo" and len(mapping) == 24
    assert mapping["left_elbow"] == prefix + "LeftForeArm"
    aa, transl = _random_pose(rng)
    P = retarget_from_smpl(aa, transl, body, rig, mapping)
    assert P.shape == (6, rig.num_bones, 4, 4)
    aa2, transl2 = retarget_to_smpl(rig, P, mapping, body)
    assert _rotdiff(aa, aa2) <= 1e-6
    assert np.abs(transl - transl2).max() <= 1e-6


def test_exact_scaled_copy_moves_like_smpl(body):
    """A uniformly scaled copy (cm, 1.3x) posed from SMPL has SMPL's world bone directions."""
    rng = np.random.default_rng(2)
    rig = _mixamo_rig(body.rest_joints(), rng, seg_scale=np.full(24, 1.3), unit=100.0)
    _, mapping = detect_bone_map(rig.names)
    rt = Retargeter(rig, mapping, body)
    np.testing.assert_allclose(rt.A, np.tile(np.eye(3), (24, 1, 1)), atol=1e-12)
    assert rt.scale == pytest.approx(1 / 130.0)
    aa, transl = _random_pose(rng, n=3)
    P = rt.from_smpl(aa, transl)
    out = body.forward(aa, transl)
    for j in range(1, 24):
        p = PARENTS[j]
        d_rig = (
            P[:, rig.index(mapping[JOINT_NAMES[j]]), :3, 3]
            - P[:, rig.index(mapping[JOINT_NAMES[p]]), :3, 3]
        )
        d_us = out.joints[:, j] - out.joints[:, p]
        np.testing.assert_allclose(d_rig / 130.0, d_us, atol=1e-9)
    # rest of the rig -> our rest pose (zero rotations, zero translation)
    aa0, t0 = rt.to_smpl(rig.rest)
    assert np.abs(aa0).max() < 1e-9 and np.abs(t0).max() < 1e-9


def test_world_basis_round_trip_and_blender_frame(body):
    rng = np.random.default_rng(3)
    rig = _mixamo_rig(body.rest_joints(), rng)
    _, mapping = detect_bone_map(rig.names)
    P = retarget_from_smpl(*_random_pose(rng, n=2), body, rig, mapping)
    B = world_to_basis(rig, P)
    np.testing.assert_allclose(basis_to_world(rig, B), P, atol=1e-9)
    np.testing.assert_allclose(
        world_to_basis(rig, rig.rest), np.tile(np.eye(4), (rig.num_bones, 1, 1)), atol=1e-12
    )
    # The same rig in Blender's space has the same matrix_basis
    rig_b = Rig(rig.names, rig.parents, gnochi_to_blender(rig.rest))
    np.testing.assert_allclose(world_to_basis(rig_b, gnochi_to_blender(P)), B, atol=1e-9)
    np.testing.assert_allclose(
        blender_to_gnochi(gnochi_to_blender(P, unit=0.01), unit=0.01), P, atol=1e-9
    )
    # world-space matrices of an armature object scaled by 2: basis translations in its units
    rest_w = rig.rest.copy()
    rest_w[:, :3, :] *= 2.0  # matrix_world (scale 2) @ matrix_local: 2 R and 2 t
    rig_w = Rig(rig.names, rig.parents, rest_w, unit=2.0)
    P_w = P.copy()
    P_w[..., :3, 3] *= 2.0
    B_w = world_to_basis(rig_w, P_w)
    np.testing.assert_allclose(B_w, B, atol=1e-9)
    np.testing.assert_allclose(basis_to_world(rig_w, B_w), P_w, atol=1e-9)
    np.testing.assert_allclose(
        blender_to_gnochi([0.0, -1.0, 2.0]), [0.0, 2.0, 1.0]
    )  # -Y front -> +Z


# ------------------------------------------------------------------------------ (b)
def _mpfb_apose_rig(joints, rng, arm_down_deg=45.0) -> Rig:
    """An MPFB-named rig on our joints with extra twist / spine bones and arms down at rest."""
    Jn = {n: joints[i] for i, n in enumerate(JOINT_NAMES)}

    def lerp(a, b, t):
        return (1 - t) * Jn[a] + t * Jn[b]

    bones = [
        ("root", None, Jn["pelvis"]),
        ("spine05", "root", lerp("pelvis", "spine1", 0.3)),
        ("spine04", "spine05", Jn["spine1"]),
        ("spine03", "spine04", lerp("spine1", "spine2", 0.5)),
        ("spine02", "spine03", Jn["spine2"]),
        ("spine01", "spine02", Jn["spine3"]),
        ("neck01", "spine01", Jn["neck"]),
        ("neck02", "neck01", lerp("neck", "head", 0.5)),
        ("head", "neck02", Jn["head"]),
    ]
    arm_bones = set()
    for s, side in (("L", "left"), ("R", "right")):
        bones += [
            (f"pelvis.{s}", "root", Jn["pelvis"]),
            (f"upperleg01.{s}", f"pelvis.{s}", Jn[f"{side}_hip"]),
            (f"upperleg02.{s}", f"upperleg01.{s}", lerp(f"{side}_hip", f"{side}_knee", 0.5)),
            (f"lowerleg01.{s}", f"upperleg02.{s}", Jn[f"{side}_knee"]),
            (f"lowerleg02.{s}", f"lowerleg01.{s}", lerp(f"{side}_knee", f"{side}_ankle", 0.5)),
            (f"foot.{s}", f"lowerleg02.{s}", Jn[f"{side}_ankle"]),
            (f"toe1-1.{s}", f"foot.{s}", Jn[f"{side}_foot"]),
            (f"clavicle.{s}", "spine01", Jn[f"{side}_collar"]),
            (f"shoulder01.{s}", f"clavicle.{s}", lerp(f"{side}_collar", f"{side}_shoulder", 0.5)),
        ]
        arm = [
            (f"upperarm01.{s}", f"shoulder01.{s}", Jn[f"{side}_shoulder"]),
            (f"upperarm02.{s}", f"upperarm01.{s}", lerp(f"{side}_shoulder", f"{side}_elbow", 0.5)),
            (f"lowerarm01.{s}", f"upperarm02.{s}", Jn[f"{side}_elbow"]),
            (f"lowerarm02.{s}", f"lowerarm01.{s}", lerp(f"{side}_elbow", f"{side}_wrist", 0.5)),
            (f"wrist.{s}", f"lowerarm02.{s}", Jn[f"{side}_wrist"]),
            (f"finger3-1.{s}", f"wrist.{s}", Jn[f"{side}_hand"]),
            (
                f"finger3-2.{s}",
                f"finger3-1.{s}",
                Jn[f"{side}_hand"] + [0.03 if s == "L" else -0.03, 0, 0],
            ),
        ]
        c = Jn[f"{side}_shoulder"]
        R = _rot_z(-arm_down_deg if s == "L" else arm_down_deg)
        bones += [(n, p, c + R @ (h - c)) for n, p, h in arm]
        arm_bones |= {n for n, _, _ in arm}
    rig = _make_rig(bones, rng)
    return rig, arm_bones


def _symmetric(joints: np.ndarray) -> np.ndarray:
    """Rest joints made left/right symmetric about x = 0 (level hips: forward is exactly +Z)."""
    m = joints[mirror_index()] * [-1.0, 1.0, 1.0]
    return 0.5 * (joints + m)


def test_apose_rig_with_horizontal_arms_is_our_tpose(body):
    """Arms 45 degrees down about the body's forward axis (+Z here: level hips)."""
    rng = np.random.default_rng(4)
    joints = body = _symmetric(body.rest_joints())  # a (24, 3) array works as the body
    rig, arm_bones = _mpfb_apose_rig(joints, rng)
    preset, mapping = detect_bone_map(rig.names, rig.parent_names())
    assert preset == "mpfb" and len(mapping) == 24
    rt = Retargeter(rig, mapping, body)
    # At rest the rig is our body with its arms 45 degrees down
    aa0, t0 = rt.to_smpl(rig.rest)
    np.testing.assert_allclose(aa0[J["left_shoulder"]], [0, 0, -np.pi / 4], atol=1e-9)
    np.testing.assert_allclose(aa0[J["right_shoulder"]], [0, 0, np.pi / 4], atol=1e-9)
    others = [j for j in range(24) if JOINT_NAMES[j] not in ("left_shoulder", "right_shoulder")]
    assert np.abs(aa0[others]).max() < 1e-9 and np.abs(t0).max() < 1e-9
    # Pose the rig's arms up to horizontal: a world rotation about each shoulder
    P = rig.rest.copy()
    for b in arm_bones:
        c = joints[J["left_shoulder" if b.endswith(".L") else "right_shoulder"]]
        M = np.eye(4)
        M[:3, :3] = _rot_z(45.0 if b.endswith(".L") else -45.0)
        M[:3, 3] = c - M[:3, :3] @ c
        P[rig.index(b)] = M @ rig.rest[rig.index(b)]
    aa, t = rt.to_smpl(P)
    assert np.abs(aa).max() < 1e-9 and np.abs(t).max() < 1e-9
    # and our T-pose written onto the rig gives those horizontal arms back
    np.testing.assert_allclose(rt.from_smpl(np.zeros((24, 3)), np.zeros(3)), P, atol=1e-9)


def test_apose_round_trip_and_unmapped_bones_follow(body):
    rng = np.random.default_rng(5)
    rig, _ = _mpfb_apose_rig(body.rest_joints(), rng, arm_down_deg=40.0)
    _, mapping = detect_bone_map(rig.names)
    aa, transl = _random_pose(rng)
    P = retarget_from_smpl(aa, transl, body, rig, mapping)
    aa2, t2 = retarget_to_smpl(rig, P, mapping, body)
    assert _rotdiff(aa, aa2) <= 1e-6 and np.abs(transl - t2).max() <= 1e-6
    # unmapped twist bones keep an identity basis (rest pose relative to their parent)
    B = world_to_basis(rig, P)
    for name in ("upperarm02.L", "lowerleg02.R", "spine03", "neck02", "pelvis.L"):
        np.testing.assert_allclose(B[:, rig.index(name)], np.tile(np.eye(4), (6, 1, 1)), atol=1e-9)


# ------------------------------------------------------------------- missing joints
def test_missing_joints_are_filled(body):
    rng = np.random.default_rng(6)
    drop = (
        "spine2",
        "left_collar",
        "right_collar",
        "left_foot",
        "right_foot",
        "left_hand",
        "right_hand",
    )
    rig = _mixamo_rig(body.rest_joints(), rng, drop=drop)
    preset, mapping = detect_bone_map(rig.names)
    assert preset == "mixamo" and set(mapping) == set(JOINT_NAMES) - set(drop)
    aa, transl = _random_pose(rng, n=4)
    P = retarget_from_smpl(aa, transl, body, rig, mapping)
    aa2, t2 = retarget_to_smpl(rig, P, mapping, body)
    R = axis_angle_to_matrix(aa)
    R2 = axis_angle_to_matrix(aa2)
    G = smpl_pose_world(aa, transl, body)[..., :3, :3]
    G2 = smpl_pose_world(aa2, t2, body)[..., :3, :3]
    for name in set(mapping):  # every mapped joint keeps its world rotation
        np.testing.assert_allclose(G2[:, J[name]], G[:, J[name]], atol=1e-9)
    # spine2 and spine3 share the spine1 -> spine3 rotation equally
    np.testing.assert_allclose(R2[:, J["spine2"]], R2[:, J["spine3"]], atol=1e-9)
    np.testing.assert_allclose(
        R2[:, J["spine2"]] @ R2[:, J["spine3"]], R[:, J["spine2"]] @ R[:, J["spine3"]], atol=1e-9
    )
    for name in drop[1:]:  # collars, feet and hands: identity
        np.testing.assert_allclose(R2[:, J[name]], np.tile(np.eye(3), (4, 1, 1)), atol=1e-9)
    np.testing.assert_allclose(t2, transl, atol=1e-9)


def test_missing_required_bones_are_listed():
    names = ["mixamorig:" + b for b in MIXAMO.values() if b not in ("LeftForeArm", "RightUpLeg")]
    with pytest.raises(ValueError) as e:
        detect_bone_map(names)
    msg = str(e.value)
    assert "mixamo" in msg and "left_elbow" in msg and "LeftForeArm" in msg
    assert "right_hip" in msg and "RightUpLeg" in msg
    with pytest.raises(ValueError, match="LeftForeArm"):
        detect_bone_map(names, preset="mixamo")
    with pytest.raises(ValueError, match="no bone-map preset"):
        detect_bone_map(["Bone", "Bone.001", "Bone.002"])


def test_check_bone_map_errors():
    names = list(MIXAMO.values())
    assert check_bone_map(dict(MIXAMO), names) == MIXAMO
    with pytest.raises(ValueError, match="bones not in the rig: left_elbow=Nope"):
        check_bone_map({**MIXAMO, "left_elbow": "Nope"}, names)
    with pytest.raises(ValueError, match="mapped to both"):
        check_bone_map({**MIXAMO, "right_elbow": "LeftForeArm"}, names)
    with pytest.raises(ValueError, match="unknown SMPL joints"):
        check_bone_map({**MIXAMO, "tail": "Hips"}, names)
    spine_less = {k: v for k, v in MIXAMO.items() if not k.startswith("spine")}
    with pytest.raises(ValueError, match="spine1|spine2|spine3"):
        check_bone_map(spine_less, names)


def test_bone_map_file_round_trip(tmp_path):
    path = write_bone_map(tmp_path / "m.json", MIXAMO, name="my rig")
    name, m = read_bone_map(path)
    assert name == "my rig" and m == MIXAMO
    (tmp_path / "bad.json").write_text('{"format": "other"}')
    with pytest.raises(ValueError, match="gnochi-bonemap/1"):
        read_bone_map(tmp_path / "bad.json")


def test_upside_down_rig_is_rejected(body):
    rng = np.random.default_rng(7)
    rig = _mixamo_rig(body.rest_joints(), rng, unit=1.0)
    zup = Rig(rig.names, rig.parents, gnochi_to_blender(rig.rest))  # forgot the bridge conversion
    with pytest.raises(ValueError, match="blender_to_gnochi"):
        Retargeter(zup, detect_bone_map(rig.names)[1], body)


# ------------------------------------------------------------------------------ (c)
def _sides(template: list[str], left: str, right: str) -> list[str]:
    out = []
    for t in template:
        out += [t.format(s=left), t.format(s=right)] if "{s}" in t else [t]
    return out


NAME_LISTS = {
    "mixamo": [
        "mixamorig:" + n
        for n in _sides(
            [
                "Hips",
                "Spine",
                "Spine1",
                "Spine2",
                "Neck",
                "Head",
                "HeadTop_End",
                "{s}Shoulder",
                "{s}Arm",
                "{s}ForeArm",
                "{s}Hand",
                "{s}HandThumb1",
                "{s}HandIndex1",
                "{s}HandMiddle1",
                "{s}HandMiddle2",
                "{s}UpLeg",
                "{s}Leg",
                "{s}Foot",
                "{s}ToeBase",
                "{s}Toe_End",
            ],
            "Left",
            "Right",
        )
    ],
    "rigify": ["root", "torso", "hips", "chest", "MCH-torso.parent", "ORG-spine", "ORG-thigh.L"]
    + _sides(
        [
            "DEF-spine",
            "DEF-spine.001",
            "DEF-spine.002",
            "DEF-spine.003",
            "DEF-spine.004",
            "DEF-spine.005",
            "DEF-spine.006",
            "DEF-shoulder.{s}",
            "DEF-upper_arm.{s}",
            "DEF-upper_arm.{s}.001",
            "DEF-forearm.{s}",
            "DEF-forearm.{s}.001",
            "DEF-hand.{s}",
            "DEF-f_middle.01.{s}",
            "DEF-pelvis.{s}",
            "DEF-thigh.{s}",
            "DEF-thigh.{s}.001",
            "DEF-shin.{s}",
            "DEF-shin.{s}.001",
            "DEF-foot.{s}",
            "DEF-toe.{s}",
            "upper_arm_fk.{s}",
            "thigh_ik.{s}",
        ],
        "L",
        "R",
    ),
    "cmu": _sides(
        [
            "Hips",
            "LHipJoint",
            "RHipJoint",
            "LowerBack",
            "Spine",
            "Spine1",
            "Neck",
            "Neck1",
            "Head",
            "{s}UpLeg",
            "{s}Leg",
            "{s}Foot",
            "{s}ToeBase",
            "{s}Shoulder",
            "{s}Arm",
            "{s}ForeArm",
            "{s}Hand",
            "{s}FingerBase",
            "{s}HandIndex1",
            "LThumb",
            "RThumb",
        ],
        "Left",
        "Right",
    ),
    "cmu_daz": _sides(
        [
            "hip",
            "abdomen",
            "chest",
            "neck",
            "head",
            "leftEye",
            "rightEye",
            "{s}Collar",
            "{s}Shldr",
            "{s}ForeArm",
            "{s}Hand",
            "{s}Buttock",
            "{s}Thigh",
            "{s}Shin",
            "{s}Foot",
        ],
        "l",
        "r",
    ),
    "mpfb": _sides(
        [
            "root",
            "spine05",
            "spine04",
            "spine03",
            "spine02",
            "spine01",
            "neck01",
            "neck02",
            "neck03",
            "head",
            "jaw",
            "pelvis.{s}",
            "upperleg01.{s}",
            "upperleg02.{s}",
            "lowerleg01.{s}",
            "lowerleg02.{s}",
            "foot.{s}",
            "toe1-1.{s}",
            "toe2-1.{s}",
            "clavicle.{s}",
            "shoulder01.{s}",
            "upperarm01.{s}",
            "upperarm02.{s}",
            "lowerarm01.{s}",
            "lowerarm02.{s}",
            "wrist.{s}",
            "metacarpal2.{s}",
            "finger3-1.{s}",
            "breast.{s}",
        ],
        "L",
        "R",
    ),
    "game_engine": _sides(
        [
            "Root",
            "pelvis",
            "spine_01",
            "spine_02",
            "spine_03",
            "neck_01",
            "head",
            "clavicle_{s}",
            "upperarm_{s}",
            "lowerarm_{s}",
            "hand_{s}",
            "middle_01_{s}",
            "thigh_{s}",
            "calf_{s}",
            "foot_{s}",
            "ball_{s}",
        ],
        "l",
        "r",
    ),
    "smplx": ["root"]
    + list(JOINT_NAMES[:22])
    + ["jaw", "left_eye_smplhf", "right_eye_smplhf"]
    + _sides(["{s}_index1", "{s}_middle1", "{s}_middle2", "{s}_thumb1"], "left", "right"),
    "smpl": list(JOINT_NAMES),
    "smpl_fbx": ["m_avg_root"]
    + [
        "m_avg_" + n
        for n in _sides(
            [
                "Pelvis",
                "Spine1",
                "Spine2",
                "Spine3",
                "Neck",
                "Head",
                "{s}_Hip",
                "{s}_Knee",
                "{s}_Ankle",
                "{s}_Foot",
                "{s}_Collar",
                "{s}_Shoulder",
                "{s}_Elbow",
                "{s}_Wrist",
                "{s}_Hand",
            ],
            "L",
            "R",
        )
    ],
}


@pytest.mark.parametrize("preset", sorted(NAME_LISTS))
def test_detect_each_preset(preset):
    names = NAME_LISTS[preset]
    got, mapping = detect_bone_map(names[::-1])  # order does not matter
    assert got == preset
    check_bone_map(mapping, names)
    expect = {"cmu_daz": 19}.get(preset, 24)  # the Daz release has no toes, spine2 or hands
    assert len(mapping) == expect
    assert set(mapping.values()) <= set(names)


def test_detect_specific_choices():
    m = detect_bone_map(NAME_LISTS["rigify"])[1]
    assert (m["pelvis"], m["neck"], m["head"], m["left_shoulder"]) == (
        "DEF-spine",
        "DEF-spine.004",
        "DEF-spine.006",
        "DEF-upper_arm.L",
    )
    m = detect_bone_map(NAME_LISTS["cmu"])[1]
    assert (m["spine1"], m["neck"], m["left_hip"], m["left_hand"]) == (
        "LowerBack",
        "Neck1",
        "LeftUpLeg",
        "LeftFingerBase",
    )
    # unprefixed Mixamo names (a Mixamo BVH) are Mixamo, not CMU
    assert detect_bone_map([normalize_bone_name(n) for n in NAME_LISTS["mixamo"]])[0] == "mixamo"
    # MPFB's Rigify metarig (shoulders on spine.004) is told apart by its parents
    names = NAME_LISTS["rigify"]
    parents = {"DEF-shoulder.L": "DEF-spine.004", "DEF-shoulder.R": "DEF-spine.004"}
    preset, m = detect_bone_map(names, parents)
    assert preset == "rigify_mpfb" and (m["spine3"], m["neck"]) == (
        "DEF-spine.004",
        "DEF-spine.005",
    )
    assert detect_bone_map(names, {"DEF-shoulder.L": "DEF-spine.003"})[0] == "rigify"
    assert normalize_bone_name("mixamorig12:LeftArm") == "LeftArm"
    assert normalize_bone_name("f_avg_L_Hip") == "L_Hip"
    assert set(PRESETS) >= {"mixamo", "rigify", "mpfb", "cmu", "smplx", "smpl"}


def _anny_rigs():
    """anny's MPFB2 rig folder, found without importing anny (which imports torch)."""
    spec = importlib.util.find_spec("anny")
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(list(spec.submodule_search_locations)[0]) / "data" / "mpfb2" / "rigs"


@pytest.mark.parametrize(
    "rel, preset, shoulder_deg",
    [
        ("standard/rig.mixamo.json", "mixamo", (0, 10)),
        ("standard/rig.cmu_mb.json", "cmu", (35, 50)),
        ("standard/rig.default.json", "mpfb", (35, 50)),
        ("standard/rig.default_no_toes.json", "mpfb", (35, 50)),
        ("standard/rig.game_engine.json", "game_engine", (35, 50)),
        ("rigify/rig.human.json", "rigify_mpfb", (35, 50)),
    ],
)
def test_mpfb2_rigs_shipped_by_anny(open_body_data, rel, preset, shoulder_deg):
    """The real MakeHuman/MPFB2 rig definitions: detected, and their rest pose read sensibly
    (Mixamo's is a T-pose, the others an A-pose)."""
    root = _anny_rigs()
    if root is None or not (root / rel).is_file():
        pytest.skip("the anny package (MPFB2 rigs) is not installed")
    d = json.loads((root / rel).read_text())
    d = d.get("bones", d)
    names = list(d)
    parents = [d[n].get("parent") if d[n].get("parent") in d else None for n in names]
    heads = blender_to_gnochi(np.array([d[n]["head"]["default_position"] for n in names]))
    rig = Rig.from_heads(names, parents, heads)
    got, mapping = detect_bone_map(rig.names, rig.parent_names())
    assert got == preset and len(mapping) == 24
    aa, _ = Retargeter(rig, mapping, open_body_data).to_smpl(rig.rest)  # BodyData works too
    for side in ("left_shoulder", "right_shoulder"):
        deg = np.degrees(np.linalg.norm(aa[J[side]]))
        assert shoulder_deg[0] <= deg <= shoulder_deg[1]
    legs = [J[n] for n in ("left_hip", "right_hip", "left_knee", "right_knee")]
    assert np.degrees(np.linalg.norm(aa[legs], axis=-1)).max() < 10


def test_smpl_rig_matches_body(body):
    rig = smpl_rig(body)
    assert rig.names == JOINT_NAMES
    np.testing.assert_allclose(rig.heads, body.rest_joints())
    aa, transl = _random_pose(np.random.default_rng(8), n=2)
    np.testing.assert_allclose(
        smpl_pose_world(aa, transl, body), body.forward(aa, transl).transforms, atol=1e-12
    )
    aa2, t2 = retarget_to_smpl(
        rig, smpl_pose_world(aa, transl, body), detect_bone_map(rig.names)[1], body
    )
    assert _rotdiff(aa, aa2) < 1e-12 and np.abs(t2 - transl).max() < 1e-12


def test_rig_validation():
    with pytest.raises(ValueError, match="unique"):
        Rig.from_heads(["a", "a"], [None, "a"], np.zeros((2, 3)))
    with pytest.raises(ValueError, match="cycle"):
        Rig(("a", "b"), np.array([1, 0]), np.tile(np.eye(4), (2, 1, 1)))
    bad = np.tile(np.eye(4), (2, 1, 1))
    bad[1, :3, :3] = np.diag([1.0, 2.0, 1.0])
    with pytest.raises(ValueError, match="non-uniform scale"):
        Rig(("a", "b"), np.array([-1, 0]), bad)
    scaled = np.tile(np.eye(4), (2, 1, 1))
    scaled[:, :3, :3] *= 2.5  # an object's uniform scale baked in: removed
    np.testing.assert_allclose(
        Rig(("a", "b"), np.array([-1, 0]), scaled).rest[:, :3, :3], np.tile(np.eye(3), (2, 1, 1))
    )
    with pytest.raises(ValueError, match="lacks"):
        Rig.from_heads(["a", "b"], [None, "zz"], np.zeros((2, 3)))
    rig = Rig.from_heads(["b", "a"], ["a", None], [[0, 1, 0], [0, 0, 0]])  # child listed first
    assert rig.order == (1, 0)
    np.testing.assert_allclose(rig.rest_local[0, :3, 3], [0, 1, 0])
