"""A generated Rigify rig as the reaction, made by Rigify itself (metarig, then Generate Rig):
the reaction goes onto its FK controls (IK_FK switched to FK on the reaction only), and the
evaluated DEF- bones are measured against the pose the Copilot produced. Also: existing keys
survive Generate, Keyframe keys the controls, the conditioning is never touched, and a metarig
or a Rigify rig without its controls gives an error that names the fix."""

from __future__ import annotations

from pathlib import Path

import pytest
from _harness import run_bpy

pytestmark = [pytest.mark.blender, pytest.mark.slow]

BODY = r'''
import time
import numpy as np
import _scene as S
from mathutils import Matrix
from gnochi_core.body.rotations import axis_angle_to_matrix
from gnochi_core.body.skeleton import JOINT_NAMES
from gnochi_core.rig.control_rig import rotation_angle
from gnochi_core.rig.frames import blender_to_gnochi, nearest_rotation
from gnochi_core.io.posefile import Pose

bridge = S.reset()
sess = importlib.import_module(ADDON + ".session")
rig, meta = S.rigify_rig()
rig.location, rig.rotation_euler = (1.1, 0.4, 0.0), (0.0, 0.0, 2.4)  # facing the conditioning
meta.location = (-3.0, 0.0, 0.0)
SWITCHES = ("upper_arm_parent.L", "upper_arm_parent.R", "thigh_parent.L", "thigh_parent.R")
# The reaction rig is already animated (in IK): Generate must leave those keys alone.
S.pose_rig(rig, {"upper_arm_fk.L": ((1, 0, 0), 0.4), "torso": ((0, 0, 1), 0.2)}, key_frames=(1, 20))
for b in SWITCHES:
    rig.pose.bones[b]["IK_FK"] = 0.0
    rig.pose.bones[b].keyframe_insert('["IK_FK"]', frame=1)
cond = S.build_rig("Mixamo", "mixamo", fbx_style=True)
P = "mixamorig:"
S.pose_rig(cond, {P + "LeftArm": ((0, 0, 1), -0.9), P + "RightForeArm": ((1, 0, 0), 0.6),
                  P + "Spine1": ((1, 0, 0), 0.15), P + "Hips": ((0, 1, 0), 0.3)})
bpy.context.scene.frame_set(5)
cond_before, rig_before = S.snapshot(cond), S.snapshot(rig)
settings, session = bpy.context.scene.gnochi, bpy.context.window_manager.gnochi
settings.conditioning, settings.reaction = cond, rig
assert bridge.bone_map_status(rig) == ("rigify", 24, ""), bridge.bone_map_status(rig)
assert bridge.reaction_status(rig) == ""


def def_errors(pose):
    """{joint: (degrees, cm)}: each mapped DEF- bone's evaluated world frame against the frame
    the bone map asks for (gnochi_core's retarget of the Copilot's pose). The hand joints (the
    middle finger's base, whose twist Rigify takes from the palm) measure the bone axis only."""
    r = bridge.retargeter(rig, ground_scale=session.ground_scale)
    want = r.from_smpl(pose.axis_angle, pose.transl)
    bpy.context.view_layer.update()
    ev = rig.evaluated_get(bpy.context.evaluated_depsgraph_get())
    out = {}
    for j, b in r.mapping.items():
        M = blender_to_gnochi(np.array(ev.matrix_world @ ev.pose.bones[b].matrix))
        R, T = nearest_rotation(M[:3, :3]), want[r.rig.index(b)]
        full = rotation_angle(R, T[:3, :3])
        ang = np.arccos(np.clip(R[:, 1] @ T[:3, 1], -1.0, 1.0)) if j.endswith("_hand") else full
        out[j] = (float(np.degrees(ang)), 100.0 * float(np.linalg.norm(M[:3, 3] - T[:3, 3])),
                  float(np.degrees(full)))
    return out


def readback_errors(pose):
    """(largest joint angle in degrees, hands excluded; transl error in cm): the reaction read
    back from its DEF- bones (the conditioning path) against `pose`."""
    back, _ = bridge.read_pose(rig, bpy.context.evaluated_depsgraph_get(),
                               ground_scale=session.ground_scale)
    keep = [i for i, n in enumerate(JOINT_NAMES) if not n.endswith("_hand")]
    Ra, Rb = axis_angle_to_matrix(back.axis_angle[keep]), axis_angle_to_matrix(pose.axis_angle[keep])
    return (float(np.degrees(rotation_angle(Ra, Rb)).max()),
            100.0 * float(np.abs(back.transl - pose.transl).max()))


def check(pose, what):
    errs = def_errors(pose)
    body = {j: e for j, e in errs.items() if not j.endswith("_hand")}
    deg, cm = max(e[0] for e in body.values()), max(e[1] for e in errs.values())
    hand = max(e[0] for j, e in errs.items() if j.endswith("_hand"))
    hand_full = max(e[2] for j, e in errs.items() if j.endswith("_hand"))  # informative
    rb_deg, rb_cm = readback_errors(pose)
    RESULT[what] = dict(def_deg=deg, def_cm=cm, hand_axis_deg=hand, hand_twist_deg=hand_full,
                        readback_deg=rb_deg,
                        readback_cm=rb_cm, worst=max(body, key=lambda j: body[j][0]))
    assert deg < 2.0 and cm < 1.0 and hand < 2.0, (what, errs)
    assert rb_deg < 2.0 and rb_cm < 1.0, (what, rb_deg, rb_cm)


# 1. Generate: the first candidate on the FK controls, the DEF- bones on the pose
session.samples, session.seed = 3, 1
bpy.ops.ed.undo_push(message="before generate")
t0 = time.perf_counter()
assert bpy.ops.gnochi.generate_reaction('EXEC_DEFAULT', True) == {"FINISHED"}
RESULT["generate_s"] = time.perf_counter() - t0
assert settings.reaction == rig and "deg off" not in session.status, session.status
check(sess.unpack_pose(session.candidates[0].pose_hex), "candidate0")
controls = importlib.import_module(S.ADDON + ".controls")
RESULT["write_error"] = controls.write_error(rig)
assert S.snapshot(cond) == cond_before, "Generate changed the conditioning armature"
assert S.snapshot(rig)["keys"] == rig_before["keys"], "Generate touched the reaction's keys"
assert all(rig.pose.bones[b]["IK_FK"] == 1.0 for b in SWITCHES)
pb = rig.pose.bones
assert pb["torso"].location.length > 0.05  # the placement is on the torso
assert pb["forearm_fk.L"].rotation_quaternion.angle > 1e-3  # the pose is on the FK chain
assert pb["hips"].matrix_basis == Matrix.Identity(4) == pb["chest"].matrix_basis
for t in ("upper_arm_tweak.L", "thigh_tweak.R", "tweak_spine.001"):  # twist: Y only
    e = pb[t].rotation_euler
    assert pb[t].rotation_mode == "ZXY" and abs(e.x) < 1e-5 and abs(e.z) < 1e-5, (t, tuple(e))

# 2. The candidate browser and the latent slider re-pose it the same way
t0 = time.perf_counter()
session.active_candidate = 2
RESULT["show_candidate_ms"] = 1e3 * (time.perf_counter() - t0)
check(sess.unpack_pose(session.candidates[2].pose_hex), "candidate2")
session.candidate_a, session.candidate_b = 0, 2
session.blend_t = 0.4
# the slider's pose: the live decode with the candidates' refine changes carried along
from gnochi_core.copilot.carry import carry_corrections, refine_correction
cp = bridge.copilot()
pose_c = sess.unpack_pose(session.pose_c_hex)
zs = [sess.unpack(session.candidates[i].z_hex, (-1,)) for i in (0, 2)]
z = cp.interpolate(zs[0], zs[1], 0.4)
aa, tr = cp.decode_poses(pose_c, np.stack([z] + zs), fix=session.fix_collisions)
corr = []
for k, i in ((1, 0), (2, 2)):
    stored = sess.unpack_pose(session.candidates[i].pose_hex)
    corr.append(refine_correction(aa[k], tr[k], stored.axis_angle, stored.transl))
aa, tr = carry_corrections(aa[0], tr[0], corr[0], corr[1], 0.4)
aa, tr = aa[None], tr[None]
check(Pose(aa[0], tr[0]), "slider")
assert S.snapshot(cond) == cond_before

# 3. Keyframe keys the controls and the switches; the old keys stay; the keys hold the pose
shown = Pose(aa[0], tr[0])
bpy.context.scene.frame_set(12)
bridge.write_pose(rig, shown, ground_scale=session.ground_scale)  # frame_set re-applied the action
assert bpy.ops.gnochi.keyframe_reaction('EXEC_DEFAULT', True) == {"FINISHED"}
keyed = {fc.data_path for fc in S.fcurves(rig)}
for path in ('pose.bones["torso"].location', 'pose.bones["upper_arm_fk.L"].rotation_quaternion',
             'pose.bones["shoulder.L"].rotation_euler', 'pose.bones["thigh_fk.R"].rotation_quaternion',
             'pose.bones["upper_arm_tweak.L"].rotation_euler', 'pose.bones["hips"].rotation_quaternion',
             'pose.bones["upper_arm_parent.L"]["IK_FK"]', 'pose.bones["thigh_parent.R"]["IK_FK"]'):
    assert path in keyed, (path, sorted(keyed))
assert not any("DEF-" in p or "ORG-" in p or "MCH-" in p for p in keyed), sorted(keyed)
RESULT["keyed_paths"] = len(keyed)
keys = S.snapshot(rig)["keys"]
for path, old in rig_before["keys"].items():  # values kept (auto handles adapt to the new key)
    new = [(k[0], k[3]) for k in keys[path] if k[0][0] != 12.0]
    assert new == [(k[0], k[3]) for k in old] and len(keys[path]) == len(old) + 1, path
bpy.context.scene.frame_set(1)
bpy.context.scene.frame_set(12)
check(shown, "keyed")
assert S.snapshot(cond) == cond_before

# 4. The Rigify rig as the conditioning: only read (pose, switches and keys unchanged)
assert bpy.ops.gnochi.swap_roles('EXEC_DEFAULT', True) == {"FINISHED"}
settings.reaction = None
rig_now = S.snapshot(rig)
props = {b.name: dict(b.items()) for b in rig.pose.bones if len(b.keys())}
assert bpy.ops.gnochi.generate_reaction('EXEC_DEFAULT', True) == {"FINISHED"}
assert settings.reaction.name == "GNOCHI reaction"
assert S.snapshot(rig) == rig_now and props == {b.name: dict(b.items()) for b in rig.pose.bones
                                                if len(b.keys())}

# 5. Undo back to before the first Generate restores the reaction rig's pose and switches
for _ in range(30):
    if "GNOCHI reaction" not in bpy.data.objects and bpy.data.objects["rig"].pose.bones[
            "thigh_parent.L"]["IK_FK"] == 0.0:
        break
    bpy.ops.ed.undo()
rig = bpy.data.objects["rig"]
assert S.snapshot(rig)["keys"] == rig_before["keys"]
assert all(rig.pose.bones[b]["IK_FK"] == 0.0 for b in SWITCHES)


# 6. Errors that name the fix: the metarig, and a generated rig without its FK controls
def call_error():
    try:
        bpy.ops.gnochi.generate_reaction()
    except RuntimeError as e:
        assert "Traceback" not in str(e), e
        return str(e)
    raise AssertionError("generate_reaction did not report an error")


meta = bpy.data.objects["metarig"]
settings = bpy.context.scene.gnochi  # undo replaced the scene's data
settings.conditioning, settings.reaction = bpy.data.objects["Mixamo"], meta
meta_before = S.snapshot(meta)
msg = call_error()
RESULT["metarig_error"] = msg
assert "metarig" in msg and "Generate Rig" in msg, msg
assert "metarig" in bridge.reaction_status(meta)
assert S.snapshot(meta) == meta_before

bpy.context.view_layer.objects.active = rig
bpy.ops.object.mode_set(mode="EDIT")
for name in ("upper_arm_fk.L", "thigh_fk.R", "torso"):
    rig.data.edit_bones.remove(rig.data.edit_bones[name])
bpy.ops.object.mode_set(mode="OBJECT")
settings.reaction = rig
rig_before = S.snapshot(rig)
msg = call_error()
RESULT["missing_controls_error"] = msg
for name in ("upper_arm_fk.L", "thigh_fk.R", "torso", "Generate Rig"):
    assert name in msg, (name, msg)
assert S.snapshot(rig) == rig_before

# A rig with DEF- names but no constraints (an exported deform skeleton) is posed directly.
plain = S.build_rig("DEF only", "rigify", fbx_style=False)
assert bridge.control_plan(plain) is None and bridge.reaction_status(plain) == ""
'''


def test_rigify_reaction_on_fk_controls(installed_user_dir, tmp_path, d_weights):
    res = run_bpy(
        BODY, Path(installed_user_dir["user_dir"]), tmp_path, env={"GNOCHI_WEIGHTS": str(d_weights)}
    )
    print(res)
    for what in ("candidate0", "candidate2", "slider", "keyed"):
        assert res[what]["def_deg"] < 2.0, res[what]
