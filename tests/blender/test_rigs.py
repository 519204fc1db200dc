"""Rigs animators use, built from scratch: bone-map auto-detection, Z up and object scale,
rest-pose-aware round trips, and Generate with each rig as the conditioning."""

from __future__ import annotations

from pathlib import Path

import pytest
from _harness import run_bpy

pytestmark = [pytest.mark.blender, pytest.mark.slow]


def test_presets_round_trip_and_generate(installed_user_dir, tmp_path):
    res = run_bpy(
        r"""
import math
import numpy as np
import _scene as S
from gnochi_core.io.posefile import Pose

CASES = [  # (preset built, detected preset, build options)
    ("mixamo", "mixamo", dict(fbx_style=True)),                 # FBX import: cm, rotated, 0.01
    ("mixamo", "mixamo", dict(fbx_style=False, prefix="")),     # Mixamo BVH / no namespace
    ("mixamo", "mixamo", dict(fbx_style=True, prefix="mixamorig1:")),
    ("rigify", "rigify", dict(fbx_style=False)),
    ("mpfb", "mpfb", dict(fbx_style=False)),
    ("cmu", "cmu", dict(fbx_style=False)),                      # Blender's BVH import of CMU
    ("smplx", "smplx", dict(fbx_style=False)),
]
out = {}
rng = np.random.default_rng(0)
for k, (built, expect, kw) in enumerate(CASES):
    bridge = S.reset()
    rig = S.build_rig(f"rig{k}", built, roll_seed=k, location=(0.5, 1.0, 0.0), **kw)
    rig.rotation_euler[2] += 0.7  # not facing -Y
    bpy.context.view_layer.update()
    preset, n, err = bridge.bone_map_status(rig)
    assert preset == expect and n == 24 and not err, (built, preset, n, err)
    # Round trip through the rig: SMPL pose -> rig bones -> SMPL pose.
    aa = 0.3 * rng.standard_normal((24, 3))
    want = Pose(aa, np.array([0.2, 0.05, -0.1]))
    bridge.write_pose(rig, want)
    dg = bpy.context.evaluated_depsgraph_get()
    got, r = bridge.read_pose(rig, dg)
    err_rot = float(np.abs(got.axis_angle - want.axis_angle).max())
    err_t = float(np.abs(got.transl - want.transl).max())
    assert err_rot < 1e-4 and err_t < 1e-4, (built, kw, err_rot, err_t)
    # Generate with this rig as the conditioning.
    for pb in rig.pose.bones:
        pb.matrix_basis.identity()
    bpy.context.view_layer.objects.active = rig
    assert bpy.ops.gnochi.generate_reaction() == {"FINISHED"}
    reaction = bpy.context.scene.gnochi.reaction
    hips = bridge.retargeter(rig).mapping["pelvis"]
    d = float(np.linalg.norm(S.bone_world_head(reaction, "pelvis") - S.bone_world_head(rig, hips)))
    assert d < 1.5, (built, d)
    out[f"{built}{k}"] = dict(scale=r.scale, err_rot=err_rot, err_t=err_t, distance=d)

# The add-on's own body as the conditioning (Add GNOCHI body), and a 2x tall rig.
bridge = S.reset()
assert bpy.ops.gnochi.add_body() == {"FINISHED"}
body = bpy.context.active_object
from gnochi_core.body.skeleton import JOINT_NAMES
assert body.type == "ARMATURE" and {b.name for b in body.data.bones} == set(JOINT_NAMES)
mesh = [c for c in body.children if c.type == "MESH"][0]
assert len(mesh.data.vertices) == 13718 and len(mesh.vertex_groups) == 24
height = max(v.co.z for v in mesh.data.vertices) - min(v.co.z for v in mesh.data.vertices)
assert 1.5 < height < 1.8, height
assert bridge.bone_map_status(body)[0] == "smpl"
assert bpy.ops.gnochi.generate_reaction() == {"FINISHED"}

giant = S.build_rig("giant", "mixamo", fbx_style=True, location=(3.0, 0.0, 0.0))
giant.scale = (0.02, 0.02, 0.02)
bpy.context.view_layer.update()
bpy.context.scene.gnochi.conditioning = giant
bpy.context.scene.gnochi.reaction = None
assert bpy.ops.gnochi.generate_reaction() == {"FINISHED"}
r = bridge.retargeter(giant)
out["giant_scale"] = r.scale
assert 0.4 < r.scale < 0.5, r.scale  # our legs / the giant's
reaction = bpy.context.scene.gnochi.reaction
d = float(np.linalg.norm(S.bone_world_head(reaction, "pelvis")
                         - S.bone_world_head(giant, "mixamorig:Hips")))
out["giant_distance"] = d
assert d < 3.0, d  # placement scales with the character
RESULT.update(out)
""",
        Path(installed_user_dir["user_dir"]),
        tmp_path,
    )
    print(res)
