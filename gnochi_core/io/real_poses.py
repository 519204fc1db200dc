"""The shipped real pose set: CMU motion-capture frames retargeted onto the open body (numpy only).

`gnochi_core/assets/poses_real/` holds one gnochi-pose/1 JSON per frame, named ``SS_TT_fK``
(CMU subject SS, take TT, frame K of the snippet), written by ``scripts/make_real_poses.py``.
Every pose faces +Z with its pelvis joint above the origin and its lowest vertex on y = 0 (the
root's yaw and horizontal translation removed, its pitch and roll kept). manifest.json gives the
source, the CMU acknowledgment and, per pose, the subject, take, frame and description
(assets_readme.md). Subjects 18-23 (two-person takes, kept for validation) are never in it.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from gnochi_core.io.posefile import read_pose
from gnochi_core.pose import Pose

__all__ = [
    "REAL_POSES_DIR",
    "HELD_OUT_SUBJECTS",
    "MANIFEST_FORMAT",
    "real_pose_names",
    "load_real_poses",
    "real_pose_manifest",
    "natural_key",
]

REAL_POSES_DIR = Path(__file__).resolve().parents[1] / "assets" / "poses_real"
#: CMU subjects of the two-person takes (18/19, 20/21, 22/23): never in the real pose set.
HELD_OUT_SUBJECTS = frozenset(range(18, 24))
MANIFEST_FORMAT = "gnochi-real-poses/1"
_NAME = re.compile(r"^(\d+)_(\d+)_f(\d+)$")


def natural_key(name: str) -> tuple:
    """Sort key reading digit runs as numbers: ``5_03`` < ``13_05`` < ``137_21``."""
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name))


def real_pose_names(folder: str | Path | None = None) -> list[str]:
    """The names (file stems) of the real poses, by subject, take and frame."""
    folder = REAL_POSES_DIR if folder is None else Path(folder)
    names = [p.stem for p in folder.glob("*.json") if _NAME.match(p.stem)]
    return sorted(names, key=natural_key)


def load_real_poses(folder: str | Path | None = None) -> list[tuple[str, Pose]]:
    """``[(name, Pose), ...]`` for every real pose (world poses on the open body), in
    `real_pose_names` order. ValueError if the set is missing or holds a held-out subject."""
    folder = REAL_POSES_DIR if folder is None else Path(folder)
    names = real_pose_names(folder)
    if not names:
        raise ValueError(
            f"{folder}: no real poses (SS_TT_fK.json); regenerate them with "
            "scripts/make_real_poses.py"
        )
    held = [n for n in names if int(_NAME.match(n).group(1)) in HELD_OUT_SUBJECTS]
    if held:
        raise ValueError(
            f"{folder}: holds poses of CMU subjects 18-23, which are kept for "
            f"validation: {', '.join(held[:5])}; regenerate the set"
        )
    return [(n, read_pose(folder / f"{n}.json")) for n in names]


def real_pose_manifest(folder: str | Path | None = None) -> dict:
    """The set's manifest.json: source, acknowledgment, and per pose its subject, take, frame
    and the take's description."""
    folder = REAL_POSES_DIR if folder is None else Path(folder)
    path = folder / "manifest.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found; regenerate it with scripts/make_real_poses.py")
    return json.loads(path.read_text(encoding="utf-8"))
