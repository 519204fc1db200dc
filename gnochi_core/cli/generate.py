"""`gnochi generate --pose P --samples N --seed S --out O [--no-fix] [--no-refine] [--touch T]
[--interaction L]`.

Every reaction is exact-refined (`Copilot.refine`: exact Inter <= 1 cm³, contact kept) unless
--no-refine; --refine, the default, is accepted too. --interaction L decodes every reaction
for the interaction L (`Copilot.interactions`: "any", the default, or a label of
label-conditioned weights), and the refine then also makes L's declared contacts.

Writes into O: sample_NNN.json (R's world pose, gnochi-pose/1), sample_NNN.glb (C purple + R
green), sheet.png (all samples), summary.json (the --json object). O must be new, empty or
an earlier `gnochi generate` output; an earlier output is replaced only with --overwrite, and
then its files this run does not write (samples beyond the new count, frame folders, the
sheet) are removed. A folder holding anything else is refused (`gnochi_core.util.outputs`).
Everything is checked before the first file is written.

P may be a single-performer BVH take (``--pose take.bvh --frame N`` or ``--frames A-B``,
0-based; a one-frame take needs neither): each chosen frame is imported as
``gnochi pose import-bvh`` does (`gnochi_core.io.bvh_pose`, the take's own placement) and gets
its own folder O/frame_NNNN/ with the layout above plus conditioning.json (the imported pose);
O/summary.json lists the frames. Every frame uses the same seed, so the same latents.
"""

from __future__ import annotations

import json
import logging
import re
import time
from pathlib import Path

from gnochi_core.cli.argtypes import add_refine_flags, whole

log = logging.getLogger(__name__)

#: Upper bound of --samples: `gnochi_core.copilot.copilot.MAX_SAMPLES` (kept equal by a test;
#: importing the copilot here would slow every `gnochi` start).
MAX_SAMPLES = 1000


def add_arguments(p):
    p.add_argument(
        "--pose",
        required=True,
        help="conditioning pose file, a shipped example name, or a BVH take (.bvh)",
    )
    which = p.add_mutually_exclusive_group()
    which.add_argument(
        "--frame",
        type=int,  # checked against the take, so the message gives its frame range
        default=None,
        help="the frame of a .bvh --pose (0-based)",
    )
    which.add_argument(
        "--frames",
        default=None,
        help="frames A-B (inclusive, 0-based) of a .bvh --pose, one folder each",
    )
    p.add_argument(
        "--samples",
        type=whole("--samples", 1, MAX_SAMPLES),
        default=8,
        help=f"number of reactions (1..{MAX_SAMPLES})",
    )
    p.add_argument("--seed", type=whole("--seed", 0, 4294967295), default=0)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--no-fix", dest="fix", action="store_false", help="skip CapFix")
    add_refine_flags(p, "R, C held fixed")
    p.add_argument(
        "--interaction",
        default="any",
        help="the interaction to decode: 'any' (default: the copilot chooses per sample) or a "
        "label of the weights (e.g. hug; an unknown one lists the valid ones)",
    )
    p.add_argument(
        "--touch",
        help="contact targets C_REGION:R_REGION[,...] (regions of gnochi_core/body/regions.toml, "
        "e.g. left_shoulder_top:right_palm) or an interaction label; the refine then also "
        "pulls each target within 1 cm, or says per reaction why it could not (needs the refine)",
    )
    p.add_argument("--weights", default=None, help="weights folder (default: the shipped weights)")
    p.add_argument("--body", default="open", help="'open' (default), 'smpl', or a body file")
    p.add_argument(
        "--metrics",
        choices=("auto", "exact", "estimate"),
        default="auto",
        help="exact voxel metrics need the [train] extra (igl); estimate is numpy-only",
    )
    p.add_argument("--no-png", dest="png", action="store_false", help="skip the contact sheet")
    p.add_argument(
        "--overwrite", action="store_true", help="replace files of an earlier run in --out"
    )


