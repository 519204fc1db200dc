"""The bpy <-> numpy bridge: bpy data <-> numpy, then gnochi_core.

Everything here is conversion. Bone frames are read as ``object.matrix_world @ bone matrix``
(world space, so both characters share one frame), their object scale is removed, and Blender's
Z-up world becomes our Y-up frame (`convert`). The pose math (bone maps, rest-pose-aware
retargeting, world-to-basis) is `gnochi_core.rig`; generation is `gnochi_core.copilot.copilot`.
Writing goes back through ``pose_bone.matrix_basis``, or, on a generated Rigify rig, onto its
controls (`controls`).

The conditioning armature is only ever read, from the evaluated depsgraph (so constraints, IK
and drivers count). Caches (the Copilot, retargeters, bone-map status, and the control plans
and write errors in `controls`) are per session and keyed by everything they depend on.
"""

from __future__ import annotations

import bpy
import numpy as np
from mathutils import Matrix

from gnochi_core.body.skeleton import JOINT_NAMES
from gnochi_core.pose import Pose
from gnochi_core.rig.bone_maps import PRESET_DESCRIPTIONS, detect_bone_map
from gnochi_core.rig.frames import gnochi_to_blender
from gnochi_core.rig.retarget import Retargeter
from gnochi_core.rig.skeleton import Rig, smpl_rig, world_to_basis

from . import controls
from .controls import ControlPlan
from .convert import matrices, to_ours, uniform_scale

__all__ = [
    "REACTION_NAME",
    "BODY_NAME",
    "REACTION_COLOR",
    "BODY_COLOR",
    "copilot",
    "body",
    "clear_caches",
    "rig_of",
    "bone_map_of",
    "bone_map_status",
    "preset_label",
    "retargeter",
    "read_pose",
    "write_pose",
    "keyframe_pose",
    "control_plan",
    "check_reaction",
    "reaction_status",
    "add_gnochi_body",
]

REACTION_NAME = "GNOCHI reaction"
BODY_NAME = "GNOCHI body"
_cache: dict = {"copilot": None, "body": None, "retargeters": {}, "maps": {}}


# ------------------------------------------------------------------------ core objects
def copilot():
    """The session's Copilot, loaded on first use: the open body and the weights folder of
    $GNOCHI_WEIGHTS (else the shipped one), variant e (label-conditioned: the Interaction
    menu's labels) when the folder holds cvae_e.npz, else d (`models.loader.default_variant`).

    Raises FileNotFoundError / ValueError naming the fix (missing or stale weights)."""
    if _cache["copilot"] is None:
        try:
            from gnochi_core.copilot.copilot import Copilot
        except ImportError as e:
            raise FileNotFoundError(
                f"the bundled gnochi_core is incomplete ({e}); reinstall the GNOCHI extension"
            ) from e
        _cache["copilot"] = Copilot.from_files()  # variant None: e or d, from the folder
    return _cache["copilot"]


def body():
    """The open body (no weights needed): the Copilot's body once it is loaded."""
    if _cache["copilot"] is not None:
        return _cache["copilot"].body
    if _cache["body"] is None:
        from gnochi_core.body.model import Body
        from gnochi_core.body.registry import load_body_data

        _cache["body"] = Body(load_body_data("open"))
    return _cache["body"]


def clear_caches() -> None:
    _cache.update(copilot=None, body=None, retargeters={}, maps={})
    controls.clear_caches()


# ------------------------------------------------------------------- bpy <-> numpy
def _fingerprint(obj, rest_local: np.ndarray, matrix_world: np.ndarray) -> tuple:
    names = tuple(b.name for b in obj.data.bones)
    return (
        obj.name,
        names,
        rest_local.astype(np.float32).tobytes(),
        matrix_world.astype(np.float32).tobytes(),
        getattr(obj.gnochi, "bone_map", "AUTO"),
    )


