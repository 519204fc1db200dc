"""A folder of pair files: one ``gnochi-pair/1`` JSON per pair plus ``manifest.json``.

Shared by every producer of base pairs (`gnochi pairs synth`, `gnochi pairs import-bvh`)::

    out/
      manifest.json      {"format": "gnochi-pairs/1", "count": N, "files": [...], ...caller keys}
      pair-00000.json    gnochi-pair/1, world coordinates, meta {source, group, ...}
      ...

Files are written atomically; the manifest last, so a folder with a manifest is complete. A
folder is written only when it is new, empty, or an earlier pairs folder (`plan_pairs_dir`).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from gnochi_core.io.posefile import read_pair, write_pair
from gnochi_core.pose import Pair
from gnochi_core.util.files import atomic_write_json, read_versioned
from gnochi_core.util.outputs import FolderPlan, plan_output_folder

__all__ = [
    "PAIRS_FORMAT",
    "write_pairs_dir",
    "read_pairs_dir",
    "pair_file_name",
    "plan_pairs_dir",
]

PAIRS_FORMAT = "gnochi-pairs/1"
_DATASET_FORMAT = "gnochi-dataset/1"


def pair_file_name(index: int, prefix: str = "pair") -> str:
    return f"{prefix}-{index:05d}.json"


def _earlier_manifest(folder: Path, flag: str) -> list[str]:
    """What the manifest of an earlier pairs folder lists (itself included); [] without one.
    ValueError for a dataset folder: pairs are never written into one."""
    path = folder / "manifest.json"
    if not path.is_file():
        return []
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        return []  # not a pairs manifest: the folder check refuses it as foreign
    fmt = obj.get("format") if isinstance(obj, dict) else None
    if fmt == _DATASET_FORMAT:
        raise ValueError(
            f"{flag} {folder} is a dataset folder ({_DATASET_FORMAT}); pairs are never "
            f"written into one and it is never deleted: choose another {flag}"
        )
    if fmt != PAIRS_FORMAT:
        return []
    files = obj.get("files")
    listed = [f for f in files if isinstance(f, str)] if isinstance(files, list) else []
    return ["manifest.json", *listed]


def plan_pairs_dir(
    folder: str | Path,
    *,
    overwrite: bool = False,
    inputs=(),
    prefix: str = "pair",
    flag: str = "--out",
    verb: str = "pairs",
) -> FolderPlan:
    """Check `folder` before any pair is made (`gnochi_core.util.outputs`): new or empty, or an
    earlier pairs folder (its manifest, the files it lists, ``<prefix>-NNNNN.json``), which is
    replaced only with `overwrite`. A dataset folder or one holding anything else is refused."""
    folder = Path(folder)
    listed = _earlier_manifest(folder, flag) if folder.is_dir() else []
    name = re.compile(rf"^{re.escape(prefix)}-\d{{5,}}\.json$")
    return plan_output_folder(
        folder,
        flag=flag,
        verb=verb,
        overwrite=overwrite,
        owns=lambda rel: bool(name.match(rel)),
        listed=listed,
        record="manifest.json",
        inputs=inputs,
    )


def write_pairs_dir(
    folder: str | Path,
    pairs,
    manifest: dict | None = None,
    *,
    prefix: str = "pair",
    overwrite: bool = False,
    plan: FolderPlan | None = None,
) -> dict:
    """Write each Pair as ``<prefix>-NNNNN.json`` and then ``manifest.json``.

    manifest: extra JSON-able keys (sources, seeds, take, frames, ...); ``format``, ``count``
    and ``files`` are set here. Returns the manifest written. plan: the folder's
    `plan_pairs_dir` (made here with `overwrite` when None). An earlier pairs folder's files
    that the new set does not rewrite are removed, so the folder matches the manifest.
    """
    folder = Path(folder)
    pairs = list(pairs)
    for i, pair in enumerate(pairs):
        if not isinstance(pair, Pair):
            raise ValueError(f"pairs[{i}] is a {type(pair).__name__}, not a Pair")
    if plan is None:
        plan = plan_pairs_dir(folder, overwrite=overwrite, prefix=prefix)
    files = [pair_file_name(i, prefix) for i in range(len(pairs))]
    plan.prepare(files + ["manifest.json"])
    for name, pair in zip(files, pairs):
        write_pair(folder / name, pair)
    out = {"format": PAIRS_FORMAT, **(manifest or {}), "count": len(files), "files": files}
    atomic_write_json(folder / "manifest.json", out)
    return out


def read_pairs_dir(folder: str | Path) -> tuple[list[Pair], dict]:
    """Read a folder written by `write_pairs_dir`: ``(pairs, manifest)``."""
    folder = Path(folder)
    path = folder / "manifest.json"
    if not path.is_file():
        raise FileNotFoundError(f"{folder} has no manifest.json; is it a pairs folder?")
    manifest = read_versioned(path, PAIRS_FORMAT, "pairs folder manifest")
    files = manifest.get("files")
    if not isinstance(files, list):
        raise ValueError(f'{path}: "files" must be a list of pair file names')
    missing = [f for f in files if not (folder / f).is_file()]
    if missing:
        raise ValueError(f"{folder}: the manifest lists missing files {missing[:5]}")
    return [read_pair(folder / f) for f in files], manifest
