"""Operators (gnochi.*). Thin: poll checks the context, execute converts through the bridge,
calls gnochi_core and writes back. Failures are reported and return CANCELLED.

The conditioning armature is only read. The reaction armature's pose bones are the only data
Generate changes (plus the reaction it creates when none is set); keys are written only by
Keyframe reaction.
"""

from __future__ import annotations

import time

from bpy.props import BoolProperty
from bpy.types import Operator

from . import bridge, controls, session, touch

_MODES = {"OBJECT", "POSE"}


def conditioning_of(context):
    """The conditioning armature: the scene's choice, else the active armature (not the
    reaction)."""
    settings = context.scene.gnochi
    if settings.conditioning is not None:
        return settings.conditioning
    obj = context.active_object
    if obj is not None and obj.type == "ARMATURE" and obj != settings.reaction:
        return obj
    return None


class _GnochiOperator:
    """What the gnochi.* operators share: the poll and the reported failure.

    poll is False without a scene (where `needs_scene`), gives `mode_message` outside `modes`
    (where set), then the reason `unmet(context)` returns (None: the operator can run).
    `cancel(e)` reports the error and returns CANCELLED.
    """

    needs_scene = True
    modes = None
    mode_message = "Switch to Object or Pose mode"

    @classmethod
    def poll(cls, context):
        if cls.needs_scene and context.scene is None:
            return False
        if cls.modes is not None and context.mode not in cls.modes:
            cls.poll_message_set(cls.mode_message)
            return False
        reason = cls.unmet(context)
        if reason is not None:
            cls.poll_message_set(reason)
            return False
        return True

    @classmethod
    def unmet(cls, context):
        return None

    def cancel(self, e: Exception) -> set:
        self.report({"ERROR"}, str(e))
        return {"CANCELLED"}


class GNOCHI_OT_generate_reaction(_GnochiOperator, Operator):
    """Propose reaction poses for the conditioning armature, for the chosen interaction, and pose
    the reaction with the first (with a Touch target or a label's contacts: the first that
    meets the most of them)"""

    bl_idname = "gnochi.generate_reaction"
    bl_label = "Generate reaction"
    bl_options = {"REGISTER", "UNDO"}
    modes = _MODES

    @classmethod
    def unmet(cls, context):
        cond = conditioning_of(context)
        if cond is None:
            return "Select the conditioning armature (or set it in the GNOCHI panel)"
        if cond == context.scene.gnochi.reaction:
            return "The conditioning and reaction armatures must differ"
        return None

    def execute(self, context):
        t0 = time.perf_counter()
        wm = context.window_manager
        state, settings = wm.gnochi, context.scene.gnochi
        cond = conditioning_of(context)
        wm.progress_begin(0, 4)
        try:
            # 1. Read the conditioning pose (evaluated; the armature is not written)
            pose_c, r_c = bridge.read_pose(cond, context.evaluated_depsgraph_get())
            reaction = settings.reaction
            if reaction is not None:
                bridge.check_reaction(reaction)  # unmapped, or Rigify without controls: fail now
            wm.progress_update(1)
            # 2. Generate (a Touch target refines, exact refine on or not)
            c_region = None if state.touch_region == touch.NONE else state.touch_region
            refine = bool(state.exact_refine or c_region)
            interaction = state.interaction or touch.ANY  # "" while the menu has no items
            reactions = touch.generate(
                bridge.copilot(),
                pose_c,
                n=state.samples,
                seed=state.seed,
                fix=state.fix_collisions,
                refine=refine,
                c_region=c_region,
                r_region=state.touch_with,
                interaction=interaction,
            )
            wm.progress_update(2)
            # 3. The reaction armature, created when missing
            if reaction is None:
                reaction = bridge.add_gnochi_body(
                    context, bridge.REACTION_NAME, color=bridge.REACTION_COLOR
                )
                settings.reaction = reaction
            settings.conditioning = cond
            wm.progress_update(3)
            # 4. Candidates, and on the reaction the first meeting every target (else the most
            # targets); measured later
            session.store_candidates(
                state, pose_c, reactions, cond.name, reaction.name, r_c.scale, refine
            )
            met = [i for i, c in enumerate(state.candidates) if c.touch_met]
            counts = [c.touch_met_count for c in state.candidates]
            first = met[0] if met else counts.index(max(counts))
            session.select_candidate(state, first)
            session.show_candidate(context, state, first)
            wm.progress_update(4)
        except (ValueError, FileNotFoundError) as e:
            state.status = str(e)
            return self.cancel(e)
        finally:
            wm.progress_end()
        dt = time.perf_counter() - t0
        state.status = f"{len(reactions)} candidates in {dt:.2f} s"
        if c_region:
            state.status += _touch_status(state, met, first)
        elif refine and interaction != touch.ANY:
            state.status += _label_status(state, interaction, met, first)
        warning = controls.write_warning(reaction)
        if warning:
            state.status += f". {warning}"
            self.report({"WARNING"}, warning)
        self.report({"INFO"}, state.status)
        return {"FINISHED"}


