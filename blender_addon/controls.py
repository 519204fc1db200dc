"""A generated Rigify rig as the reaction: the pose goes onto its controls.

Its DEF- bones follow constraints, so `bridge.write_pose` hands such a rig to `write_controls`
(names from `bone_maps.rigify_control_map`, targets from `control_rig.ControlDrive`): the limbs
are switched to FK, each level of controls is set through ``pose_bone.matrix`` once the levels
above it are evaluated (the rig's own MCH parents and follow sliders count), the twist tweaks
take what is left, and the evaluated DEF- bones are measured against the pose (`write_error`).

The caller passes in the armature's `Retargeter` (`bridge.retargeter`); the plans (per rig) and
the last write errors (per object) are cached here, and `clear_caches` drops them.
"""

from __future__ import annotations

import bpy
import numpy as np
from mathutils import Matrix

from gnochi_core.pose import Pose
from gnochi_core.rig.bone_maps import rigify_control_map
from gnochi_core.rig.control_rig import ControlDrive, rotation_angle
from gnochi_core.rig.frames import gnochi_to_blender
from gnochi_core.rig.retarget import Retargeter

from .convert import matrices, to_ours, uniform_scale

_SOLVE_PASSES = 4  # passes over the control levels before giving up on convergence
_SOLVE_TOL = 1e-4  # radians / armature units: a control within this of its target is set
_TWIST_PASSES = 3
_WARN_DEG = 2.0  # write_error above this (degrees) is reported by Generate
_cache: dict = {"plans": {}, "write_error": {}}


def clear_caches() -> None:
    _cache.update(plans={}, write_error={})


class ControlPlan:
    """A rig's controls: the `ControlMap` (names) and its `ControlDrive` (math)."""

    def __init__(self, cmap, drive):
        self.map, self.drive = cmap, drive


def _rigify_type(pb) -> str:
    """A metarig bone's Rigify rig type ('' elsewhere); read with or without Rigify enabled."""
    t = getattr(pb, "rigify_type", None)
    if t is None:
        get = getattr(pb, "bl_system_properties_get", None)  # Blender 5.0+: add-on properties
        props = get() if get is not None else pb
        t = props.get("rigify_type") if props is not None else None
    return str(t or "")


def _depends(obj) -> dict:
    """{bone: [bones its constraints read]} (same armature only): what `ControlDrive.levels`
    needs beyond the parents (Rigify's ORG bones copy their controls)."""
    out = {}
    for pb in obj.pose.bones:
        subs = []
        for c in pb.constraints:
            if getattr(c, "target", None) == obj:
                subs += [getattr(c, "subtarget", ""), getattr(c, "pole_subtarget", "")]
            subs += [t.subtarget for t in getattr(c, "targets", ()) if t.target == obj]
        subs = [b for b in subs if b]
        if subs:
            out[pb.name] = subs
    return out


def control_plan(obj, r: Retargeter) -> ControlPlan | None:
    """How GNOCHI poses this armature (r: its retargeter): None to write its mapped bones
    directly; a `ControlPlan` of its controls when the mapped bones are a generated Rigify rig's
    DEF- bones (they follow constraints). Raises ValueError naming the fix for a Rigify metarig,
    or for a Rigify rig whose DEF- bones follow constraints but which lacks the controls."""
    bones = obj.pose.bones
    mapped = [bones[b] for b in r.mapping.values()]
    if any(_rigify_type(pb) for pb in mapped):
        raise ValueError(
            f"{obj.name!r} is a Rigify metarig (a template: posing it moves no rig). Generate the "
            "rig (select the metarig, then Object Data Properties > Rigify > Generate Rig) and "
            "pick the generated rig as the reaction"
        )
    if not all(pb.name.startswith("DEF-") for pb in mapped) or not any(
        pb.constraints for pb in mapped
    ):
        return None  # any other rig, or DEF- bones without constraints (an exported deform rig)
    hit = _cache["plans"].get(id(r.rig))
    if hit is None or hit[0] is not r.rig:
        try:
            cmap = rigify_control_map(r.mapping, r.rig.names)
        except ValueError as e:
            raise ValueError(f"{obj.name!r}: {e}") from None
        drive = ControlDrive(
            r.rig,
            cmap.drives,
            cmap.root,
            cmap.pivot,
            cmap.twist,
            depends=_depends(obj),
            swing_only=cmap.swing_only,
        )
        if len(_cache["plans"]) > 16:
            _cache["plans"].clear()
        hit = _cache["plans"][id(r.rig)] = (r.rig, ControlPlan(cmap, drive))
    return hit[1]


