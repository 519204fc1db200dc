"""Headless batch: key a GNOCHI reaction on every frame of a range, into a new .blend.

    blender -b SHOT.blend --python batch.py -- --conditioning NAME --frames A-B --out OUT.blend
        [--samples 1] [--seed S] [--candidate 0] [--reaction NAME] [--smooth 0]
        [--no-fix] [--no-refine] [--touch C_REGION:R_REGION[,...]] [--interaction NAME]
        [--force] [--json]
    gnochi blender batch --blend SHOT.blend --conditioning NAME --frames A-B --out OUT.blend ...

One latent z for the whole range (temporal coherence): the Copilot samples `--samples`
candidates with `--seed` at the first frame, `--candidate` picks one, and every frame decodes
that z against the conditioning's pose at that frame. `--interaction` names the label the
decoder is conditioned on (a label of label-conditioned weights; "any", the default, keeps the
label the picked candidate drew at the first frame, for the whole range, as its z); with the
refine, a label's declared contacts are made too, unless `--touch` names other targets; an
unknown label fails before any frame, listing the valid ones. Every frame is then made valid
by the exact refine (exact Inter <= 1 cm³, contact kept; `--no-refine` skips it), which with
`--touch` (the syntax of `gnochi generate --touch`) also brings each target within 1 cm, or
reports why not. `--smooth K` then averages the reaction over a centred window of 2K + 1 frames (the
summary's Inter, contact and touch are measured on the refined poses, before smoothing, which
may loosen them). The reaction (the named armature, the scene's GNOCHI reaction, or a new
GNOCHI body) is keyed on every frame; the conditioning is only read.

The input is never written: OUT must be another path (an older OUT is replaced only with
--force), the session's file stays the input, and the input's sha256 is checked after saving.
Progress goes to stderr (`gnochi_core.util.progress`: a line every few seconds with the frames
done, the rate and the ETA, or a tqdm bar on a terminal where tqdm is installed); the summary
(frames, mean Inter, contact rate) to stdout, or one JSON object with --json: {"frames",
"keys", "inter_cm3_mean", "contact_rate", "refine_inter_cm3_max", "touch_met_rate",
"interaction", "labels" (per frame), "out", ...}.
Exit status: 0 done, 2 bad arguments, scene or file (one line naming it), 1 failure.

Run as a script, it finds gnochi_core in the enabled extension, or else unpacks the bundled
wheel into a temporary folder (never into the add-on's own folder).
"""

from __future__ import annotations

import hashlib
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np  # ships with Blender

log = logging.getLogger("gnochi.batch")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _check_out(blend: Path, out: Path, force: bool) -> Path:
    out = out.expanduser().resolve()
    if out.suffix.lower() != ".blend":
        raise ValueError(f"--out must be a .blend file, got {out}")
    if out == blend.resolve() or (out.exists() and out.samefile(blend)):
        raise ValueError(f"--out {out} is the input file; the batch never overwrites its input")
    if out.exists() and not force:
        raise FileExistsError(f"{out} exists; pass --force to replace it")
    return out


def _reaction(bpy, bridge, scene, name: str | None, cond):
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None or obj.type != "ARMATURE":
            raise ValueError(f"--reaction {name!r}: no armature of that name in the file")
    else:
        obj = scene.gnochi.reaction
        if obj is None:
            obj = bridge.add_gnochi_body(
                bpy.context, bridge.REACTION_NAME, color=bridge.REACTION_COLOR
            )
            log.info("created the reaction armature %r", obj.name)
    if obj == cond:
        raise ValueError("the reaction and the conditioning must be different armatures")
    return obj


