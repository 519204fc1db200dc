"""Generate reaction on a Mixamo rig built from scratch: placement, candidates, the latent
slider, Keyframe, Swap roles, undo, and the conditioning left bit-identical."""

from __future__ import annotations

from pathlib import Path

import pytest
from _harness import run_bpy

pytestmark = [pytest.mark.blender, pytest.mark.slow]

SETUP = r"""
import time
import numpy as np
import _scene as S

bridge = S.reset()
sess = importlib.import_module(ADDON + ".session")
cond = S.posed_mixamo()
P = "mixamorig:"
before = S.snapshot(cond)
wm = bpy.context.window_manager
session, settings = wm.gnochi, bpy.context.scene.gnochi
"""


def test_generate_slider_keyframe_undo(installed_user_dir, tmp_path, d_weights):
    res = run_bpy(
        SETUP
        + r"""
session.samples, session.seed = 4, 3
# Here the slider runs on the decoder's own latent path (refine off);
# test_slider_carries_the_refine runs it with the refine on
session.exact_refine = False
assert bpy.ops.gnochi.generate_reaction.poll()
bpy.ops.ed.undo_push(message="before generate")
t0 = time.perf_counter()
assert bpy.ops.gnochi.generate_reaction('EXEC_DEFAULT', True) == {"FINISHED"}
RESULT["first_click_s"] = time.perf_counter() - t0
reaction = settings.reaction
assert reaction is not None and reaction.name == "GNOCHI reaction", reaction
assert settings.conditioning == cond
assert S.snapshot(cond) == before, "Generate changed the conditioning armature"

# Placement: the reaction's pelvis within 1.5 m of the conditioning's hips.
d = np.linalg.norm(S.bone_world_head(reaction, "pelvis") - S.bone_world_head(cond, P + "Hips"))
RESULT["distance_m"] = float(d)
assert d < 1.5, d

# Candidates differ.
n = len(session.candidates)
poses = np.array([sess.unpack(c.pose_hex, (75,)) for c in session.candidates])
spread = min(np.abs(poses[i] - poses[j]).max() for i in range(n) for j in range(i + 1, n))
RESULT["n_candidates"], RESULT["min_candidate_spread"] = n, float(spread)
assert n == 4 and spread > 1e-3

# The candidate browser re-poses the reaction; the read-back matches the stored pose.
mapped = [f"{j}" for j in ("pelvis", "left_shoulder", "right_elbow", "spine2", "left_knee")]
session.active_candidate = 2
q2 = S.rotations(reaction, mapped)
back, _ = bridge.read_pose(reaction, bpy.context.evaluated_depsgraph_get(),
                           ground_scale=session.ground_scale)
stored = sess.unpack_pose(session.candidates[2].pose_hex)
RESULT["readback_err"] = float(np.abs(back.axis_angle - stored.axis_angle).max())
assert RESULT["readback_err"] < 1e-4
assert np.abs(back.transl - stored.transl).max() < 1e-4

# Latent slider: small steps give small changes; t = 0 / 1 are candidates A / B.
session.candidate_a, session.candidate_b = 0, 1
session.active_candidate = 0
qa = S.rotations(reaction, mapped)
session.active_candidate = 1
qb = S.rotations(reaction, mapped)
steps, prev, dt = [], None, []
for t in np.linspace(0.0, 1.0, 51):
    t1 = time.perf_counter()
    session.blend_t = float(t)
    dt.append(time.perf_counter() - t1)
    q = S.rotations(reaction, mapped)
    if prev is not None:
        steps.append(float(S.quat_angle(q, prev).max()))
    prev = q
    if t == 0.0:
        RESULT["t0_err"] = float(S.quat_angle(q, qa).max())
RESULT["t1_err"] = float(S.quat_angle(prev, qb).max())
RESULT["max_step_rad"], RESULT["total_rad"] = max(steps), float(sum(steps))
RESULT["slider_update_ms"] = 1e3 * float(np.median(dt[1:-1]))
assert RESULT["t0_err"] < 1e-6 and RESULT["t1_err"] < 1e-6
assert RESULT["max_step_rad"] < 0.15, steps
assert RESULT["total_rad"] > 0.05
assert S.snapshot(cond) == before, "the slider changed the conditioning armature"

# The readout: deferred while the slider moves, then the shown reaction's own numbers.
session.blend_t = 0.4
assert not session.shown_measured and "t = 0.400" in session.shown
t1 = time.perf_counter()
assert sess.measure_shown(bpy.context) and session.shown_measured
RESULT["measure_s"] = time.perf_counter() - t1
cp = bridge.copilot()
z = cp.interpolate(sess.unpack(session.candidates[0].z_hex, (-1,)),
                   sess.unpack(session.candidates[1].z_hex, (-1,)), float(session.blend_t))
want = cp.decode(sess.unpack_pose(session.pose_c_hex), z).diagnostics()
assert abs(session.shown_inter_cm3 - want["inter_cm3"]) < 1e-3
assert abs(session.shown_min_distance_m - want["min_distance_m"]) < 1e-6
assert session.shown_contact == want["contact"]
# Measure candidates fills the browser (and the shown readout).
assert bpy.ops.gnochi.measure_candidates() == {"FINISHED"}
assert all(c.measured for c in session.candidates)
session.active_candidate = 3
assert session.shown_measured and session.shown == "candidate 3"
assert session.shown_inter_cm3 == session.candidates[3].inter_cm3

# A second click (Copilot cached, reaction present): the benchmark figure.
clicks = []
for _ in range(3):
    t0 = time.perf_counter()
    assert bpy.ops.gnochi.generate_reaction() == {"FINISHED"}
    clicks.append(time.perf_counter() - t0)
RESULT["click_s"] = clicks

# Keyframe: keys only when pressed, on the reaction only.
assert not S.fcurves(reaction)
bpy.context.scene.frame_set(7)
assert bpy.ops.gnochi.keyframe_reaction('EXEC_DEFAULT', True) == {"FINISHED"}
keyed = {fc.data_path for fc in S.fcurves(reaction)}
RESULT["keyed_paths"] = len(keyed)
assert 'pose.bones["pelvis"].location' in keyed
assert 'pose.bones["left_elbow"].rotation_quaternion' in keyed
bpy.context.scene.frame_set(5)  # the conditioning is animated: compare at the same frame
assert S.snapshot(cond) == before

# Swap roles, and back.
assert bpy.ops.gnochi.swap_roles('EXEC_DEFAULT', True) == {"FINISHED"}
assert settings.conditioning == reaction and settings.reaction == cond
assert len(session.candidates) == 0
assert bpy.ops.gnochi.swap_roles('EXEC_DEFAULT', True) == {"FINISHED"}
assert settings.conditioning == cond and settings.reaction == reaction

# Undo everything back to before the first Generate: no reaction, conditioning unchanged.
for _ in range(20):
    if "GNOCHI reaction" not in bpy.data.objects:
        break
    bpy.ops.ed.undo()
assert "GNOCHI reaction" not in bpy.data.objects
cond = bpy.data.objects["Mixamo"]
assert bpy.context.scene.gnochi.reaction is None
assert S.snapshot(cond) == before, "undo did not restore the conditioning"
""",
        Path(installed_user_dir["user_dir"]),
        tmp_path,
        env={"GNOCHI_WEIGHTS": str(d_weights)},
    )
    print(res)
    assert res["distance_m"] < 1.5