def _to_armature(obj, frames_ours: np.ndarray) -> np.ndarray:
    """Rigid frames in our world -> Blender armature space (pose_bone.matrix; no bone scale)."""
    mw = np.array(obj.matrix_world, dtype=np.float64)
    f = gnochi_to_blender(frames_ours)
    f[..., :3, :3] *= uniform_scale(obj, mw)
    return np.linalg.inv(mw) @ f


def _evaluated(obj) -> tuple[np.ndarray, np.ndarray]:
    """(armature-space pose matrices, our-world rigid frames) of every bone, evaluated now."""
    bpy.context.view_layer.update()
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    arm = matrices(ev.pose.bones, "matrix")
    return arm, to_ours(np.array(ev.matrix_world, dtype=np.float64) @ arm)


def write_controls(obj, r: Retargeter, plan: ControlPlan, pose: Pose) -> list[str]:
    """Pose a control rig like `pose` (our world frame) through `plan`; returns the names of the
    bones written (controls, tweaks and the trunk's other controls) and records `write_error`."""
    cmap, drive = plan.map, plan.drive
    P = r.from_smpl(pose.axis_angle, pose.transl)  # the deform bones' targets, our world
    target = _to_armature(obj, drive.targets(P))
    bones = obj.pose.bones
    # 1. FK on, the trunk's other controls and the twist tweaks at rest
    for bone, prop, value in cmap.switches:
        bones[bone][prop] = value
    for name in (*cmap.rest, *drive.tweaks):
        bones[name].matrix_basis = Matrix.Identity(4)
    obj.update_tag()  # drivers read the switches
    # 2. Controls level by level, each through its evaluated parent (pose_bone.matrix)
    index = np.array([r.rig.index(c) for c in drive.controls])
    for _ in range(_SOLVE_PASSES):
        for level in drive.levels:
            bpy.context.view_layer.update()
            for k in level:
                pb = bones[drive.controls[k]]
                pb.matrix = Matrix(target[k].tolist())
                if pb.name != drive.root:
                    pb.location = (0.0, 0.0, 0.0)  # FK controls turn: round-off only
                pb.scale = (1.0, 1.0, 1.0)
        arm, world = _evaluated(obj)
        got = arm[index]  # turned like their targets; the root (first) placed too
        err = max(
            float(rotation_angle(got[:, :3, :3], target[:, :3, :3]).max()),
            float(np.abs(got[0, :3, 3] - target[0, :3, 3]).max()),
        )
        if err < _SOLVE_TOL:
            break
    # 3. What Rigify's twist distribution leaves goes on the tweaks (Y rotation)
    for _ in range(_TWIST_PASSES if drive.tweaks else 0):
        angles = drive.twist(P, world)
        if np.abs(angles).max() < _SOLVE_TOL:
            break
        for name, a in zip(drive.tweaks, angles):
            pb = bones[name]
            pb.matrix_basis = pb.matrix_basis @ Matrix.Rotation(float(a), 4, "Y")
        _, world = _evaluated(obj)
    # 4. Honest: how far the evaluated DEF- bones are from the pose
    angle, dist = drive.deform_error(P, world)
    _cache["write_error"][obj.name] = (float(np.degrees(angle.max())), float(dist.max()))
    return list(cmap.written)


def forget_write_error(obj) -> None:
    """Drop the recorded `write_error` (the rig was just written directly, not as a control rig)."""
    _cache["write_error"].pop(obj.name, None)


def write_error(obj) -> tuple[float, float] | None:
    """After `write_pose` on a control rig: the largest angle (degrees) and head distance (world
    units) between an evaluated mapped DEF- bone and the pose; None for rigs written directly."""
    return _cache["write_error"].get(obj.name)


def write_warning(obj) -> str:
    """A status line when the last `write_pose` left the DEF- bones off the pose ('' if not)."""
    err = write_error(obj)
    if err is None or err[0] <= _WARN_DEG:
        return ""
    return (
        f"{obj.name!r}: its DEF- bones are up to {err[0]:.1f} deg off the reaction (check "
        "the rig's edited constraints and drivers)"
    )
