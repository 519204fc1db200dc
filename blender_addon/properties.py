"""Property groups: per-rig settings (Object.gnochi), the scene's two roles (Scene.gnochi) and
the transient session (WindowManager.gnochi: candidates, latent slider, readout).

The roles live on the Scene, so they are saved with the file, undone with it, and read by the
headless batch. Candidates hold their latent z and pose as hex strings of float64 bytes
(Blender's float vectors stop at 32 items); `session` packs and unpacks them. The Touch menus
list the regions of `gnochi_core/body/regions.toml` (`touch`); the Interaction menu, the
loaded Copilot's interactions (`touch.interaction_items`, built when the menu is drawn).
"""

from __future__ import annotations

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)
from bpy.types import PropertyGroup

from gnochi_core.rig.bone_maps import PRESET_DESCRIPTIONS, PRESETS

from . import bridge, session, touch


def _is_armature(_self, obj) -> bool:
    return obj is not None and obj.type == "ARMATURE"


def _preset_items():
    items = [("AUTO", "Auto-detect", "Pick the preset from the bone names")]
    items += [(k, k, PRESET_DESCRIPTIONS.get(k, k)) for k in PRESETS]
    return items


_PRESET_ITEMS = _preset_items()  # EnumProperty keeps references to these strings
_TOUCH_C_ITEMS = touch.c_region_items()
_TOUCH_R_ITEMS = touch.r_region_items()
# The Interaction menu's items, per vocabulary: Blender needs Python to keep dynamic items'
# strings alive while it uses them.
_INTERACTION_ITEMS: dict = {}


def _interaction_items(_self, _context):
    """The Copilot's interactions ("any" alone until weights load, or when they cannot)."""
    try:
        cp = bridge.copilot()
    except (ValueError, FileNotFoundError):
        cp = None
    key = ("any",) if cp is None else tuple(cp.interactions())
    if key not in _INTERACTION_ITEMS:
        _INTERACTION_ITEMS[key] = touch.interaction_items(cp)
    return _INTERACTION_ITEMS[key]


class GNOCHI_PG_rig(PropertyGroup):
    """Per-armature settings: which bone-map preset drives it."""

    bone_map: EnumProperty(
        name="Bone map",
        items=_PRESET_ITEMS,
        default="AUTO",
        description="Bone-map preset that ties this rig's bones to SMPL's 24 joints",
    )
    is_gnochi_body: BoolProperty(
        name="GNOCHI body",
        default=False,
        options={"HIDDEN"},
        description="Created by Add GNOCHI body (SMPL joint names)",
    )


class GNOCHI_PG_scene(PropertyGroup):
    """The two roles of this scene."""

    conditioning: PointerProperty(
        type=bpy.types.Object,
        poll=_is_armature,
        name="Conditioning",
        description="The posed character GNOCHI reacts to (never modified). Empty: the active "
        "armature",
    )
    reaction: PointerProperty(
        type=bpy.types.Object,
        poll=_is_armature,
        name="Reaction",
        description="The armature GNOCHI poses. Empty: a GNOCHI body is created on Generate",
    )


class GNOCHI_PG_candidate(PropertyGroup):
    index: IntProperty(name="Index")
    z_hex: StringProperty(options={"HIDDEN"})
    pose_hex: StringProperty(options={"HIDDEN"})
    refined: BoolProperty(options={"HIDDEN"})
    measured: BoolProperty(name="Measured", default=False)
    inter_cm3: FloatProperty(name="Inter (cm³)", precision=1)
    min_distance_m: FloatProperty(name="Min distance", unit="LENGTH", precision=3)
    contact: BoolProperty(name="Contact")
    prior_energy: FloatProperty(name="Prior energy", precision=2)
    interaction: StringProperty(
        name="Interaction", default="any", description="The label the candidate was decoded with"
    )
    # The touch outcome: a Touch target's or the label's contacts (touch_target empty: none).
    touch_target: StringProperty(name="Touch target", default="")
    touch_met: BoolProperty(name="Touch met")
    touch_met_count: IntProperty(name="Targets met")
    touch_count: IntProperty(name="Targets")
    touch_distance_m: FloatProperty(name="Touch distance", unit="LENGTH", precision=3)
    touch_reason: StringProperty(name="Why not met", default="")