def _parent_indices(obj) -> np.ndarray:
    index = {b.name: i for i, b in enumerate(obj.data.bones)}
    return np.array(
        [index[b.parent.name] if b.parent else -1 for b in obj.data.bones], dtype=np.int64
    )


def rig_of(obj, matrix_world: np.ndarray | None = None) -> Rig:
    """The armature's rest skeleton as a bpy-free `Rig` (our frame, world space, metres)."""
    if obj is None or obj.type != "ARMATURE":
        raise ValueError("expected an armature object")
    if len(obj.data.bones) == 0:
        raise ValueError(f"armature {obj.name!r} has no bones")
    mw = np.array(obj.matrix_world, dtype=np.float64) if matrix_world is None else matrix_world
    uniform_scale(obj, mw)
    rest = to_ours(mw @ matrices(obj.data.bones, "matrix_local"))
    return Rig(tuple(b.name for b in obj.data.bones), _parent_indices(obj), rest, name=obj.name)


def bone_map_of(obj, rig: Rig | None = None) -> tuple[str, dict]:
    """(preset, {smpl_joint: bone}) for an armature: its Object.gnochi preset, or detected.

    Raises ValueError listing the missing bones when no preset fits."""
    rig = rig_of(obj) if rig is None else rig
    preset = getattr(obj.gnochi, "bone_map", "AUTO")
    return detect_bone_map(rig.names, rig.parent_names(), None if preset == "AUTO" else preset)


def bone_map_status(obj) -> tuple[str | None, int, str]:
    """(preset or None, joints mapped, error text) for the panel; cached per rig state."""
    if obj is None or obj.type != "ARMATURE":
        return None, 0, "not an armature"
    key = (
        obj.name,
        tuple(b.name for b in obj.data.bones),
        tuple(b.parent.name if b.parent else "" for b in obj.data.bones),
        getattr(obj.gnochi, "bone_map", "AUTO"),
    )
    hit = _cache["maps"].get(key)
    if hit is None:
        parents = {b.name: b.parent.name for b in obj.data.bones if b.parent}
        preset = key[3]
        try:
            name, mapping = detect_bone_map(key[1], parents, None if preset == "AUTO" else preset)
            hit = (name, len(mapping), "")
        except ValueError as e:
            hit = (None, 0, str(e))
        if len(_cache["maps"]) > 64:
            _cache["maps"].clear()
        _cache["maps"][key] = hit
    return hit


def preset_label(preset: str | None) -> str:
    return PRESET_DESCRIPTIONS.get(preset, preset or "")


def retargeter(obj, *, ground_scale: float | None = None, evaluated=None) -> Retargeter:
    """A cached `Retargeter` for this armature's current rest pose, placement and bone map."""
    src = obj if evaluated is None else evaluated
    mw = np.array(src.matrix_world, dtype=np.float64)
    rest_local = matrices(obj.data.bones, "matrix_local")
    key = _fingerprint(obj, rest_local, mw) + (ground_scale,)
    hit = _cache["retargeters"].get(key)
    if hit is None:
        rig = rig_of(obj, mw)
        _, mapping = bone_map_of(obj, rig)
        hit = Retargeter(rig, mapping, body(), ground_scale=ground_scale)
        if len(_cache["retargeters"]) > 16:
            _cache["retargeters"].clear()
        _cache["retargeters"][key] = hit
    return hit


def read_pose(obj, depsgraph, *, ground_scale: float | None = None) -> tuple[Pose, Retargeter]:
    """The armature's evaluated pose as an SMPL `Pose` in our world frame, and its retargeter.

    ground_scale: the horizontal scale shared with the other character (None: this rig's own
    leg-length ratio, as for the conditioning). Reads the evaluated copy only: the armature
    itself is never written."""
    ev = obj.evaluated_get(depsgraph)
    r = retargeter(obj, ground_scale=ground_scale, evaluated=ev)
    mw = np.array(ev.matrix_world, dtype=np.float64)
    pose_world = to_ours(mw @ matrices(ev.pose.bones, "matrix"))
    aa, transl = r.to_smpl(pose_world)
    return Pose(aa, transl), r