def pair_metrics(body, pose_c, pose_r, mode: str, estimate: dict | None = None) -> dict:
    """Inter, IoU, min distance, contact: exact (igl) when available/asked, else the estimate."""
    if mode in ("auto", "exact"):
        try:
            from gnochi_core.collision.metrics.check import check_pair

            m = check_pair(body, pose_c, pose_r)
        except ImportError as e:  # igl is in the [train] extra, not in the numpy-only runtime
            if mode == "exact":
                raise ValueError(
                    f"--metrics exact needs the [train] extra ({e}); pip install -e '.[train]'"
                ) from None
        else:
            return {k: m[k] for k in ("inter_cm3", "iou", "min_distance_m", "contact")} | {
                "metrics": "exact"
            }
    return dict(estimate) | {"metrics": "estimate"}


_SAMPLE = r"sample_\d{3,}\.(?:json|glb)|sheet\.png|summary\.json"
_OWN = re.compile(
    rf"^(?:{_SAMPLE}|frame_\d{{4,}}/(?:{_SAMPLE}|conditioning\.json)|frame_\d{{4,}}/)$"
)


def _is_summary(path: Path) -> bool:
    """Whether `path` reads as a `gnochi generate` summary.json."""
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        return False
    return isinstance(obj, dict) and "seed" in obj and ("samples" in obj or "frames" in obj)


def plan_generate_out(args, inputs=()):
    """Check --out before anything is generated (`gnochi_core.util.outputs`)."""
    from gnochi_core.util.outputs import plan_output_folder

    out = Path(args.out)
    summary = out / "summary.json"
    return plan_output_folder(
        out,
        flag="--out",
        verb="generate",
        overwrite=args.overwrite,
        owns=lambda rel: bool(_OWN.match(rel)) and (rel != "summary.json" or _is_summary(summary)),
        record="summary.json",
        inputs=inputs,
    )


def check_samples(n: int) -> None:
    if not 1 <= n <= MAX_SAMPLES:
        raise ValueError(
            f"--samples must be 1..{MAX_SAMPLES}, got {n}; for more, run again with another --seed"
        )


def pose_inputs(args) -> list[Path]:
    """The files this run reads (--pose, --body, the weights): no output may replace them."""
    files = [Path(args.pose)]
    if args.body not in (None, "open", "smpl"):
        files.append(Path(args.body))
    if args.weights:
        files += sorted(Path(args.weights).glob("*.npz"))
    return files


def _sample_names(n: int, png: bool) -> list[str]:
    names = [f"sample_{i:03d}{ext}" for i in range(n) for ext in (".json", ".glb")]
    return names + ["summary.json"] + (["sheet.png"] if png else [])


def _write_reactions(cp, pose_c, reactions, args, out: Path) -> tuple[list[dict], str | None]:
    """Each reaction's pose, GLB and metrics into `out`, and the sheet: (samples, png path)."""
    from gnochi_core.io.posefile import write_pose
    from gnochi_core.render import GREEN, PURPLE
    from gnochi_core.render.glb import write_glb
    from gnochi_core.util.progress import Progress

    oc = cp.body.forward(pose_c.axis_angle, pose_c.transl)
    mesh_c = {
        "vertices": oc.vertices,
        "faces": cp.body.faces,
        "color": PURPLE,
        "name": "conditioning",
    }
    samples, scenes, labels = [], [], []
    bar = Progress(len(reactions), "gnochi generate: measured and wrote", unit="reactions")
    for r in reactions:
        vr = cp.body.forward(r.pose.axis_angle, r.pose.transl).vertices
        mesh_r = {"vertices": vr, "faces": cp.body.faces, "color": GREEN, "name": "reaction"}
        est = {
            "inter_cm3": r.inter_cm3,
            "iou": r.iou,
            "min_distance_m": r.min_distance_m,
            "contact": r.contact,
        }
        m = pair_metrics(cp.body, pose_c, r.pose, args.metrics, est)
        d = r.to_dict() | m
        samples.append(d)
        write_pose(out / f"sample_{r.index:03d}.json", r.pose)
        write_glb(out / f"sample_{r.index:03d}.glb", [mesh_c, mesh_r])
        scenes.append([mesh_c, mesh_r])
        labels.append(f"#{r.index} {m['inter_cm3']:.0f}cm3 {100 * m['min_distance_m']:.1f}cm")
        bar.update()
    bar.close()
    png = None
    if args.png:
        from gnochi_core.render.grid import render_grid
        from gnochi_core.render.png import write_png

        ncols = min(4, len(scenes))
        write_png(out / "sheet.png", render_grid(scenes, ncols=ncols, labels=labels))
        png = str(out / "sheet.png")
    return samples, png


