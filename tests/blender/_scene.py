"""Helpers the Blender subprocesses import: rigs built from scratch (no fixture files),
exact snapshots of an armature's state, and small pose utilities. Needs bpy."""

from __future__ import annotations

import importlib
import math

import bpy
import numpy as np

ADDON = "bl_ext.user_default.gnochi_copilot"


def reset(empty: bool = True):
    """Factory settings (an empty scene, or Blender's default one) with the add-on re-enabled.
    Returns the add-on's bridge module."""
    bpy.ops.wm.read_factory_settings(use_empty=empty)
    bpy.ops.preferences.addon_enable(module=ADDON)  # factory settings reset the add-ons
    return importlib.import_module(ADDON + ".bridge")


# A Mixamo-like T-pose in centimetres, Y up, facing +Z, left = +X (as in a Mixamo FBX before
# Blender's import turns it Z up): about 1.78 m tall, longer limbs than the open body.
_MIXAMO_LEFT_AND_MID = {
    "Hips": (0.0, 99.0, 1.0),
    "Spine": (0.0, 109.0, 0.0),
    "Spine1": (0.0, 121.0, -0.5),
    "Spine2": (0.0, 135.0, -1.0),
    "Neck": (0.0, 150.0, -1.0),
    "Head": (0.0, 160.0, 2.0),
    "HeadTop_End": (0.0, 178.0, 3.0),
    "LeftShoulder": (6.0, 143.0, -1.0),
    "LeftArm": (18.0, 143.0, -2.0),
    "LeftForeArm": (45.0, 143.0, -3.0),
    "LeftHand": (71.0, 143.0, -2.0),
    "LeftHandMiddle1": (80.0, 143.0, -2.0),
    "LeftHandMiddle4": (88.0, 143.0, -2.0),
    "LeftUpLeg": (9.0, 93.0, 0.0),
    "LeftLeg": (9.5, 52.0, 0.0),
    "LeftFoot": (9.5, 9.0, -3.0),
    "LeftToeBase": (9.5, 1.5, 10.0),
    "LeftToe_End": (9.5, 1.5, 18.0),
}
_MIXAMO_PARENT = {
    "Hips": None,
    "Spine": "Hips",
    "Spine1": "Spine",
    "Spine2": "Spine1",
    "Neck": "Spine2",
    "Head": "Neck",
    "HeadTop_End": "Head",
    "Shoulder": "Spine2",
    "Arm": "Shoulder",
    "ForeArm": "Arm",
    "Hand": "ForeArm",
    "HandMiddle1": "Hand",
    "HandMiddle4": "HandMiddle1",
    "UpLeg": "Hips",
    "Leg": "UpLeg",
    "Foot": "Leg",
    "ToeBase": "Foot",
    "Toe_End": "ToeBase",
}

#: Other presets' names for the Mixamo bones (None: that rig has no such bone).
RENAME = {
    "rigify": {
        "Hips": "DEF-spine",
        "Spine": "DEF-spine.001",
        "Spine1": "DEF-spine.002",
        "Spine2": "DEF-spine.003",
        "Neck": "DEF-spine.004",
        "Head": "DEF-spine.006",
        "HeadTop_End": None,
        "{s}Shoulder": "DEF-shoulder.{S}",
        "{s}Arm": "DEF-upper_arm.{S}",
        "{s}ForeArm": "DEF-forearm.{S}",
        "{s}Hand": "DEF-hand.{S}",
        "{s}HandMiddle1": "DEF-f_middle.01.{S}",
        "{s}HandMiddle4": None,
        "{s}UpLeg": "DEF-thigh.{S}",
        "{s}Leg": "DEF-shin.{S}",
        "{s}Foot": "DEF-foot.{S}",
        "{s}ToeBase": "DEF-toe.{S}",
        "{s}Toe_End": None,
    },
    "mpfb": {
        "Hips": "root",
        "Spine": "spine04",
        "Spine1": "spine02",
        "Spine2": "spine01",
        "Neck": "neck01",
        "Head": "head",
        "HeadTop_End": None,
        "{s}Shoulder": "clavicle.{S}",
        "{s}Arm": "upperarm01.{S}",
        "{s}ForeArm": "lowerarm01.{S}",
        "{s}Hand": "wrist.{S}",
        "{s}HandMiddle1": "finger3-1.{S}",
        "{s}HandMiddle4": None,
        "{s}UpLeg": "upperleg01.{S}",
        "{s}Leg": "lowerleg01.{S}",
        "{s}Foot": "foot.{S}",
        "{s}ToeBase": "toe1-1.{S}",
        "{s}Toe_End": None,
    },
    "cmu": {
        "Hips": "Hips",
        "Spine": "LowerBack",
        "Spine1": "Spine",
        "Spine2": "Spine1",
        "Neck": "Neck1",
        "Head": "Head",
        "HeadTop_End": None,
        "{s}Shoulder": "{s}Shoulder",
        "{s}Arm": "{s}Arm",
        "{s}ForeArm": "{s}ForeArm",
        "{s}Hand": "{s}Hand",
        "{s}HandMiddle1": "{s}FingerBase",
        "{s}HandMiddle4": None,
        "{s}UpLeg": "{s}UpLeg",
        "{s}Leg": "{s}Leg",
        "{s}Foot": "{s}Foot",
        "{s}ToeBase": "{s}ToeBase",
        "{s}Toe_End": None,
    },
    "smplx": {
        "Hips": "pelvis",
        "Spine": "spine1",
        "Spine1": "spine2",
        "Spine2": "spine3",
        "Neck": "neck",
        "Head": "head",
        "HeadTop_End": None,
        "{s}Shoulder": "{l}_collar",
        "{s}Arm": "{l}_shoulder",
        "{s}ForeArm": "{l}_elbow",
        "{s}Hand": "{l}_wrist",
        "{s}HandMiddle1": "{l}_middle1",
        "{s}HandMiddle4": None,
        "{s}UpLeg": "{l}_hip",
        "{s}Leg": "{l}_knee",
        "{s}Foot": "{l}_ankle",
        "{s}ToeBase": "{l}_foot",
        "{s}Toe_End": None,
    },
}
SIDES = {"Left": {"S": "L", "l": "left"}, "Right": {"S": "R", "l": "right"}}