def _written_bones(r: Retargeter) -> list[int]:
    """Mapped bones and their ancestors: the bones the retarget result fixes."""
    out: set[int] = set()
    for b in r.bone[r.mapped]:
        b = int(b)
        while b >= 0 and b not in out:
            out.add(b)
            b = int(r.rig.parents[b])
    return sorted(out)


def write_pose(obj, pose: Pose, *, ground_scale: float | None = None) -> list[str]:
    """Pose the armature like `pose` (our world frame) through its bone map; returns the names
    of the bones written. Only matrix_basis of mapped bones (and their ancestors) changes, or, on
    a generated Rigify rig, of its controls (and its IK_FK switches, see `control_plan`);
    keyframes are never touched."""
    r = retargeter(obj, ground_scale=ground_scale)
    plan = control_plan(obj, r)
    if plan is not None:
        return controls.write_controls(obj, r, plan, pose)
    controls.forget_write_error(obj)
    scale = uniform_scale(obj, np.array(obj.matrix_world, dtype=np.float64))
    basis = world_to_basis(r.rig, r.from_smpl(pose.axis_angle, pose.transl))
    basis[..., :3, 3] /= scale  # bone-local translations in the armature's own unit
    pelvis = int(r.bone[0])
    bones = obj.pose.bones
    names = []
    for b in _written_bones(r):
        if b != pelvis:
            basis[b, :3, 3] = 0.0  # rest offsets: round-off only
        pb = bones[r.rig.names[b]]
        pb.matrix_basis = Matrix(basis[b].tolist())
        names.append(pb.name)
    return names


def _key_rotation(pb, frame: float) -> bool:
    path = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}.get(
        pb.rotation_mode, "rotation_euler"
    )
    return pb.keyframe_insert(path, frame=frame, group=pb.name)


def keyframe_pose(obj, frame: float) -> int:
    """Key the bones GNOCHI writes (rotation; location of the pelvis bone, or of a Rigify rig's
    torso, and its IK_FK switches) at `frame`. Returns how many bones were keyed."""
    r = retargeter(obj)
    plan = control_plan(obj, r)
    if plan is not None:
        keyed = 0
        for name in plan.map.written:
            pb = obj.pose.bones[name]
            ok = _key_rotation(pb, frame)
            if name == plan.map.root:
                ok = pb.keyframe_insert("location", frame=frame, group=name) and ok
            keyed += bool(ok)
        for bone, prop, _ in plan.map.switches:
            obj.pose.bones[bone].keyframe_insert(f'["{prop}"]', frame=frame, group=bone)
        return keyed
    pelvis = int(r.bone[0])
    keyed = 0
    for b in _written_bones(r):
        pb = obj.pose.bones[r.rig.names[b]]
        ok = _key_rotation(pb, frame)
        if b == pelvis:
            ok = pb.keyframe_insert("location", frame=frame, group=pb.name) and ok
        keyed += bool(ok)
    return keyed


# -------------------------------------------------------------- control rigs (Rigify)
def control_plan(obj, r: Retargeter | None = None) -> ControlPlan | None:
    """How GNOCHI poses this armature (`controls.control_plan`; r: its retargeter, by default
    `retargeter(obj)`): None to write its mapped bones directly, else a plan of its controls."""
    return controls.control_plan(obj, retargeter(obj) if r is None else r)


def check_reaction(obj) -> None:
    """Raise ValueError (naming the fix) when GNOCHI cannot pose this armature as the reaction."""
    bone_map_of(obj)
    control_plan(obj)


def reaction_status(obj) -> str:
    """'' when GNOCHI can pose this (mapped) armature as the reaction, else why not (panel)."""
    try:
        control_plan(obj)
    except ValueError as e:
        return str(e)
    return ""