def _touch_status(state, met: list[int], first: int) -> str:
    """'; touch met by 3/4, showing candidate 1' or '; touch not met: <why, candidate 0>'."""
    n = len(state.candidates)
    if met:
        return f"; touch met by {len(met)}/{n}, showing candidate {state.candidates[first].index}"
    return f"; touch not met: {state.candidates[0].touch_reason or 'not met'}"


def _label_status(state, label: str, met: list[int], first: int) -> str:
    """'; hug contacts: all met by 1/4, showing candidate 2' or '; hug contacts: 3/5 met by
    candidate 0 (the most)'."""
    c = state.candidates[first]
    what = f"; {touch.nice_name(label).lower()} contacts"
    if met:
        return f"{what}: all met by {len(met)}/{len(state.candidates)}, showing candidate {c.index}"
    return f"{what}: {c.touch_met_count}/{c.touch_count} met by candidate {c.index} (the most)"


class GNOCHI_OT_keyframe_reaction(_GnochiOperator, Operator):
    """Key the reaction's GNOCHI-driven bones at the current frame"""

    bl_idname = "gnochi.keyframe_reaction"
    bl_label = "Keyframe reaction"
    bl_options = {"REGISTER", "UNDO"}
    modes = _MODES

    @classmethod
    def unmet(cls, context):
        if context.scene.gnochi.reaction is None:
            return "No reaction armature yet: Generate reaction first"
        return None

    def execute(self, context):
        obj = context.scene.gnochi.reaction
        frame = context.scene.frame_current
        try:
            n = bridge.keyframe_pose(obj, frame)
        except ValueError as e:
            return self.cancel(e)
        self.report({"INFO"}, f"Keyed {n} bones of {obj.name!r} at frame {frame}")
        return {"FINISHED"}


class GNOCHI_OT_swap_roles(_GnochiOperator, Operator):
    """Swap the conditioning and reaction armatures (the candidates are cleared)"""

    bl_idname = "gnochi.swap_roles"
    bl_label = "Swap roles"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def unmet(cls, context):
        if conditioning_of(context) is None or context.scene.gnochi.reaction is None:
            return "Needs both a conditioning and a reaction armature"
        return None

    def execute(self, context):
        settings = context.scene.gnochi
        cond = conditioning_of(context)
        settings.conditioning, settings.reaction = settings.reaction, cond
        state = context.window_manager.gnochi
        state.candidates.clear()
        state.status = f"Conditioning: {settings.conditioning.name}; reaction: {cond.name}"
        self.report({"INFO"}, state.status)
        return {"FINISHED"}


class GNOCHI_OT_measure_candidates(_GnochiOperator, Operator):
    """Measure Inter, min distance and contact of every candidate (about 0.1-2 s each)"""

    bl_idname = "gnochi.measure_candidates"
    bl_label = "Measure candidates"
    bl_options = {"REGISTER"}  # the scene is not changed: only the session's readout
    needs_scene = False  # the candidates are the session's (window manager), not the scene's

    @classmethod
    def unmet(cls, context):
        if len(context.window_manager.gnochi.candidates) == 0:
            return "No candidates: Generate reaction first"
        return None

    def execute(self, context):
        wm = context.window_manager
        state = wm.gnochi
        n = len(state.candidates)
        wm.progress_begin(0, n)
        try:
            missed = 0
            for i in range(n):
                missed += not session.measure_candidate(state, i)
                wm.progress_update(i + 1)
            session.measure_shown(context)
        except (ValueError, FileNotFoundError) as e:
            return self.cancel(e)
        finally:
            wm.progress_end()
        if missed:
            self.report(
                {"WARNING"},
                f"{missed} refined candidates can no longer be measured: generate again",
            )
        return {"FINISHED"}


class GNOCHI_OT_add_body(_GnochiOperator, Operator):
    """Add the open GNOCHI body: an armature with SMPL's joints and its skinned mesh"""

    bl_idname = "gnochi.add_body"
    bl_label = "Add GNOCHI body"
    bl_options = {"REGISTER", "UNDO"}

    modes = {"OBJECT"}
    mode_message = "Switch to Object mode"

    with_mesh: BoolProperty(name="Mesh", default=True, description="Add the skinned body mesh")

    def execute(self, context):
        try:
            obj = bridge.add_gnochi_body(
                context, bridge.BODY_NAME, context.scene.cursor.location, self.with_mesh
            )
        except (ValueError, FileNotFoundError) as e:
            return self.cancel(e)
        for o in context.selected_objects:
            o.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        self.report({"INFO"}, f"Added {obj.name!r}")
        return {"FINISHED"}


classes = (
    GNOCHI_OT_generate_reaction,
    GNOCHI_OT_keyframe_reaction,
    GNOCHI_OT_swap_roles,
    GNOCHI_OT_measure_candidates,
    GNOCHI_OT_add_body,
)
