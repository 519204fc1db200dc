"""`gnochi pose import-bvh TAKE.bvh --out DIR [--frames A-B] [--overwrite]`: frames of a
single-performer BVH take as gnochi-pose/1 files.

The take goes through `gnochi_core.io.bvh_pose.import_bvh_poses` (the bone map is detected as in
``gnochi pairs import-bvh``: CMU, Mixamo, MPFB, Rigify, SMPL names). One file per frame,
``DIR/<take>_f<frame>.json`` (0-based frame numbers, zero-padded to the take's length). The
poses keep the take's placement unless --at-origin stands each one at the origin facing +Z.
Existing files are never replaced without --overwrite; every write is atomic.
"""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path

from gnochi_core.cli.argtypes import scale as scale_type
from gnochi_core.cli.main import add_json_flag

log = logging.getLogger(__name__)

_RANGE = re.compile(r"^\s*(\d+)\s*(?:-\s*(\d+)\s*)?$")


def add_arguments(p):
    sub = p.add_subparsers(dest="pose_verb", required=True, metavar="SUBVERB")
    b = sub.add_parser(
        "import-bvh",
        help="frames of a BVH take as pose files",
        description="frames of a single-performer BVH take as gnochi-pose/1 files",
    )
    b.add_argument("bvh", type=Path, help="the take (.bvh)")
    b.add_argument("--out", type=Path, required=True, help="output folder")
    b.add_argument(
        "--frames", default=None, help="A-B (inclusive) or N, 0-based; default: every frame"
    )
    b.add_argument("--overwrite", action="store_true", help="replace existing pose files")
    b.add_argument(
        "--at-origin",
        action="store_true",
        help="face +Z with the pelvis above the origin and the lowest vertex on y = 0",
    )
    b.add_argument(
        "--scale",
        type=scale_type("--scale"),
        default="auto",
        help="metres per BVH unit, or 'auto' (default)",
    )
    b.add_argument("--up", default="y", choices=("y", "z"), help="the file's up axis")
    b.add_argument("--body", default="open", help="'open' (default), 'smpl' or a body file")
    add_json_flag(b)
    b.set_defaults(_pose=_run_import_bvh)


def run(args) -> dict:
    return args._pose(args)


def parse_frame_range(text: str, flag: str = "--frames") -> list[int]:
    """``"A-B"`` (inclusive) or ``"N"`` -> frame numbers; ValueError naming `flag`."""
    m = _RANGE.match(str(text))
    if not m:
        raise ValueError(
            f"{flag} must be A-B (first and last frame, inclusive, 0-based) or N, "
            f"got {str(text)[:40]!r}"
        )
    from gnochi_core.io.bvh import MAX_FRAMES

    def frame(digits: str) -> int:  # a number too long to parse is out of range anyway
        return int(digits) if len(digits) <= 30 else MAX_FRAMES

    a = frame(m.group(1))
    b = a if m.group(2) is None else frame(m.group(2))
    if max(a, b) >= MAX_FRAMES:
        raise ValueError(
            f"{flag} {text[:40]}: frames are numbered 0 to {MAX_FRAMES - 1:,} at most "
            f"(a take holds at most {MAX_FRAMES:,} frames)"
        )
    if b < a:
        raise ValueError(
            f"{flag} {text}: the last frame comes before the first; write A-B with A <= B"
        )
    return list(range(a, b + 1))


def parse_scale(text):
    """'auto' or a positive float (the parser's `--scale` type already checked a string)."""
    if text == "auto" or isinstance(text, float):
        return text
    import argparse

    try:
        return scale_type("--scale")(text)
    except argparse.ArgumentTypeError as e:
        raise ValueError(f"--scale: {e}") from None


def check_bvh_path(path: Path, flag: str = "") -> None:
    """FileNotFoundError / ValueError for a missing file or one not named .bvh; `flag` (e.g.
    "--pose") starts the message."""
    from gnochi_core.util.files import check_input_file

    where = f"{flag} {path}" if flag else str(path)
    if not path.exists():
        raise FileNotFoundError(f"{where}: BVH file not found")
    check_input_file(path, f"{flag} BVH file" if flag else "BVH file")
    if path.suffix.lower() != ".bvh":
        raise ValueError(f"{where}: expected a .bvh file")


def _run_import_bvh(args) -> dict:
    from gnochi_core.io.bvh_pose import (
        as_body,
        frame_names,
        import_bvh_poses,
        load_take,
        select_frames,
    )
    from gnochi_core.io.posefile import write_pose
    from gnochi_core.util.outputs import check_output_file

    check_bvh_path(args.bvh)
    scale = parse_scale(args.scale)
    bvh = load_take(args.bvh)
    frames = None if args.frames is None else parse_frame_range(args.frames)
    idx = select_frames(frames, bvh.num_frames, args.bvh, "--frames")
    names = [f"{n}.json" for n in frame_names(args.bvh.stem, idx, bvh.num_frames)]
    if args.out.exists() and not args.out.is_dir():
        raise ValueError(f"--out {args.out} is a file, not a folder; choose a folder path")
    for n in names:  # never an input, even with --overwrite (a link to the take)
        check_output_file(args.out / n, flag="--out", overwrite=True, inputs=[args.bvh])
    clash = [n for n in names if os.path.lexists(args.out / n)]
    if clash and not args.overwrite:
        raise FileExistsError(
            f"{args.out} already holds {clash[0]}"
            f"{f' (and {len(clash) - 1} more)' if len(clash) > 1 else ''}; "
            "choose another --out or pass --overwrite"
        )
    body = as_body(args.body)
    poses, info = import_bvh_poses(
        args.bvh, body, frames=idx, at_origin=args.at_origin, scale=scale, up=args.up, bvh=bvh
    )
    args.out.mkdir(parents=True, exist_ok=True)
    for name, pose in zip(names, poses):
        write_pose(args.out / name, pose)
    log.info("wrote %d poses to %s (bone map %s)", len(names), args.out, info["preset"])
    return {
        "bvh": str(args.bvh),
        "out": str(args.out),
        "preset": info["preset"],
        "num_frames": info["num_frames"],
        "frames": info["frames"],
        "files": names,
        "at_origin": bool(args.at_origin),
        "frame_time": info["frame_time"],
        "leg_ratio": info["leg_ratio"],
    }


def format_text(r: dict) -> str:
    f = r["frames"]
    span = (
        f"frame {f[0]}"
        if len(f) == 1
        else f"frames {f[0]}-{f[-1]}"
        if f == list(range(f[0], f[-1] + 1))
        else f"{len(f)} frames"
    )
    return (
        f"{len(r['files'])} poses from {r['bvh']} ({span} of {r['num_frames']}, bone map "
        f"{r['preset']}) -> {r['out']}/{r['files'][0]}" + (" ..." if len(f) > 1 else "")
    )
