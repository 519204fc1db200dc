"""Write a shipped real pose set (gnochi_core/assets/poses_real/ or poses_train/) from CMU snippets.

Two sets (``--set``), the same code and format:

* ``benchmark`` (default): the real-pose benchmark, gnochi_core/assets/poses_real/, from the
  shared snippets ``../shared/cmu_poses`` next to the repository (its README gives the source and
  the frames picked).
* ``train``: real poses for training, gnochi_core/assets/poses_train/, from
  ``data_sources/cmu_train`` (README.md and takes.json there give the source, the frames kept and
  the frames dropped). Benchmark subjects are refused, so the two sets are disjoint by subject.

Input: a folder of single-person CMU takes ``SS_TT.bvh`` (cgspeed's 31-joint skeleton, Y up).
Every frame of every take goes through the project's own BVH import
(`gnochi_core.io.bvh_pose.import_bvh_poses`: `read_bvh`, `bvh_to_rig`, bone-map detection and
the `Retargeter`, as ``gnochi pose import-bvh`` and ``gnochi pairs import-bvh`` use) onto the
open body. Frames that takes.json lists under ``dropped`` are left out.

Each pose is then normalized (`normalize_pose`): turned about the vertical so that it faces +Z
(the root's yaw removed), moved so that its pelvis joint is above the origin, and lifted so that
its lowest vertex is on the floor, y = 0. The root's pitch and roll and every other joint are
kept as captured. Angles are rounded to 1e-6 rad and translations to 1e-6 m.

Output: one gnochi-pose/1 JSON per frame, ``SS_TT_fK.json`` (K = the frame's index in the
snippet, 0-based), and manifest.json (source, acknowledgment, and per pose the subject, take,
frame and the take's description). Pose files of an earlier run that this run does not write
are removed. CMU subjects 18-23 (the two-person takes, kept for validation) are refused.

    .venv/bin/python scripts/make_real_poses.py [--set benchmark|train] [--src DIR] [--out DIR]
        [--sheet X.png] [--sheet-every K] [--sheet-cols N]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

from gnochi_core.body.model import Body
from gnochi_core.body.registry import load_body_data
from gnochi_core.io.bvh_pose import frame_names, import_bvh_poses
from gnochi_core.io.posefile import write_pose
from gnochi_core.io.real_poses import (
    BENCHMARK_SUBJECTS,
    HELD_OUT_SUBJECTS,
    MANIFEST_FORMAT,
    REAL_POSES_DIR,
    TRAIN_POSES_DIR,
    natural_key,
)
from gnochi_core.pose import Pose
from gnochi_core.util.files import atomic_write_json

REPO = Path(__file__).resolve().parents[1]
SRC = REPO.parent / "shared" / "cmu_poses"
TRAIN_SRC = REPO / "data_sources" / "cmu_train"
SOURCE = {
    "database": "CMU Graphics Lab Motion Capture Database, http://mocap.cs.cmu.edu",
    "conversion": "cgspeed MotionBuilder-friendly BVH",
    "repository": "https://github.com/una-dinosauria/cmu-mocap",
    "commit": "1eb6cbdd0db2ae3f8ae76c8f39c9282b90ebe635",
    "files": "cmuconvert-mb2-*/SS/SS_TT.bvh (6 frames per take, see the snippets' README)",
    "licence": "free for all uses",
    "acknowledgment": "The data used in this project was obtained from mocap.cs.cmu.edu. The "
    "database was created with funding from NSF EIA-0196217.",
}
#: Per set: the default snippets folder and output folder, the subjects refused besides 18-23
#: (with why), the manifest's source and any extra manifest fields.
SETS = {
    "benchmark": {
        "src": SRC,
        "out": REAL_POSES_DIR,
        "refused": (frozenset(), ""),
        "source": SOURCE,
        "extra": {},
    },
    "train": {
        "src": TRAIN_SRC,
        "out": TRAIN_POSES_DIR,
        "refused": (BENCHMARK_SUBJECTS, "benchmark subjects (gnochi_core/assets/poses_real)"),
        "source": {
            **SOURCE,
            "files": "cmuconvert-mb2-*/SS/SS_TT.bvh (frames kept and dropped: "
            "data_sources/cmu_train/takes.json)",
        },
        "extra": {
            "set": "train",
            "excluded_subjects": "CMU 18-23 (validation) and every benchmark subject "
            "(poses_real): " + ", ".join(str(s) for s in sorted(BENCHMARK_SUBJECTS)),
        },
    },
}
TAKE = re.compile(r"^(\d+)_(\d+)$")
DECIMALS = 6


def takes(src: Path, refused=(frozenset(), "")) -> list[tuple[Path, int, str]]:
    """(file, subject, take) of each SS_TT.bvh in src; SystemExit for held-out subjects, for
    the subjects in refused = (subjects, why), or for names that are not SS_TT."""
    extra, why = refused
    out, held, other = [], [], []
    for path in sorted(src.glob("*.bvh"), key=lambda p: natural_key(p.stem)):
        m = TAKE.match(path.stem)
        if not m:
            raise SystemExit(f"{path}: expected a CMU take named SS_TT.bvh (subject_take)")
        subject = int(m.group(1))
        if subject in HELD_OUT_SUBJECTS:
            held.append(path.name)
        elif subject in extra:
            other.append(path.name)
        out.append((path, subject, path.stem))
    if held:
        raise SystemExit(
            f"refusing CMU subjects 18-23 (two-person takes kept for validation): "
            f"{', '.join(held)}; remove them from {src}"
        )
    if other:
        raise SystemExit(f"refusing {why}: {', '.join(other)}; remove them from {src}")
    if not out:
        raise SystemExit(f"no SS_TT.bvh files in {src}")
    return out


def take_index(src: Path) -> dict[str, dict]:
    """{take: entry} from the snippets' takes.json (empty when there is none)."""
    path = src / "takes.json"
    if not path.is_file():
        return {}
    return {t["take"]: t for t in json.loads(path.read_text(encoding="utf-8"))["takes"]}