def _on_active_candidate(self, context):
    session.on_candidate_changed(self, context)


def _on_blend_t(self, context):
    session.on_blend_changed(self, context)


class GNOCHI_PG_session(PropertyGroup):
    """Transient UI state: generation settings, candidates, latent slider and readout."""

    samples: IntProperty(
        name="Samples",
        default=4,
        min=1,
        soft_max=16,
        max=64,
        description="How many reactions to propose",
    )
    seed: IntProperty(name="Seed", default=0, min=0, description="Seed of the latent samples")
    fix_collisions: BoolProperty(
        name="Fix collisions",
        default=True,
        description="CapFix: the learned capsule-based collision fix",
    )
    exact_refine: BoolProperty(
        name="Exact refine",
        default=True,
        description="Refine each reaction with the exact SDF resolver, C held fixed: exact "
        "Inter <= 1 cm³, and contact kept where it was (a fraction of a second a candidate)",
    )
    interaction: EnumProperty(
        name="Interaction",
        items=_interaction_items,
        description="The interaction the reactions are decoded for (labels of label-"
        "conditioned weights); Any lets the copilot choose per candidate. With the exact "
        "refine, a label's contacts are made too (a Touch target replaces them)",
    )
    touch_region: EnumProperty(
        name="Touch",
        items=_TOUCH_C_ITEMS,
        default=touch.NONE,
        description="A region of the conditioning the reaction must touch (within 1 cm); the "
        "exact refine makes the contact, or each candidate says why it could not",
    )
    touch_with: EnumProperty(
        name="With",
        items=_TOUCH_R_ITEMS,
        default=touch.NEAREST_PALM,
        description="The reaction's region that touches it",
    )
    candidates: CollectionProperty(type=GNOCHI_PG_candidate)
    active_candidate: IntProperty(name="Candidate", default=0, min=0, update=_on_active_candidate)
    candidate_a: IntProperty(
        name="A", default=0, min=0, update=_on_blend_t, description="Candidate at t = 0"
    )
    candidate_b: IntProperty(
        name="B", default=1, min=0, update=_on_blend_t, description="Candidate at t = 1"
    )
    blend_t: FloatProperty(
        name="t",
        default=0.0,
        min=0.0,
        max=1.0,
        step=1,
        precision=3,
        subtype="FACTOR",
        update=_on_blend_t,
        description="Latent interpolation between candidates A and B; re-poses the reaction live",
    )
    # What the candidates were generated for (so the slider decodes against the same pose).
    pose_c_hex: StringProperty(options={"HIDDEN"})
    conditioning_name: StringProperty(options={"HIDDEN"})
    reaction_name: StringProperty(options={"HIDDEN"})
    ground_scale: FloatProperty(options={"HIDDEN"}, default=1.0)
    generation: IntProperty(options={"HIDDEN"})
    # Readout of the shown reaction.
    shown: StringProperty(name="Shown", default="")
    shown_measured: BoolProperty(name="Measured", default=False)
    shown_inter_cm3: FloatProperty(name="Inter (cm³)", precision=1)
    shown_min_distance_m: FloatProperty(name="Min distance", unit="LENGTH", precision=3)
    shown_contact: BoolProperty(name="Contact")
    shown_touch: StringProperty(name="Touch", default="")
    status: StringProperty(name="Status", default="")


classes = (GNOCHI_PG_rig, GNOCHI_PG_scene, GNOCHI_PG_candidate, GNOCHI_PG_session)


def register_pointers() -> None:
    bpy.types.Object.gnochi = PointerProperty(type=GNOCHI_PG_rig)
    bpy.types.Scene.gnochi = PointerProperty(type=GNOCHI_PG_scene)
    bpy.types.WindowManager.gnochi = PointerProperty(type=GNOCHI_PG_session)


def unregister_pointers() -> None:
    for owner in (bpy.types.WindowManager, bpy.types.Scene, bpy.types.Object):
        if hasattr(owner, "gnochi"):
            del owner.gnochi
