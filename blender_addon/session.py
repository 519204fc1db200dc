"""The transient session (WindowManager.gnochi): candidates, the latent slider, the readout.

Poses reach the reaction through `bridge.write_pose`; generating, decoding and measuring are
the Copilot's. Measuring a reaction against the conditioning (Inter, min distance, contact) is
slower than decoding it (a tenth of a second to a few seconds, against milliseconds), so it
is deferred: the shown reaction is measured once it has stayed put for `DEBOUNCE_S` (a
bpy.app.timers debounce, so dragging the slider stays live), by Measure candidates, or by
`measure_shown` (headless scripts call it: timers only run with Blender's event loop).

Candidates keep their latent z and pose in the WindowManager as hex strings of float64 bytes
(Blender's float vectors stop at 32 items), and the interaction label they were decoded with
(each decode passes it, so that decoding a candidate's z reproduces it). The Copilot's
Reaction objects, which carry the cached measurements, stay in this module for the current
generation.
"""

from __future__ import annotations

import time

import bpy
import numpy as np

from gnochi_core.copilot.carry import carry_corrections, refine_correction
from gnochi_core.pose import Pose

from . import bridge, touch

DEBOUNCE_S = 0.3
_state: dict = {"generation": 0, "reactions": [], "shown": None, "changed": 0.0, "updating": False}


# ------------------------------------------------------------------------ packing
def pack(a) -> str:
    """float64 array -> hex string."""
    return np.ascontiguousarray(a, dtype=np.float64).tobytes().hex()


def unpack(s: str, shape: tuple) -> np.ndarray:
    return np.frombuffer(bytes.fromhex(s), dtype=np.float64).reshape(shape)


def pack_pose(pose: Pose) -> str:
    return pack(np.concatenate([pose.axis_angle.ravel(), pose.transl]))


def unpack_pose(s: str) -> Pose:
    a = unpack(s, (75,))
    return Pose(a[:72].reshape(24, 3), a[72:])


# ------------------------------------------------------------------------ candidates
def store_candidates(
    session,
    pose_c: Pose,
    reactions,
    cond_name: str,
    reaction_name: str,
    ground_scale: float,
    refined: bool,
) -> None:
    """Fill the candidate list from Copilot reactions (not yet measured)."""
    _state["generation"] += 1
    _state["reactions"] = list(reactions)
    _state["shown"] = None
    session.generation = _state["generation"]
    session.candidates.clear()
    for r in reactions:
        c = session.candidates.add()
        c.index = int(r.index)
        c.z_hex = pack(r.z)
        c.pose_hex = pack_pose(r.pose)
        c.prior_energy = float(r.prior_energy)
        c.refined = bool(refined)
        c.interaction = str(r.interaction)
        out = touch.outcome(r.info)
        if out is not None:
            c.touch_target, c.touch_met = out["target"], out["met"]
            c.touch_met_count, c.touch_count = out["met_count"], out["count"]
            c.touch_distance_m, c.touch_reason = out["distance_m"], out["reason"]
    session.pose_c_hex = pack_pose(pose_c)
    session.conditioning_name = cond_name
    session.reaction_name = reaction_name
    session.ground_scale = float(ground_scale)
    _state["updating"] = True  # set the slider state without re-posing through the callbacks
    try:
        session.active_candidate = 0
        session.candidate_a = 0
        session.candidate_b = min(1, len(reactions) - 1)
        session.blend_t = 0.0
    finally:
        _state["updating"] = False


def select_candidate(session, i: int) -> None:
    """Highlight candidate i in the list without posing the reaction (`show_candidate` does)."""
    _state["updating"] = True
    try:
        session.active_candidate = i
    finally:
        _state["updating"] = False


def _reaction(session, i: int):
    """The Copilot Reaction of candidate i: this generation's object, or decoded again from
    its z (None when that would not reproduce it: an exact-refined candidate)."""
    if session.generation == _state["generation"] and i < len(_state["reactions"]):
        return _state["reactions"][i]
    c = session.candidates[i]
    if c.refined:
        return None
    return bridge.copilot().decode(
        unpack_pose(session.pose_c_hex),
        unpack(c.z_hex, (-1,)),
        fix=session.fix_collisions,
        refine=False,
        interaction=c.interaction,
    )


def measure_candidate(session, i: int) -> bool:
    """Measure candidate i (once); False when it cannot be measured any more."""
    c = session.candidates[i]
    if c.measured:
        return True
    r = _reaction(session, i)
    if r is None:
        return False
    d = r.diagnostics()
    c.inter_cm3, c.min_distance_m, c.contact = d["inter_cm3"], d["min_distance_m"], d["contact"]
    c.measured = True
    return True


def _set_readout(session, label: str, d: dict | None) -> None:
    session.shown = label
    session.shown_measured = d is not None
    if d is not None:
        session.shown_inter_cm3 = float(d["inter_cm3"])
        session.shown_min_distance_m = float(d["min_distance_m"])
        session.shown_contact = bool(d["contact"])


def _candidate_readout(session, i: int) -> dict | None:
    c = session.candidates[i]
    if not c.measured:
        return None
    return {"inter_cm3": c.inter_cm3, "min_distance_m": c.min_distance_m, "contact": c.contact}