def mixamo_layout() -> tuple[dict, dict]:
    """({bone: head (cm, Y up)}, {bone: parent}) with Mixamo's names (no namespace)."""
    heads, parents = {}, {}
    for name, p in _MIXAMO_LEFT_AND_MID.items():
        if name.startswith("Left"):
            base = name[len("Left") :]
            for side, sx in (("Left", 1.0), ("Right", -1.0)):
                heads[side + base] = (sx * p[0], p[1], p[2])
                par = _MIXAMO_PARENT[base]
                parents[side + base] = par if par in _MIXAMO_LEFT_AND_MID else side + par
        else:
            heads[name] = p
            parents[name] = _MIXAMO_PARENT[name]
    return heads, parents


def _renamed(preset: str | None, name: str) -> str | None:
    if preset in (None, "mixamo"):
        return name
    table = RENAME[preset]
    for side, tok in SIDES.items():
        if name.startswith(side):
            new = table.get("{s}" + name[len(side) :])
            return None if new is None else new.format(s=side, **tok)
    return table.get(name)


def build_rig(
    name: str,
    preset: str | None = "mixamo",
    *,
    prefix: str = "mixamorig:",
    fbx_style: bool = True,
    location=(0.0, 0.0, 0.0),
    drop=(),
    roll_seed: int = 0,
):
    """An armature with the Mixamo-like layout, bone names of `preset`, built from scratch.

    fbx_style: as Blender imports a Mixamo FBX (bones in cm, Y up inside the armature; the
    object rotated +90 deg about X and scaled 0.01). Otherwise bones are in metres, Z up.
    drop: bone names (after renaming) to leave out. Bone rolls are random (rest-pose aware
    retargeting must not care). Returns the armature object (active, Object mode).
    """
    heads, parents = mixamo_layout()
    rng = np.random.default_rng(roll_seed)
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    kids: dict[str, list[str]] = {}
    for b, p in parents.items():
        if p:
            kids.setdefault(p, []).append(b)
    made = {}

    def pos(b):
        x, y, z = heads[b]
        return (x, y, z) if fbx_style else (x / 100.0, -z / 100.0, y / 100.0)

    for b in heads:
        new = _renamed(preset, b)
        if new is None:
            continue
        new = (prefix if preset == "mixamo" else "") + new
        if new in drop:
            continue
        eb = arm.edit_bones.new(new)
        eb.head = pos(b)
        ch = kids.get(b)
        if ch:
            eb.tail = pos(ch[0])
        else:
            h = np.array(pos(b))
            d = h - np.array(pos(parents[b]))
            eb.tail = tuple(h + 0.3 * d)
        eb.roll = float(rng.uniform(-math.pi, math.pi))
        made[b] = eb
    for b, eb in made.items():
        p = parents[b]
        while p is not None and p not in made:
            p = parents[p]
        if p is not None:
            eb.parent = made[p]
    bpy.ops.object.mode_set(mode="OBJECT")
    if fbx_style:
        obj.rotation_euler = (math.pi / 2, 0.0, 0.0)
        obj.scale = (0.01, 0.01, 0.01)
    obj.location = location
    bpy.context.view_layer.update()
    return obj


def rigify_rig():
    """A generated Rigify human, made by Rigify itself (Blender's bundled add-on): its human
    metarig, then Generate Rig. Returns (generated rig, metarig); Object mode."""
    bpy.ops.preferences.addon_enable(module="rigify")
    if bpy.context.active_object is not None and bpy.context.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    bpy.ops.object.armature_human_metarig_add()
    meta = bpy.context.active_object
    assert bpy.ops.pose.rigify_generate() == {"FINISHED"}
    rig = meta.data.rigify_target_rig
    if bpy.context.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    bpy.context.view_layer.update()
    return rig, meta


