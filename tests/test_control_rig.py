"""Control rigs (a generated Rigify rig's controls) in gnochi_core: the control map, the control
targets and levels, the twist fix, and from_smpl on a rig whose deform bones hang under
non-deform bones (tests/blender/test_rigify.py runs the real Rigify rig)."""

from __future__ import annotations

import numpy as np
import pytest

from gnochi_core.body.model import Body
from gnochi_core.body.rotations import axis_angle_to_matrix
from gnochi_core.body.skeleton import JOINT_INDEX, JOINT_NAMES, PARENTS
from gnochi_core.rig.bone_maps import PRESETS, detect_bone_map, rigify_control_map
from gnochi_core.rig.control_rig import ControlDrive, rotation_angle
from gnochi_core.rig.retarget import Retargeter
from gnochi_core.rig.skeleton import Rig

J = JOINT_INDEX
#: SMPL joint -> the DEF- bone of Blender's Rigify human (first candidate of the preset)
DEF = {j: PRESETS["rigify"][j][0] for j in JOINT_NAMES}
FK = {
    "pelvis": "spine_fk",
    "spine1": "spine_fk.001",
    "spine2": "spine_fk.002",
    "spine3": "spine_fk.003",
    "neck": "neck",
    "head": "head",
}
for side, s in (("left", "L"), ("right", "R")):
    FK.update(
        {
            f"{side}_collar": f"shoulder.{s}",
            f"{side}_shoulder": f"upper_arm_fk.{s}",
            f"{side}_elbow": f"forearm_fk.{s}",
            f"{side}_wrist": f"hand_fk.{s}",
            f"{side}_hand": f"f_middle.01.{s}",
            f"{side}_hip": f"thigh_fk.{s}",
            f"{side}_knee": f"shin_fk.{s}",
            f"{side}_ankle": f"foot_fk.{s}",
            f"{side}_foot": f"toe_fk.{s}",
        }
    )


@pytest.fixture(scope="module")
def body(toy_body_data) -> Body:
    return Body(toy_body_data)


def _random_rotations(rng, n) -> np.ndarray:
    return axis_angle_to_matrix(rng.normal(scale=1.5, size=(n, 3)))


def _rigify_like(joints, rng) -> Rig:
    """A rig laid out like a generated Rigify human, on our rest joints: DEF- bones (random
    axes), hips and limbs' DEF- bones under ORG-spine (not under DEF-spine, as in Rigify), FK
    controls with other random axes, torso / hips, tweaks along their DEF- bones."""
    names, parents, heads, rots = [], [], [], []

    def add(name, parent, head, rot=None):
        names.append(name)
        parents.append(parent)
        heads.append(np.asarray(head, dtype=float))
        rots.append(_random_rotations(rng, 1)[0] if rot is None else rot)

    add("root", None, np.zeros(3), np.eye(3))
    add("ORG-spine", "root", joints[0])
    for j in range(24):
        p = PARENTS[j]
        parent = (
            "root" if p < 0 else "ORG-spine" if p == 0 and j != J["spine1"] else DEF[JOINT_NAMES[p]]
        )
        add(DEF[JOINT_NAMES[j]], parent, joints[j])
    add("torso", "root", joints[0] + [0, 0.1, 0])
    add("hips", "torso", joints[J["spine2"]])
    add("chest", "torso", joints[J["spine2"]])
    for j in range(24):
        p = PARENTS[j]
        add(FK[JOINT_NAMES[j]], "torso" if p < 0 else FK[JOINT_NAMES[p]], joints[j])
    for d, t in (
        ("DEF-upper_arm.L", "upper_arm_tweak.L"),
        ("DEF-thigh.R", "thigh_tweak.R"),
        ("DEF-spine.001", "tweak_spine.001"),
    ):
        i = names.index(d)
        flip = np.diag([-1.0, -1.0, 1.0]) if t == "thigh_tweak.R" else np.eye(3)  # Y against DEF's
        add(t, d, heads[i], rots[i] @ flip)
    for b in ("upper_arm_parent.L", "upper_arm_parent.R", "thigh_parent.L", "thigh_parent.R"):
        add(b, "ORG-spine", joints[0])
    rest = np.tile(np.eye(4), (len(names), 1, 1))
    rest[:, :3, :3] = np.stack(rots)
    rest[:, :3, 3] = np.stack(heads)
    idx = {n: i for i, n in enumerate(names)}
    return Rig(tuple(names), np.array([idx[p] if p else -1 for p in parents]), rest)