def run(args) -> dict:
    if args.touch is not None:
        from gnochi_core.synth.contacts import label_names, parse_touch

        if args.touch not in label_names():
            parse_touch(args.touch)  # a bad region fails here, before anything is loaded
        if not args.refine:
            raise ValueError(
                "--touch needs the exact refine, which makes the contact; drop --no-refine"
            )
    if str(args.pose).lower().endswith(".bvh"):
        return _run_bvh(args)
    if args.frame is not None or args.frames is not None:
        raise ValueError(
            f"--frame/--frames pick frames of a BVH take, but --pose {args.pose} is "
            "not a .bvh file; drop them or pass a .bvh take"
        )
    from gnochi_core.copilot.copilot import Copilot
    from gnochi_core.io.examples import resolve_pose
    from gnochi_core.util.files import atomic_write_json

    check_samples(args.samples)
    plan = plan_generate_out(args, pose_inputs(args))
    pose_c = resolve_pose(args.pose)
    t0 = time.perf_counter()
    cp = Copilot.from_files(body=args.body, weights=args.weights)
    cp.check_interaction(args.interaction)
    reactions = cp.generate(
        pose_c,
        n=args.samples,
        seed=args.seed,
        fix=args.fix,
        refine=args.refine,
        touch=args.touch,
        interaction=args.interaction,
    )
    seconds = time.perf_counter() - t0
    plan.prepare(_sample_names(len(reactions), args.png))
    samples, png = _write_reactions(cp, pose_c, reactions, args, args.out)
    result = {
        "pose": str(args.pose),
        "seed": args.seed,
        "fix": args.fix,
        "refine": args.refine,
        "interaction": args.interaction,
        "samples": samples,
        "seconds": seconds,
        "out": str(args.out),
    }
    if png is not None:
        result["png"] = png
    atomic_write_json(args.out / "summary.json", result)
    return result


def _bvh_frames(args, path: Path, num_frames: int):
    """(frame indices, the flag that chose them) for a .bvh --pose."""
    from gnochi_core.cli.pose import parse_frame_range
    from gnochi_core.io.bvh_pose import select_frames

    if args.frame is not None:
        return select_frames(args.frame, num_frames, path, "--frame"), "--frame"
    if args.frames is not None:
        return select_frames(
            parse_frame_range(args.frames), num_frames, path, "--frames"
        ), "--frames"
    if num_frames == 1:
        return select_frames(0, 1, path), "--frame"
    raise ValueError(
        f"--pose {path}: the take has {num_frames} frames; choose one with "
        f"--frame N or several with --frames A-B (0-based, valid 0-{num_frames - 1})"
    )


