"""3D Viewport > Sidebar (N) > GNOCHI: rigs, generation (interaction, touch), candidates, latent
slider, readout."""

from __future__ import annotations

from bpy.types import Panel, UIList

from . import bridge, touch
from .operators import conditioning_of


class _Sidebar:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "GNOCHI"


def _rig_status(layout, obj, what: str) -> None:
    """One line for a rig's bone map; an alert box listing missing bones when none fits."""
    if obj is None:
        return
    row = layout.row(align=True)
    row.prop(obj.gnochi, "bone_map", text="")
    preset, n, error = bridge.bone_map_status(obj)
    if preset is not None and what == "Reaction":
        error = bridge.reaction_status(obj)
    if preset is not None and not error:
        row.label(text=f"{bridge.preset_label(preset)}: {n}/24", icon="CHECKMARK")
        return
    box = layout.box()
    box.alert = True
    box.label(
        text=f"{what}: bones missing" if preset is None else f"{what}: cannot be posed",
        icon="ERROR",
    )
    col = box.column(align=True)
    for line in _wrap(error, 48):
        col.label(text=line)


def _wrap(text: str, width: int) -> list[str]:
    lines, cur = [], ""
    for word in text.split():
        if cur and len(cur) + 1 + len(word) > width:
            lines.append(cur)
            cur = word
        else:
            cur = f"{cur} {word}".strip()
    return lines + ([cur] if cur else [])


class GNOCHI_PT_main(_Sidebar, Panel):
    bl_idname = "GNOCHI_PT_main"
    bl_label = "GNOCHI"

    def draw(self, context):
        layout = self.layout
        settings, session = context.scene.gnochi, context.window_manager.gnochi
        cond = conditioning_of(context)

        col = layout.column()
        col.prop(settings, "conditioning")
        if settings.conditioning is None:
            col.label(
                text=f"Active: {cond.name}" if cond else "No armature selected",
                icon="ARMATURE_DATA" if cond else "INFO",
            )
        _rig_status(col, cond, "Conditioning")
        col.prop(settings, "reaction")
        if settings.reaction is None:
            col.label(text="Created on Generate", icon="INFO")
        _rig_status(col, settings.reaction, "Reaction")
        row = layout.row(align=True)
        row.operator("gnochi.swap_roles", icon="ARROW_LEFTRIGHT")
        row.operator("gnochi.add_body", icon="OUTLINER_OB_ARMATURE")

        col = layout.column(align=True)
        row = col.row(align=True)
        row.prop(session, "samples")
        row.prop(session, "seed")
        row = col.row(align=True)
        row.prop(session, "fix_collisions", toggle=True)
        row.prop(session, "exact_refine", toggle=True)
        col = layout.column(align=True)
        row = col.row(align=True)
        row.prop(session, "touch_region")
        if session.touch_region != touch.NONE:
            row.prop(session, "touch_with", text="")
            if not session.exact_refine:
                col.label(text="Touch turns the exact refine on", icon="INFO")
        layout.prop(session, "interaction")
        row = layout.row(align=True)
        row.scale_y = 1.4
        row.operator("gnochi.generate_reaction", icon="PLAY")
        layout.operator("gnochi.keyframe_reaction", icon="KEY_HLT")
        if session.status:
            for line in _wrap(session.status, 48)[:6]:
                layout.label(text=line)


class GNOCHI_UL_candidates(UIList):
    bl_idname = "GNOCHI_UL_candidates"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        row = layout.row(align=True)
        if not item.measured:
            row.label(text=f"#{item.index}", icon="TIME")
            row.label(text="not measured")
        else:
            row.label(text=f"#{item.index}", icon="LINKED" if item.contact else "UNLINKED")
            row.label(text=f"{item.inter_cm3:.1f} cm³")
            row.label(text=f"{100 * item.min_distance_m:.1f} cm")
        if item.interaction and item.interaction != touch.ANY:
            row.label(text=touch.nice_name(item.interaction))
        if item.touch_target:  # the touch outcome is known at once (the refine's report)
            text = "touch" if item.touch_met else "no touch"
            if item.touch_count > 1:
                text = f"{item.touch_met_count}/{item.touch_count} touch"
            row.label(text=text, icon="CHECKMARK" if item.touch_met else "X")


class GNOCHI_PT_candidates(_Sidebar, Panel):
    bl_idname = "GNOCHI_PT_candidates"
    bl_label = "Candidates"
    bl_parent_id = "GNOCHI_PT_main"

    @classmethod
    def poll(cls, context):
        return len(context.window_manager.gnochi.candidates) > 0

    def draw(self, context):
        layout = self.layout
        session = context.window_manager.gnochi
        layout.template_list(
            "GNOCHI_UL_candidates", "", session, "candidates", session, "active_candidate", rows=3
        )
        layout.operator("gnochi.measure_candidates", icon="DRIVER_DISTANCE")
        box = layout.box()
        box.label(text="Latent interpolation")
        row = box.row(align=True)
        row.prop(session, "candidate_a")
        row.prop(session, "candidate_b")
        box.prop(session, "blend_t", slider=True)

        box = layout.box()
        box.label(text=f"Shown: {session.shown}" if session.shown else "Shown: -")
        col = box.column(align=True)
        if session.shown_touch:
            for i, line in enumerate(_wrap(f"Touch: {session.shown_touch}", 48)[:4]):
                col.label(text=line, icon="HAND" if i == 0 else "BLANK1")
        if not session.shown_measured:
            col.label(text="Inter: measuring...", icon="TIME")
            return
        col.label(text=f"Inter: {session.shown_inter_cm3:.1f} cm³")
        col.label(text=f"Min distance: {100 * session.shown_min_distance_m:.1f} cm")
        col.label(text=f"Contact: {'yes' if session.shown_contact else 'no'}")


classes = (GNOCHI_PT_main, GNOCHI_UL_candidates, GNOCHI_PT_candidates)