def test_rigify_control_map_and_missing_controls():
    names = (
        list(DEF.values())
        + list(FK.values())
        + [
            "torso",
            "hips",
            "chest",
            "upper_arm_tweak.L",
            "upper_arm_tweak.R",
            "thigh_tweak.L",
            "thigh_tweak.R",
            "tweak_spine.001",
            "tweak_spine.002",
            "tweak_spine.003",
            "upper_arm_parent.L",
            "upper_arm_parent.R",
            "thigh_parent.L",
            "thigh_parent.R",
            "f_index.01.L",
            "f_ring.01.R",
        ]
    )
    preset, mapping = detect_bone_map(names)
    assert preset == "rigify" and len(mapping) == 24
    cmap = rigify_control_map(mapping, names)
    assert cmap.drives["upper_arm_fk.L"] == "DEF-upper_arm.L"
    assert cmap.drives["spine_fk.002"] == "DEF-spine.002" and cmap.drives["neck"] == "DEF-spine.004"
    assert cmap.drives["f_index.01.L"] == cmap.drives["f_middle.01.L"] == "DEF-f_middle.01.L"
    assert "f_pinky.01.L" not in cmap.drives  # only the fingers the rig has
    assert cmap.twist == {
        "DEF-upper_arm.L": "upper_arm_tweak.L",
        "DEF-thigh.L": "thigh_tweak.L",
        "DEF-upper_arm.R": "upper_arm_tweak.R",
        "DEF-thigh.R": "thigh_tweak.R",
        "DEF-spine.001": "tweak_spine.001",
        "DEF-spine.002": "tweak_spine.002",
        "DEF-spine.003": "tweak_spine.003",
    }
    assert cmap.root == "torso" and cmap.pivot == "hips" and cmap.rest == ("hips", "chest")
    assert ("thigh_parent.R", "IK_FK", 1.0) in cmap.switches and len(cmap.switches) == 4
    assert cmap.swing_only == ("DEF-f_middle.01.L", "DEF-f_middle.01.R")
    assert cmap.written[0] == "torso" and "tweak_spine.002" in cmap.written
    # A rig with the DEF- bones only (or the controls partly deleted): the error names them.
    with pytest.raises(ValueError, match=r"torso, spine_fk, .*upper_arm_fk\.L.*Generate Rig"):
        rigify_control_map(mapping, list(DEF.values()))
    with pytest.raises(ValueError, match=r"lacks .*: thigh_fk\.R\. Generate") as e:
        rigify_control_map(mapping, [n for n in names if n != "thigh_fk.R"])
    assert "torso" not in str(e.value)


def test_control_targets_carry_the_deform_pose(body):
    """Each control turned to its target moves its deform bone (rigidly attached, other rest
    axes) onto the retarget's frame; the root sits at the pivot; levels follow the hierarchy."""
    rng = np.random.default_rng(3)
    rig = _rigify_like(body.rest_joints(), rng)
    _, mapping = detect_bone_map(rig.names, preset="rigify")
    cmap = rigify_control_map(mapping, rig.names)
    drive = ControlDrive(
        rig,
        cmap.drives,
        cmap.root,
        cmap.pivot,
        cmap.twist,
        depends={"forearm_fk.L": ["hand_fk.R"]},
        swing_only=cmap.swing_only,
    )
    assert drive.controls[0] == "torso" and drive.deforms[0] == "DEF-spine.002"  # head at hips
    r = Retargeter(rig, mapping, body)
    aa = rng.normal(scale=0.5, size=(5, 24, 3))
    transl = rng.normal(scale=0.3, size=(5, 3))
    P = r.from_smpl(aa, transl)
    T = drive.targets(P)
    assert T.shape == (5, len(drive.controls), 4, 4)
    rest = {n: rig.rest[rig.index(n)] for n in rig.names}
    for k, (c, d) in enumerate(zip(drive.controls, drive.deforms)):
        follows = T[:, k] @ np.linalg.inv(rest[c]) @ rest[d]  # the deform bone, rigidly attached
        np.testing.assert_allclose(follows, P[:, rig.index(d)], atol=1e-9)
    # the pose read back from the deform bones is the pose
    aa2, transl2 = r.to_smpl(P)
    np.testing.assert_allclose(axis_angle_to_matrix(aa2), axis_angle_to_matrix(aa), atol=1e-7)
    np.testing.assert_allclose(transl2, transl, atol=1e-9)
    # levels: parents first; a constraint dependency counts like a parent
    level = {drive.controls[k]: i for i, lv in enumerate(drive.levels) for k in lv}
    assert level["torso"] == 0 and level["spine_fk"] == 1 and level["spine_fk.001"] == 2
    assert level["upper_arm_fk.L"] < level["forearm_fk.L"] < level["hand_fk.L"]
    assert level["head"] == level["neck"] + 1
    assert level["forearm_fk.L"] == level["hand_fk.R"] + 1 > level["forearm_fk.R"] + 1
    err, dist = drive.deform_error(P, P)
    assert err.shape == dist.shape == (5, len(drive.measured)) and err.max() < 1e-6