def show_candidate(context, session, i: int) -> None:
    """Pose the reaction like candidate i; its readout now if measured, else deferred."""
    obj = context.scene.gnochi.reaction
    if obj is None or not (0 <= i < len(session.candidates)):
        return
    c = session.candidates[i]
    bridge.write_pose(obj, unpack_pose(c.pose_hex), ground_scale=session.ground_scale)
    _state["shown"] = ("candidate", i)
    _set_readout(session, f"candidate {c.index}", _candidate_readout(session, i))
    session.shown_touch = candidate_touch_text(c)
    if not c.measured:
        _schedule()


def candidate_touch_text(c) -> str:
    """The candidate's touch outcome in one line ("" when no target was asked)."""
    if not c.touch_target:
        return ""
    what = touch.describe(c.touch_target)
    if c.touch_count > 1:
        what = f"{what} ({c.touch_met_count}/{c.touch_count} met)"
    return f"{what}: {touch.outcome_text(c.touch_met, c.touch_distance_m, c.touch_reason)}"


def blend_label(a, b, t: float) -> str:
    """The label the slider decodes with between candidates a (t = 0) and b (t = 1): the
    nearer candidate's (a's at t = 0.5)."""
    return a.interaction if t <= 0.5 else b.interaction


def _ready(session, context) -> bool:
    if _state["updating"] or len(session.candidates) == 0:
        return False
    obj = context.scene.gnochi.reaction
    if obj is None or obj.name != session.reaction_name:
        session.status = "The reaction changed since Generate: generate again"
        return False
    return True


def on_candidate_changed(session, context) -> None:
    if _ready(session, context):
        try:
            show_candidate(context, session, session.active_candidate)
        except ValueError as e:  # the rig changed under us (bones renamed, scale)
            session.status = str(e)


def on_blend_changed(session, context) -> None:
    """The latent slider: t = 0 / 1 show candidates A / B exactly (their stored poses, refined
    or not); in between, the Copilot decodes the slerp of their z with the nearer candidate's
    label (`blend_label`; no exact refine: live), and each candidate's refine change (its
    stored pose against its own plain decode) is carried along, weighted by t
    (`copilot.carry`), so the slider does not snap onto a refined candidate at its ends."""
    if not _ready(session, context):
        return
    n = len(session.candidates)
    ia, ib = min(session.candidate_a, n - 1), min(session.candidate_b, n - 1)
    t = float(session.blend_t)
    try:
        if t <= 0.0 or t >= 1.0:
            show_candidate(context, session, ia if t <= 0.0 else ib)
            return
        a, b = session.candidates[ia], session.candidates[ib]
        cp = bridge.copilot()
        z_a, z_b = unpack(a.z_hex, (-1,)), unpack(b.z_hex, (-1,))
        z = cp.interpolate(z_a, z_b, t)
        fix, label = bool(session.fix_collisions), blend_label(a, b, t)
        aa, transl = cp.decode_poses(  # the fast path: the live latent and both ends, plain
            unpack_pose(session.pose_c_hex),
            np.stack([z, z_a, z_b]),
            fix=fix,
            labels=[label, a.interaction, b.interaction],
        )
        corr = []
        for k, c in ((1, a), (2, b)):
            stored = unpack_pose(c.pose_hex)
            corr.append(refine_correction(aa[k], transl[k], stored.axis_angle, stored.transl))
        pose = Pose(*carry_corrections(aa[0], transl[0], corr[0], corr[1], t))
        bridge.write_pose(context.scene.gnochi.reaction, pose, ground_scale=session.ground_scale)
    except (ValueError, FileNotFoundError) as e:
        session.status = str(e)
        return
    _state["shown"] = ("live", {"pose": pose, "label": label})
    _set_readout(session, f"{a.index} -> {b.index}, t = {t:.3f}", None)
    session.shown_touch = "not refined between candidates" if a.touch_target else ""
    _schedule()


# ------------------------------------------------------------------------ measuring
def measure_shown(context) -> bool:
    """Measure what the reaction shows now and fill the readout; False if nothing to do."""
    session = context.window_manager.gnochi
    shown = _state["shown"]
    if shown is None or len(session.candidates) == 0:
        return False
    kind, what = shown
    if kind == "candidate":
        if what >= len(session.candidates) or not measure_candidate(session, what):
            session.shown = session.shown.split(" (")[0] + " (not measured: generate again)"
            return False
        _set_readout(session, session.shown, _candidate_readout(session, what))
    else:
        _set_readout(
            session,
            session.shown,
            bridge.copilot().measure(unpack_pose(session.pose_c_hex), what["pose"]),
        )
    return True


def _schedule() -> None:
    _state["changed"] = time.monotonic()
    if not bpy.app.background and not bpy.app.timers.is_registered(_tick):
        bpy.app.timers.register(_tick, first_interval=DEBOUNCE_S)


def _tick():
    wait = DEBOUNCE_S - (time.monotonic() - _state["changed"])
    if wait > 0:
        return wait  # still moving: look again later
    try:
        measure_shown(bpy.context)
    except (ValueError, FileNotFoundError, ReferenceError) as e:
        bpy.context.window_manager.gnochi.status = str(e)
    for window in bpy.context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()
    return None


def clear() -> None:
    if bpy.app.timers.is_registered(_tick):
        bpy.app.timers.unregister(_tick)
    _state.update(reactions=[], shown=None, updating=False)