def test_slider_carries_the_refine(installed_user_dir, tmp_path, d_weights):
    """With the exact refine on (the default), the slider's ends are the refined candidates and
    the steps next to them are no larger than the steps between: the refine's change is carried
    along the slider instead of arriving in its last 1/50."""
    res = run_bpy(
        SETUP
        + r"""
session.samples, session.seed = 4, 3
assert session.exact_refine
assert bpy.ops.gnochi.generate_reaction() == {"FINISHED"}
assert all(c.refined for c in session.candidates)
reaction = settings.reaction
mapped = [j for j in ("pelvis", "left_shoulder", "right_elbow", "spine2", "left_knee",
                      "right_shoulder", "left_elbow", "neck")]
session.candidate_a, session.candidate_b = 0, 1
session.active_candidate = 0
qa = S.rotations(reaction, mapped)
session.active_candidate = 1
qb = S.rotations(reaction, mapped)
steps, prev = [], None
for t in np.linspace(0.0, 1.0, 51):
    session.blend_t = float(t)
    q = S.rotations(reaction, mapped)
    if prev is not None:
        steps.append(float(S.quat_angle(q, prev).max()))
    if t == 0.0:
        RESULT["t0_err"] = float(S.quat_angle(q, qa).max())
    prev = q
RESULT["t1_err"] = float(S.quat_angle(prev, qb).max())
RESULT["steps"] = steps
assert S.snapshot(cond) == before
""",
        Path(installed_user_dir["user_dir"]),
        tmp_path,
        env={"GNOCHI_WEIGHTS": str(d_weights)},
    )
    steps = res["steps"]
    assert res["t0_err"] < 1e-6 and res["t1_err"] < 1e-6, res
    inner = max(steps[1:-1])
    assert max(steps[0], steps[-1]) <= inner + 0.01, steps
    assert max(steps) < 0.15, steps
    print({"end_steps_rad": (steps[0], steps[-1]), "max_inner_step_rad": inner})