# ------------------------------------------------------------------- the GNOCHI body
def _set_mode(obj, mode: str) -> None:
    # Creating bones needs edit mode: bpy.ops.object.mode_set is the only way to get there.
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode=mode)


#: Viewport colours (linear RGBA): the GNOCHI paper's green for R, a neutral grey otherwise.
REACTION_COLOR = (0.10, 0.45, 0.13, 1.0)
BODY_COLOR = (0.55, 0.55, 0.58, 1.0)


def add_gnochi_body(
    context,
    name: str = BODY_NAME,
    location=(0.0, 0.0, 0.0),
    with_mesh: bool = True,
    color=BODY_COLOR,
):
    """Add an armature with SMPL's 24 joints (rest = the open body's T-pose) and, optionally,
    the open body's mesh skinned to it (with a material of `color`). Returns the armature
    object; the previously active object and its mode are restored."""
    b = body()
    rig = smpl_rig(b)
    heads = gnochi_to_blender(rig.heads)
    tails = gnochi_to_blender(rig.tails)
    coll = context.collection or context.scene.collection
    view_layer = context.view_layer
    prev_active = view_layer.objects.active
    prev_mode = prev_active.mode if prev_active is not None else "OBJECT"
    if prev_mode != "OBJECT" and bpy.ops.object.mode_set.poll():
        bpy.ops.object.mode_set(mode="OBJECT")

    arm = bpy.data.armatures.new(name)
    arm_obj = bpy.data.objects.new(name, arm)
    arm_obj.location = tuple(location)
    coll.objects.link(arm_obj)
    _set_mode(arm_obj, "EDIT")
    try:
        ebs = []
        for j, n in enumerate(JOINT_NAMES):
            eb = arm.edit_bones.new(n)
            eb.head, eb.tail = tuple(heads[j]), tuple(tails[j])
            ebs.append(eb)
        for j, p in enumerate(rig.parents):
            if p >= 0:
                ebs[j].parent = ebs[p]
    finally:
        _set_mode(arm_obj, "OBJECT")
    arm_obj.gnochi.is_gnochi_body = True
    arm_obj.gnochi.bone_map = "smpl"
    arm.display_type = "STICK"
    arm_obj.show_in_front = True

    if with_mesh:
        verts = gnochi_to_blender(b.rest_vertices()).astype(np.float32)
        faces = np.asarray(b.faces, dtype=np.int32)
        me = bpy.data.meshes.new(f"{name} mesh")
        me.vertices.add(len(verts))
        me.loops.add(faces.size)
        me.polygons.add(len(faces))
        me.vertices.foreach_set("co", verts.ravel())
        me.loops.foreach_set("vertex_index", faces.ravel())
        me.polygons.foreach_set("loop_start", np.arange(0, faces.size, 3, dtype=np.int32))
        me.polygons.foreach_set("use_smooth", np.ones(len(faces), dtype=bool))
        me.update()
        mesh_obj = bpy.data.objects.new(f"{name} mesh", me)
        coll.objects.link(mesh_obj)
        mesh_obj.parent = arm_obj
        w = np.asarray(b.weights)
        for j, n in enumerate(JOINT_NAMES):
            vg = mesh_obj.vertex_groups.new(name=n)
            for i in np.flatnonzero(w[:, j] > 1e-6).tolist():
                vg.add([i], float(w[i, j]), "REPLACE")
        mod = mesh_obj.modifiers.new("Armature", "ARMATURE")
        mod.object = arm_obj
        mat = bpy.data.materials.new(name)
        mat.diffuse_color = tuple(color)
        me.materials.append(mat)

    if prev_active is not None and prev_active.name in view_layer.objects:
        view_layer.objects.active = prev_active
        if prev_mode != "OBJECT" and bpy.ops.object.mode_set.poll():
            bpy.ops.object.mode_set(mode=prev_mode)
    return arm_obj
