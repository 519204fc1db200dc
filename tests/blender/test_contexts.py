"""Wrong contexts give a reported error (or a false poll with its reason), never a traceback
or a crash, and change nothing; the panels draw in every state."""

from __future__ import annotations

from pathlib import Path

import pytest
from _harness import run_bpy

pytestmark = pytest.mark.blender

COMMON = r'''
import numpy as np
import _scene as S

panels = importlib.import_module(ADDON + ".panels")
OPS = ("generate_reaction", "keyframe_reaction", "swap_roles", "add_body")


fresh = S.reset


def polls():
    return {op: getattr(bpy.ops.gnochi, op).poll() for op in OPS}


def call_error(op="generate_reaction"):
    """Run an operator that must fail; return Blender's error text (never a traceback)."""
    try:
        getattr(bpy.ops.gnochi, op)()
    except RuntimeError as e:
        msg = str(e)
        assert "Traceback" not in msg, msg
        return msg
    raise AssertionError(f"gnochi.{op} did not report an error")


class Layout:
    """Records what a panel draws (text of labels, operators, props)."""
    def __init__(self, log):
        self.log, self.alert, self.scale_y = log, False, 1.0
    def _child(self, *a, **k):
        child = Layout(self.log)
        child.alert = self.alert  # as in Blender, sub-layouts inherit alert
        return child
    row = column = box = split = _child
    def label(self, text="", **k):
        self.log.append(("label", text, self.alert))
    def prop(self, data, attr, **k):
        getattr(data, attr)  # the property must exist
        self.log.append(("prop", attr, self.alert))
    def operator(self, idname, **k):
        self.log.append(("operator", idname, self.alert))
    def template_list(self, *a, **k):
        self.log.append(("list", a[0], self.alert))
    def separator(self, **k):
        pass


def draw_panels():
    log = []
    ctx = bpy.context
    for cls in (panels.GNOCHI_PT_main, panels.GNOCHI_PT_candidates):
        if cls.poll(ctx) if hasattr(cls, "poll") else True:
            fake = type("P", (), {})()
            fake.layout = Layout(log)
            cls.draw(fake, ctx)
    return log
'''


def test_wrong_contexts(installed_user_dir, tmp_path):
    run_bpy(
        COMMON
        + r"""
# 1. An empty scene: only Add GNOCHI body can run.
fresh()
assert polls() == {"generate_reaction": False, "keyframe_reaction": False,
                   "swap_roles": False, "add_body": True}, polls()
msg = call_error()
assert "Select the conditioning armature" in msg, msg
assert "No armature selected" in [t for k, t, _ in draw_panels() if k == "label"]

# 2. The default scene, a mesh selected (no armature anywhere).
fresh(empty=False)
cube = bpy.data.objects["Cube"]
bpy.context.view_layer.objects.active = cube
cube.select_set(True)
assert not bpy.ops.gnochi.generate_reaction.poll()
assert "Select the conditioning armature" in call_error()
assert not bpy.ops.gnochi.keyframe_reaction.poll()
assert "Generate reaction first" in call_error("keyframe_reaction")
assert not bpy.ops.gnochi.swap_roles.poll()
n_objects = len(bpy.data.objects)

# 3. An unmapped rig: Generate reports the missing bones; nothing is created.
arm = bpy.data.armatures.new("Bones")
rig = bpy.data.objects.new("Bones", arm)
bpy.context.scene.collection.objects.link(rig)
bpy.context.view_layer.objects.active = rig
bpy.ops.object.mode_set(mode="EDIT")
for i, name in enumerate(("root", "thing", "other")):
    eb = arm.edit_bones.new(name)
    eb.head, eb.tail = (0, 0, i), (0, 0, i + 1)
bpy.ops.object.mode_set(mode="OBJECT")
assert bpy.ops.gnochi.generate_reaction.poll()
msg = call_error()
assert "no bone-map preset fits" in msg and "left_elbow" in msg, msg
assert len(bpy.data.objects) == n_objects + 1  # the rig itself; no reaction was created
assert bpy.context.scene.gnochi.reaction is None
alerts = [t for k, t, alert in draw_panels() if k == "label" and alert]
assert any("bones missing" in t for t in alerts), alerts
assert "left_elbow" in " ".join(alerts)

# 4. A Mixamo rig without its left forearm: the message names the bone to add.
fresh()
cond = S.build_rig("Mixamo", "mixamo", drop=("mixamorig:LeftForeArm",))
msg = call_error()
assert "left_elbow" in msg and "LeftForeArm" in msg, msg

# 5. A forced preset that does not fit, edit mode, one rig in both roles, bad scale.
fresh()
cond = S.build_rig("Mixamo", "mixamo", fbx_style=False)
cond.gnochi.bone_map = "rigify"
msg = call_error()
assert "rigify" in msg and "DEF-" in msg, msg
cond.gnochi.bone_map = "AUTO"
bpy.ops.object.mode_set(mode="EDIT")
assert not bpy.ops.gnochi.generate_reaction.poll()
assert "Object or Pose mode" in call_error()
bpy.ops.object.mode_set(mode="OBJECT")
bpy.context.scene.gnochi.reaction = cond
assert not bpy.ops.gnochi.generate_reaction.poll()  # the active rig is now the reaction
bpy.context.scene.gnochi.conditioning = cond
assert "must differ" in call_error()
bpy.context.scene.gnochi.reaction = None
cond.scale = (1.0, 2.0, 1.0)
assert "non-uniform" in call_error()
cond.scale = (1.0, 1.0, 1.0)

# 6. An unmapped reaction: reported before anything is generated or written.
other = bpy.data.objects.new("Stick", bpy.data.armatures.new("Stick"))
bpy.context.scene.collection.objects.link(other)
bpy.context.view_layer.objects.active = other
bpy.ops.object.mode_set(mode="EDIT")
eb = other.data.edit_bones.new("stick")
eb.head, eb.tail = (0, 0, 0), (0, 0, 1)
bpy.ops.object.mode_set(mode="OBJECT")
bpy.context.scene.gnochi.reaction = other
before = S.snapshot(other)
assert "no bone-map preset fits" in call_error()
assert S.snapshot(other) == before
assert len(bpy.context.window_manager.gnochi.candidates) == 0

# 7. Missing weights: a reported error naming the fix, not a traceback.
bpy.context.scene.gnochi.reaction = None
b = importlib.import_module(ADDON + ".bridge")
saved, b._cache["copilot"] = b._cache["copilot"], None
import gnochi_core.copilot.copilot as C
real_from_files = C.Copilot.from_files
def _missing(*a, **k):
    raise FileNotFoundError("no shipped weights: reinstall the GNOCHI extension")
C.Copilot.from_files = staticmethod(_missing)
assert "no shipped weights" in call_error()
C.Copilot.from_files = real_from_files
b._cache["copilot"] = saved
assert "GNOCHI reaction" not in bpy.data.objects

# 8. After a successful Generate the panels draw the candidates, slider and readout.
assert bpy.ops.gnochi.generate_reaction() == {"FINISHED"}
drawn = draw_panels()
assert ("list", "GNOCHI_UL_candidates", False) in drawn
assert ("prop", "blend_t", False) in drawn
assert any(k == "label" and t.startswith("Inter:") for k, t, _ in drawn)
""",
        Path(installed_user_dir["user_dir"]),
        tmp_path,
    )