def run(args, bridge=None) -> dict:
    """Key the reaction over args.frames in the open file and save it to args.out."""
    import bpy

    from gnochi_core.cli.blender import (
        blender_error,
        check_interaction,
        check_touch,
        parse_frames,
    )
    from gnochi_core.pose import Pose
    from gnochi_core.rig.smoothing import smooth_poses
    from gnochi_core.util.progress import Progress

    bridge = _bridge() if bridge is None else bridge
    t0 = time.perf_counter()
    if not bpy.data.filepath:
        raise ValueError("no .blend is open: pass --blend F (gnochi) or `blender -b F`")
    blend = Path(bpy.data.filepath)
    out = _check_out(blend, Path(args.out), args.force)
    first, last = parse_frames(args.frames)
    check_touch(args)
    sha_in = _sha256(blend)
    scene = bpy.context.scene
    cond = bpy.data.objects.get(args.conditioning)
    if cond is None or cond.type != "ARMATURE":
        arms = sorted(o.name for o in bpy.data.objects if o.type == "ARMATURE")
        raise ValueError(
            f"--conditioning {args.conditioning!r}: no armature of that name; "
            f"armatures in {blend.name}: {arms or 'none'}"
        )
    if not 0 <= args.candidate < args.samples:
        raise ValueError(f"--candidate {args.candidate} must be in [0, --samples {args.samples})")
    reaction = _reaction(bpy, bridge, scene, args.reaction, cond)
    bridge.check_reaction(
        reaction
    )  # an unmapped rig or a Rigify rig without controls fails before any work
    cp = bridge.copilot()
    check_interaction(args, cp)
    fix, refine, touch = not args.no_fix, args.refine, getattr(args, "touch", None)
    interaction = getattr(args, "interaction", "any")
    frames = list(range(first, last + 1))
    frame_was = scene.frame_current
    wm = bpy.context.window_manager
    wm.progress_begin(0, 2 * len(frames))
    # 1. Decode one z against the conditioning's pose on every frame
    poses, inter, contact, refined, touched, unmet, labels = [], [], [], [], [], [], []
    z = scale = label = None
    decoded = Progress(len(frames), "GNOCHI batch: decoded", unit="frames")
    try:
        for i, f in enumerate(frames):
            scene.frame_set(f)
            pose_c, r_c = bridge.read_pose(cond, bpy.context.evaluated_depsgraph_get())
            if z is None:
                cands = cp.generate(
                    pose_c,
                    n=args.samples,
                    seed=args.seed,
                    fix=fix,
                    refine=refine,
                    touch=touch,
                    interaction=interaction,
                )
                r = cands[args.candidate]
                z, scale, label = r.z, r_c.scale, r.interaction
                pose, info, diag = r.pose, r.info, r.diagnostics()
            else:
                pose, info, diag = _decode_frame(
                    cp, pose_c, z, label, fix, refine, touch, interaction != "any"
                )
            poses.append(pose)
            labels.append(label)
            inter.append(float(diag["inter_cm3"]))
            contact.append(bool(diag["contact"]))
            if refine:
                refined.append(float(info["refine_inter_cm3"]))
            if touch is not None:
                met, why = _touch_outcome(info)
                touched.append(met)
                if not met:
                    unmet.append({"frame": f, "reason": why})
            wm.progress_update(i + 1)
            decoded.update()
            log.debug(
                "frame %d (%d/%d): %s, Inter %.1f cm3, min distance %.1f cm%s",
                f,
                i + 1,
                len(frames),
                label,
                diag["inter_cm3"],
                100 * diag["min_distance_m"],
                ", contact" if diag["contact"] else "",
            )
        # 2. Optional temporal smoothing of the reaction
        if args.smooth > 0:
            aa, tr = smooth_poses(
                np.stack([p.axis_angle for p in poses]),
                np.stack([p.transl for p in poses]),
                args.smooth,
            )
            poses = [Pose(a, t) for a, t in zip(aa, tr)]
        decoded.close()
        # 3. Pose and key the reaction on every frame
        keyed = Progress(len(frames), "GNOCHI batch: keyed", unit="frames")
        for i, (f, pose) in enumerate(zip(frames, poses)):
            bridge.write_pose(reaction, pose, ground_scale=scale)
            bridge.keyframe_pose(reaction, f)
            wm.progress_update(len(frames) + i + 1)
            keyed.update()
        keyed.close()
    finally:
        decoded.close()
        wm.progress_end()
        scene.frame_set(frame_was)
    scene.gnochi.conditioning, scene.gnochi.reaction = cond, reaction
    # 4. Save a copy; the session (and the input file) stay as they were
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        bpy.ops.wm.save_as_mainfile(filepath=str(out), copy=True, check_existing=False)
    except RuntimeError as e:
        raise blender_error("--out", out, e, "write") from None
    if _sha256(blend) != sha_in:
        raise RuntimeError(f"internal error: the input {blend} changed during the batch")
    keys = _keyed_frames(reaction, first, last)
    return {
        "frames": len(frames),
        "keys": keys,
        "inter_cm3_mean": float(np.mean(inter)),
        "contact_rate": float(np.mean(contact)),
        "out": str(out),
        "input": str(blend),
        "input_sha256": sha_in,
        "conditioning": cond.name,
        "reaction": reaction.name,
        "first_frame": first,
        "last_frame": last,
        "samples": args.samples,
        "seed": args.seed,
        "candidate": args.candidate,
        "smooth": args.smooth,
        "fix": fix,
        "refine": refine,
        "refine_inter_cm3_max": max(refined) if refined else None,
        "touch": touch,
        "touch_met_rate": float(np.mean(touched)) if touched else None,
        "touch_unmet": unmet,
        "interaction": interaction,
        "labels": labels,
        "seconds": time.perf_counter() - t0,
    }