def pose_rig(obj, names_angles: dict, key_frames=()):
    """Set pose-bone rotations {bone: (axis (3,), angle)} (quaternion mode); key them at
    `key_frames` (each frame scales the angles by (1 + 0.05 * i))."""
    from mathutils import Quaternion

    for i, f in enumerate(key_frames or (None,)):
        for b, (axis, ang) in names_angles.items():
            pb = obj.pose.bones[b]
            pb.rotation_mode = "QUATERNION"
            pb.rotation_quaternion = Quaternion(axis, ang * (1 + 0.05 * i))
            if f is not None:
                pb.keyframe_insert("rotation_quaternion", frame=f)
    bpy.context.view_layer.update()


def snapshot(obj) -> dict:
    """Everything about an armature that GNOCHI must not change, as exact Python values."""
    out = {
        "matrix_world": [list(r) for r in obj.matrix_world],
        "bones": {b.name: [list(r) for r in b.matrix_local] for b in obj.data.bones},
        "pose": {},
        "keys": {},
    }
    for pb in obj.pose.bones:
        out["pose"][pb.name] = (
            tuple(pb.location),
            tuple(pb.rotation_quaternion),
            tuple(pb.rotation_euler),
            tuple(pb.rotation_axis_angle),
            tuple(pb.scale),
            pb.rotation_mode,
        )
    ad = obj.animation_data
    if ad and ad.action:
        for fc in fcurves(obj):
            out["keys"][f"{fc.data_path}[{fc.array_index}]"] = [
                (tuple(k.co), tuple(k.handle_left), tuple(k.handle_right), k.interpolation)
                for k in fc.keyframe_points
            ]
    return out


def fcurves(obj) -> list:
    ad = obj.animation_data
    if not ad or not ad.action:
        return []
    from bpy_extras import anim_utils

    slot = getattr(ad, "action_slot", None)
    if slot is not None and hasattr(anim_utils, "action_get_channelbag_for_slot"):
        bag = anim_utils.action_get_channelbag_for_slot(ad.action, slot)
        return list(bag.fcurves) if bag else []
    return list(ad.action.fcurves)


def rotations(obj, names) -> np.ndarray:
    """(N, 4) quaternions (w, x, y, z) of these pose bones' matrix_basis."""
    return np.array([tuple(obj.pose.bones[n].matrix_basis.to_quaternion()) for n in names])


def quat_angle(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Angle (radians) between unit quaternions, row-wise."""
    q1, q2 = np.asarray(q1, float), np.asarray(q2, float)
    q2 = np.where(np.sum(q1 * q2, axis=-1, keepdims=True) < 0, -q2, q2)
    chord = np.linalg.norm(q1 - q2, axis=-1)  # accurate for small angles (arccos is not)
    return 4.0 * np.arcsin(np.clip(chord / 2.0, 0.0, 1.0))


def bone_world_head(obj, name: str) -> np.ndarray:
    bpy.context.view_layer.update()
    pb = obj.pose.bones[name]
    return np.array(obj.matrix_world @ pb.head)


def posed_mixamo(turn_hips: bool = True):
    """The add-on tests' conditioning: a Mixamo rig (FBX-style) at (0.3, -0.2, 0), arms and
    spine posed (and the hips turned) and keyed at frames 1 and 10, the scene at frame 5, the
    rig active and selected. Returns the rig."""
    cond = build_rig("Mixamo", "mixamo", fbx_style=True, location=(0.3, -0.2, 0.0))
    p = "mixamorig:"
    angles = {
        p + "LeftArm": ((0, 0, 1), -0.9),
        p + "RightArm": ((0, 0, 1), 0.7),
        p + "LeftForeArm": ((1, 0, 0), 0.6),
        p + "Spine1": ((1, 0, 0), 0.15),
    }
    if turn_hips:
        angles[p + "Hips"] = ((0, 1, 0), 0.3)
    pose_rig(cond, angles, key_frames=(1, 10))
    bpy.context.scene.frame_set(5)
    bpy.context.view_layer.objects.active = cond
    cond.select_set(True)
    return cond


def region_distance(cp, pose_r, pose_c, c_region: str, r_region: str) -> float:
    """A touch target's distance (m) as the touch refine measures it: R's region vertices to
    the surface of C's region. cp: the add-on's Copilot."""
    from gnochi_core.synth.contacts import region_faces, surface_distance

    faces, reg = np.asarray(cp.body.faces), cp.regions
    vc = cp.body.forward(pose_c.axis_angle, pose_c.transl).vertices
    vr = cp.body.forward(pose_r.axis_angle, pose_r.transl).vertices
    return float(surface_distance(vr[reg[r_region]], vc[faces[region_faces(faces, reg[c_region])]]))