def _run_bvh(args) -> dict:
    from gnochi_core.cli.pose import check_bvh_path
    from gnochi_core.copilot.copilot import Copilot
    from gnochi_core.io.bvh_pose import import_bvh_poses, load_take
    from gnochi_core.io.posefile import write_pose
    from gnochi_core.util.files import atomic_write_json
    from gnochi_core.util.progress import Progress

    path = Path(args.pose)
    check_bvh_path(path, "--pose")
    bvh = load_take(path)
    idx, _ = _bvh_frames(args, path, bvh.num_frames)
    check_samples(args.samples)
    folders = [f"frame_{int(f):04d}" for f in idx]
    names = _sample_names(args.samples, args.png) + ["conditioning.json"]
    plan = plan_generate_out(args, pose_inputs(args))  # refuse before anything is written
    t0 = time.perf_counter()
    cp = Copilot.from_files(body=args.body, weights=args.weights)
    cp.check_interaction(args.interaction)
    poses, info = import_bvh_poses(path, cp.body, frames=idx, bvh=bvh)
    plan.prepare([f"{d}/{n}" for d in folders for n in names] + ["summary.json"])
    frames = []
    bar = Progress(len(idx), f"gnochi generate: {path.name}", unit="frames")
    for f, folder, pose_c in zip(idx, folders, poses):
        out = args.out / folder
        out.mkdir(parents=True, exist_ok=True)
        t1 = time.perf_counter()
        reactions = cp.generate(
            pose_c,
            n=args.samples,
            seed=args.seed,
            fix=args.fix,
            refine=args.refine,
            touch=args.touch,
            interaction=args.interaction,
        )
        seconds = time.perf_counter() - t1
        write_pose(out / "conditioning.json", pose_c)
        samples, png = _write_reactions(cp, pose_c, reactions, args, out)
        one = {
            "pose": str(args.pose),
            "frame": int(f),
            "seed": args.seed,
            "fix": args.fix,
            "refine": args.refine,
            "samples": samples,
            "seconds": seconds,
            "out": str(out),
        }
        if png is not None:
            one["png"] = png
        atomic_write_json(out / "summary.json", one)
        frames.append(one)
        bar.update()
    bar.close()
    result = {
        "pose": str(args.pose),
        "bvh": {
            "preset": info["preset"],
            "num_frames": info["num_frames"],
            "frame_time": info["frame_time"],
        },
        "frames": frames,
        "seed": args.seed,
        "fix": args.fix,
        "refine": args.refine,
        "seconds": time.perf_counter() - t0,
        "out": str(args.out),
    }
    atomic_write_json(args.out / "summary.json", result)
    return result


def _table(r: dict) -> list[str]:
    head = f"{'#':>3} {'Inter cm3':>10} {'IoU e3':>8} {'min dist cm':>12} {'contact':>8} {'prior E':>8}"
    lines = [head]
    for s in r["samples"]:
        lines.append(
            f"{s['index']:3d} {s['inter_cm3']:10.2f} {1e3 * s['iou']:8.3f} "
            f"{100 * s['min_distance_m']:12.2f} {'yes' if s['contact'] else 'no':>8} "
            f"{s['prior_energy']:8.2f}"
        )
    return lines


def format_text(r: dict) -> str:
    if "frames" in r:
        lines = []
        for fr in r["frames"]:
            lines.append(
                f"frame {fr['frame']} of {r['pose']}: {len(fr['samples'])} reactions "
                f"(seed {r['seed']}, CapFix {'on' if r['fix'] else 'off'}, refine "
                f"{'on' if r['refine'] else 'off'}) in {fr['seconds']:.2f} s; metrics: "
                f"{fr['samples'][0]['metrics']}"
            )
            lines += _table(fr)
        lines.append(
            f"wrote {r['out']}/frame_*/conditioning.json, sample_*.json, sample_*.glb"
            + (", sheet.png" if r["frames"] and "png" in r["frames"][0] else "")
            + f"; {r['out']}/summary.json"
        )
        return "\n".join(lines)
    lines = [
        f"{len(r['samples'])} reactions to {r['pose']} (seed {r['seed']}, "
        f"CapFix {'on' if r['fix'] else 'off'}, refine {'on' if r['refine'] else 'off'}) "
        f"in {r['seconds']:.2f} s; metrics: {r['samples'][0]['metrics']}"
    ]
    lines += _table(r)
    lines.append(
        f"wrote {r['out']}/sample_*.json, sample_*.glb" + (", sheet.png" if "png" in r else "")
    )
    return "\n".join(lines)