def descriptions(src: Path) -> dict[str, str]:
    """{take: description} from the snippets' takes.json, else from their README table (empty
    when there is neither)."""
    index = take_index(src)
    if index:
        return {take: t["description"] for take, t in index.items()}
    readme = src / "README.md"
    if not readme.is_file():
        return {}
    rows = re.findall(
        r"^\| `(\d+_\d+)\.bvh` \| [^|]+\| [^|]+\| ([^|]+)\|", readme.read_text(), re.M
    )
    return {take: desc.strip() for take, desc in rows}


def dropped(src: Path) -> dict[str, set[int]]:
    """{take: frames to leave out} from the snippets' takes.json (``dropped``: {frame: why})."""
    return {take: {int(k) for k in t.get("dropped", {})} for take, t in take_index(src).items()}


def rounded(pose: Pose) -> Pose:
    return Pose(np.round(pose.axis_angle, DECIMALS), np.round(pose.transl, DECIMALS), pose.body)


def render_sheet(path: Path, body: Body, named: list[tuple[str, Pose]], ncols: int = 8) -> None:
    from gnochi_core.render import GREY
    from gnochi_core.render.grid import render_grid
    from gnochi_core.render.png import write_png

    scenes = [
        [
            {
                "vertices": body.forward(p.axis_angle, p.transl).vertices,
                "faces": body.faces,
                "color": GREY,
                "name": n,
            }
        ]
        for n, p in named
    ]
    labels = [n.upper() for n, _ in named]
    write_png(
        path,
        render_grid(
            scenes, ncols=ncols, cell=(200, 300), labels=labels, label_scale=1, supersample=2
        ),
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--set", choices=sorted(SETS), default="benchmark", help="which set (default benchmark)"
    )
    ap.add_argument(
        "--src", type=Path, default=None, help="folder of SS_TT.bvh takes (default: the set's)"
    )
    ap.add_argument("--out", type=Path, default=None, help="output folder (default: the set's)")
    ap.add_argument("--sheet", type=Path, default=None, help="also write a contact sheet PNG")
    ap.add_argument("--sheet-every", type=int, default=7, help="every k-th pose goes on the sheet")
    ap.add_argument("--sheet-cols", type=int, default=8, help="contact sheet columns")
    args = ap.parse_args(argv)
    spec = SETS[args.set]
    src = spec["src"] if args.src is None else args.src
    out = spec["out"] if args.out is None else args.out
    if not src.is_dir():
        raise SystemExit(f"{src}: no such folder; pass --src DIR with the CMU BVH snippets")

    body = Body(load_body_data("open"))
    found = takes(src, spec["refused"])
    desc, drop = descriptions(src), dropped(src)
    named, entries = [], []
    for path, subject, take in found:
        poses, info = import_bvh_poses(path, body, at_origin=True)
        if info["preset"] != "cmu":
            raise SystemExit(f"{path}: detected bone map {info['preset']!r}, expected 'cmu'")
        names = frame_names(take, info["frames"], info["num_frames"])
        for frame, name, pose in zip(info["frames"], names, poses):
            if frame in drop.get(take, ()):
                continue
            named.append((name, rounded(pose)))
            entries.append(
                {
                    "name": name,
                    "subject": subject,
                    "take": take,
                    "frame": int(frame),
                    "description": desc.get(take, ""),
                }
            )
    out.mkdir(parents=True, exist_ok=True)
    keep = {f"{n}.json" for n, _ in named} | {"manifest.json"}
    for old in out.glob("*.json"):
        if old.name not in keep:
            old.unlink()
    for name, pose in named:
        write_pose(out / f"{name}.json", pose)
    atomic_write_json(
        out / "manifest.json",
        {
            "format": MANIFEST_FORMAT,
            **spec["extra"],
            "count": len(named),
            "body": "open",
            "normalized": "faces +Z, pelvis joint above the origin, lowest vertex on y = 0; root "
            "pitch/roll kept",
            "source": spec["source"],
            "poses": entries,
        },
    )

    low = [float(body.forward(p.axis_angle, p.transl).vertices[:, 1].min()) for _, p in named]
    size = sum((out / f"{n}.json").stat().st_size for n, _ in named)
    print(
        f"wrote {len(named)} poses from {len({e['take'] for e in entries})} takes to "
        f"{out} ({size / 1024:.0f} KB); lowest vertex y in [{min(low):.2e}, "
        f"{max(low):.2e}] m"
    )
    if args.sheet is not None:
        render_sheet(args.sheet, body, named[:: max(1, args.sheet_every)], ncols=args.sheet_cols)
        print(f"wrote {args.sheet}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