def _decode_frame(cp, pose_c, z, label, fix, refine, touch, label_contacts):
    """(pose, refine info, {inter_cm3, min_distance_m, contact}) of z decoded with `label`
    against one frame's pose. label_contacts: whether the refine makes the label's contacts
    (a label was asked for); a label drawn for "any" only conditions the decoder, and the
    refine stays the plain one, as on the first frame."""
    if refine and touch is None and not label_contacts and label != "any":
        r = cp.decode(pose_c, z, fix=fix, interaction=label)
        pose, info = cp.refine(pose_c, r.pose)
        return pose, info, cp.measure(pose_c, pose)
    r = cp.decode(pose_c, z, fix=fix, refine=refine, touch=touch, interaction=label)
    return r.pose, r.info, r.diagnostics()


def _touch_outcome(info: dict) -> tuple[bool, str]:
    """(every touch target met, why not: the unmet targets' reasons) from a refine's info."""
    targets = info.get("targets") or []
    why = [
        f"{t['c_region']}:{t['r_region']}: {t['reason'] or 'not met'}"
        for t in targets
        if not t["met"]
    ]
    return not why, "; ".join(why)


def _keyed_frames(obj, first: int, last: int) -> int:
    """How many frames in [first, last] hold a key on the reaction."""
    ad = obj.animation_data
    action = ad.action if ad else None
    if action is None:
        return 0
    from bpy_extras import anim_utils

    frames = set()
    for fc in _fcurves(anim_utils, obj, action):
        frames.update(round(k.co[0]) for k in fc.keyframe_points if first <= k.co[0] <= last)
    return len(frames)


def _fcurves(anim_utils, obj, action):
    """The action's F-curves for this object (layered actions in Blender 4.4+)."""
    slot = getattr(obj.animation_data, "action_slot", None)
    if slot is not None and hasattr(anim_utils, "action_get_channelbag_for_slot"):
        bag = anim_utils.action_get_channelbag_for_slot(action, slot)
        return list(bag.fcurves) if bag is not None else []
    return list(action.fcurves)


def summary_text(r: dict) -> str:
    touch = ""
    if r.get("touch"):
        touch = f", touch {r['touch']} met on {100 * r['touch_met_rate']:.0f}% of frames"
    if r.get("interaction", "any") != "any":
        touch += f", interaction {r['interaction']}"
    return (
        f"GNOCHI batch: {r['frames']} frames ({r['first_frame']}-{r['last_frame']}), "
        f"{r['keys']} keyed, mean Inter {r['inter_cm3_mean']:.1f} cm3, contact rate "
        f"{100 * r['contact_rate']:.0f}%{touch}, {r['seconds']:.1f} s -> {r['out']}"
    )


# --------------------------------------------------------------------- as a script
def _ensure_gnochi_core(here: Path) -> None:
    try:
        import gnochi_core  # noqa: F401  (the enabled extension's wheel, or an install)

        return
    except ImportError:
        pass
    import tempfile
    import zipfile

    wheels = sorted((here / "wheels").glob("gnochi-*.whl"))
    if not wheels:
        raise ImportError(
            "gnochi_core is not importable and no bundled wheel was found: "
            "install and enable the GNOCHI extension"
        )
    dst = tempfile.mkdtemp(prefix="gnochi_core_")
    with zipfile.ZipFile(wheels[-1]) as z:
        z.extractall(dst)
    sys.path.insert(0, dst)


def _addon():
    """This script's add-on package: the enabled extension, or loaded (and registered) from
    this folder."""
    import importlib.util

    here = Path(__file__).resolve().parent
    init = here / "__init__.py"
    for mod in list(sys.modules.values()):
        f = getattr(mod, "__file__", None)
        if f and Path(f).resolve() == init:
            return mod
    _ensure_gnochi_core(here)
    spec = importlib.util.spec_from_file_location(
        "gnochi_copilot", init, submodule_search_locations=[str(here)]
    )
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    mod.register()
    return mod


def _bridge():
    if __package__:
        from . import bridge

        return bridge
    return _addon().bridge


def main(argv: list[str] | None = None) -> int:
    """`blender -b F --python batch.py -- ARGS`: ARGS after the `--`."""
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    try:
        bridge = _bridge()
        from gnochi_core.cli.blender import batch_parser

        args = batch_parser(prog="blender -b F --python batch.py --").parse_args(argv)
    except SystemExit as e:  # argparse already printed its error line (or the help)
        return 2 if e.code else 0
    except ImportError as e:
        print(f"gnochi batch: error: {e}", file=sys.stderr)
        return 1
    from gnochi_core.cli.main import USER_ERRORS, describe_error

    try:
        result = run(args, bridge)
    except USER_ERRORS as e:
        print(f"gnochi batch: error: {describe_error(e)}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result))
    else:
        print(summary_text(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
