"""A folder of pair files: one ``gnochi-pair/1`` JSON per pair plus ``manifest.json``.

Shared by every producer of base pairs (`gnochi pairs synth`, `gnochi pairs import-bvh`)::

    out/
      manifest.json      {"format": "gnochi-pairs/1", "count": N, "files": [...], ...caller keys}
      pair-00000.json    gnochi-pair/1, world coordinates, meta {source, group, ...}
      ...

Files are written atomically; the manifest last, so a folder with a manifest is complete.
"""

from __future__ import annotations

from pathlib import Path

from gnochi_core.io.posefile import read_pair, write_pair
from gnochi_core.pose import Pair
from gnochi_core.util.files import atomic_write_json, read_versioned

__all__ = ["PAIRS_FORMAT", "write_pairs_dir", "read_pairs_dir", "pair_file_name"]

PAIRS_FORMAT = "gnochi-pairs/1"


def pair_file_name(index: int, prefix: str = "pair") -> str:
    return f"{prefix}-{index:05d}.json"


def write_pairs_dir(
    folder: str | Path, pairs, manifest: dict | None = None, *, prefix: str = "pair"
) -> dict:
    """Write each Pair as ``<prefix>-NNNNN.json`` and then ``manifest.json``.

    manifest: extra JSON-able keys (sources, seeds, take, frames, ...); ``format``, ``count``
    and ``files`` are set here. Returns the manifest written. Old pair files with the same
    prefix that the new set does not overwrite are removed, so the folder matches the manifest.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"{folder} exists and is not a folder")
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    for i, pair in enumerate(pairs):
        if not isinstance(pair, Pair):
            raise ValueError(f"pairs[{i}] is a {type(pair).__name__}, not a Pair")
        name = pair_file_name(i, prefix)
        write_pair(folder / name, pair)
        files.append(name)
    keep = set(files)
    for old in folder.glob(f"{prefix}-[0-9][0-9][0-9][0-9][0-9].json"):
        if old.name not in keep:
            old.unlink()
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
