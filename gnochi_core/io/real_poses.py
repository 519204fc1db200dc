"""The shipped real pose sets: CMU motion-capture frames retargeted onto the open body (numpy only).

Two sets, written by ``scripts/make_real_poses.py`` in the same gnochi-real-poses/1 format:

* ``benchmark`` (`gnochi_core/assets/poses_real/`): the real-pose benchmark, CMU subjects
  `BENCHMARK_SUBJECTS`, from the shared snippets ``shared/cmu_poses``.
* ``train`` (`gnochi_core/assets/poses_train/`): real poses for training, from the snippets in
  ``data_sources/cmu_train``; disjoint by subject from the benchmark.

Each holds one gnochi-pose/1 JSON per frame, named ``SS_TT_fK`` (CMU subject SS, take TT, frame K
of the snippet). Every pose faces +Z with its pelvis joint above the origin and its lowest vertex
on y = 0 (the root's yaw and horizontal translation removed, its pitch and roll kept).
manifest.json gives the source, the CMU acknowledgment and, per pose, the subject, take, frame
and description (assets_readme.md). Subjects 18-23 (two-person takes, kept for validation) are in
neither set, and the training set holds no benchmark subject.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from gnochi_core.io.posefile import read_pose
from gnochi_core.pose import Pose

__all__ = [
    "REAL_POSES_DIR",
    "TRAIN_POSES_DIR",
    "POSE_SETS",
    "HELD_OUT_SUBJECTS",
    "BENCHMARK_SUBJECTS",
    "MANIFEST_FORMAT",
    "pose_set_dir",
    "pose_subject",
    "real_pose_names",
    "load_real_poses",
    "real_pose_manifest",
    "natural_key",
]

_ASSETS = Path(__file__).resolve().parents[1] / "assets"
REAL_POSES_DIR = _ASSETS / "poses_real"
TRAIN_POSES_DIR = _ASSETS / "poses_train"
#: The sets by name: ``load_real_poses(which=...)``.
POSE_SETS = {"benchmark": REAL_POSES_DIR, "train": TRAIN_POSES_DIR}
#: CMU subjects of the two-person takes (18/19, 20/21, 22/23): never in a real pose set.
HELD_OUT_SUBJECTS = frozenset(range(18, 24))
#: CMU subjects of the benchmark set: never in the training set.
BENCHMARK_SUBJECTS = frozenset({5, 13, 14, 15, 49, 60, 79, 86, 137, 138, 143, 144})
MANIFEST_FORMAT = "gnochi-real-poses/1"
_NAME = re.compile(r"^(\d+)_(\d+)_f(\d+)$")


def natural_key(name: str) -> tuple:
    """Sort key reading digit runs as numbers: ``5_03`` < ``13_05`` < ``137_21``."""
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name))


def pose_set_dir(which: str = "benchmark") -> Path:
    """The folder of a shipped set: "benchmark" or "train"; ValueError for another name."""
    if which not in POSE_SETS:
        raise ValueError(f"unknown real pose set {which!r}; expected one of {sorted(POSE_SETS)}")
    return POSE_SETS[which]


def _folder(folder, which: str) -> Path:
    return pose_set_dir(which) if folder is None else Path(folder)


def pose_subject(name: str) -> int:
    """The CMU subject of a pose name ``SS_TT_fK``."""
    return int(_NAME.match(name).group(1))


def real_pose_names(folder: str | Path | None = None, *, which: str = "benchmark") -> list[str]:
    """The names (file stems) of the poses in `folder` (default: the shipped set `which`), by
    subject, take and frame."""
    folder = _folder(folder, which)
    names = [p.stem for p in folder.glob("*.json") if _NAME.match(p.stem)]
    return sorted(names, key=natural_key)


def load_real_poses(
    folder: str | Path | None = None, *, which: str = "benchmark"
) -> list[tuple[str, Pose]]:
    """``[(name, Pose), ...]`` for every pose of a set (world poses on the open body), in
    `real_pose_names` order. folder: a set's folder (default: the shipped set `which`,
    "benchmark" or "train"). ValueError if the set is missing or holds a held-out subject, and
    for the training set (``which="train"`` or its shipped folder) if it holds a benchmark
    subject."""
    folder = _folder(folder, which)
    names = real_pose_names(folder)
    if not names:
        raise ValueError(
            f"{folder}: no real poses (SS_TT_fK.json); regenerate them with "
            "scripts/make_real_poses.py"
        )
    held = [n for n in names if pose_subject(n) in HELD_OUT_SUBJECTS]
    if held:
        raise ValueError(
            f"{folder}: holds poses of CMU subjects 18-23, which are kept for "
            f"validation: {', '.join(held[:5])}; regenerate the set"
        )
    if which == "train" or folder.resolve() == TRAIN_POSES_DIR.resolve():
        bench = [n for n in names if pose_subject(n) in BENCHMARK_SUBJECTS]
        if bench:
            raise ValueError(
                f"{folder}: the training set holds poses of benchmark subjects: "
                f"{', '.join(bench[:5])}; regenerate it with scripts/make_real_poses.py --set train"
            )
    return [(n, read_pose(folder / f"{n}.json")) for n in names]


def real_pose_manifest(folder: str | Path | None = None, *, which: str = "benchmark") -> dict:
    """A set's manifest.json: source, acknowledgment, and per pose its subject, take, frame
    and the take's description."""
    path = _folder(folder, which) / "manifest.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found; regenerate it with scripts/make_real_poses.py")
    return json.loads(path.read_text(encoding="utf-8"))