def test_undo_restores_an_existing_reaction_pose(installed_user_dir, tmp_path):
    run_bpy(
        SETUP
        + r"""
react = S.build_rig("Other", "mixamo", fbx_style=False, location=(1.0, 0.0, 0.0), roll_seed=5)
S.pose_rig(react, {P + "LeftUpLeg": ((1, 0, 0), 0.4)}, key_frames=(1, 20))
bpy.context.scene.frame_set(5)
settings = bpy.context.scene.gnochi
settings.conditioning, settings.reaction = cond, react
react_before = S.snapshot(react)
bpy.ops.ed.undo_push(message="before generate")
assert bpy.ops.gnochi.generate_reaction('EXEC_DEFAULT', True) == {"FINISHED"}
react = bpy.data.objects["Other"]
assert S.snapshot(react)["pose"] != react_before["pose"]
assert S.snapshot(react)["keys"] == react_before["keys"], "Generate touched existing keys"
bpy.ops.ed.undo()
assert S.snapshot(bpy.data.objects["Other"]) == react_before
assert S.snapshot(bpy.data.objects["Mixamo"]) == before
""",
        Path(installed_user_dir["user_dir"]),
        tmp_path,
    )


def test_generate_from_pose_mode_creates_the_reaction(installed_user_dir, tmp_path):
    run_bpy(
        SETUP
        + r"""
bpy.ops.object.mode_set(mode="POSE")
assert bpy.context.mode == "POSE"
assert bpy.ops.gnochi.generate_reaction('EXEC_DEFAULT', True) == {"FINISHED"}
assert bpy.context.mode == "POSE" and bpy.context.active_object == cond
assert "GNOCHI reaction" in bpy.data.objects
assert bpy.data.objects["GNOCHI reaction"].mode == "OBJECT"
assert S.snapshot(cond) == before
# The reaction is a skinned GNOCHI body in the paper's green.
mesh = bpy.data.objects["GNOCHI reaction mesh"]
assert mesh.parent.name == "GNOCHI reaction" and mesh.modifiers[0].object.name == "GNOCHI reaction"
assert mesh.data.materials[0].diffuse_color[1] > mesh.data.materials[0].diffuse_color[0]
""",
        Path(installed_user_dir["user_dir"]),
        tmp_path,
    )