def test_twist_fix_and_deform_error(body):
    rng = np.random.default_rng(4)
    rig = _rigify_like(body.rest_joints(), rng)
    _, mapping = detect_bone_map(rig.names, preset="rigify")
    cmap = rigify_control_map(mapping, rig.names)
    drive = ControlDrive(
        rig, cmap.drives, cmap.root, cmap.pivot, cmap.twist, swing_only=cmap.swing_only
    )
    assert drive.tweaks == ("upper_arm_tweak.L", "thigh_tweak.R", "tweak_spine.001")
    P = Retargeter(rig, mapping, body).from_smpl(rng.normal(scale=0.5, size=(24, 3)), None)
    actual = P.copy()
    theta = np.array([0.7, -1.2, 0.3])
    for d, t in zip(drive.twist_bones, theta):  # the rig left these bones twisted by -theta
        c, s = np.cos(-t), np.sin(-t)
        actual[rig.index(d), :3, :3] = P[rig.index(d), :3, :3] @ np.array(
            [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        )
    got = drive.twist(P, actual)
    # thigh_tweak.R's Y axis points against DEF-thigh.R's: its Y rotation is the opposite
    np.testing.assert_allclose(got, theta * np.array([1.0, -1.0, 1.0]), atol=1e-9)
    err, _ = drive.deform_error(P, actual)
    measured = dict(zip(drive.measured, err))
    assert (
        abs(measured["DEF-upper_arm.L"] - 0.7) < 1e-9 and abs(measured["DEF-thigh.R"] - 1.2) < 1e-9
    )
    # a finger base twisted about its own axis is on target (swing only); bent, it is not
    f = rig.index("DEF-f_middle.01.L")
    actual[f, :3, :3] = P[f, :3, :3] @ np.array([[0, 0, 1.0], [0, 1, 0], [-1.0, 0, 0]])
    assert dict(zip(drive.measured, drive.deform_error(P, actual)[0]))["DEF-f_middle.01.L"] < 1e-9
    assert rotation_angle(np.eye(3), actual[f, :3, :3] @ P[f, :3, :3].T) == pytest.approx(np.pi / 2)


def test_from_smpl_places_deform_bones_under_other_parents(body):
    """DEF-thigh hangs under ORG-spine (not DEF-spine): its head still follows the pelvis."""
    rng = np.random.default_rng(5)
    rig = _rigify_like(body.rest_joints(), rng)
    _, mapping = detect_bone_map(rig.names, preset="rigify")
    r = Retargeter(rig, mapping, body)
    aa = rng.normal(scale=0.5, size=(24, 3))
    P = r.from_smpl(aa, np.array([0.1, 0.2, 0.3]))
    pelvis, thigh = rig.index("DEF-spine"), rig.index("DEF-thigh.L")
    M = P[pelvis] @ np.linalg.inv(rig.rest[pelvis])
    np.testing.assert_allclose(P[thigh, :3, 3], (M @ rig.rest[thigh, :, 3])[:3], atol=1e-9)
    far = rig.index("DEF-toe.L")
    assert np.linalg.norm(P[far, :3, 3] - rig.rest[far, :3, 3]) > 1e-3  # the leg moved along
