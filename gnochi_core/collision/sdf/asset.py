"""The fast part SDF's asset: the `gnochi-part-sdf/1` file format, its path and its loader.

The asset (`gnochi_core/assets/open_body_sdf.npz`, baked by ``scripts/bake_part_sdf.py``
through `gnochi_core.collision.sdf.bake`) holds, for each of the 24 joints, a grid in the
joint's rest-aligned local frame of the signed distance to the surface that joint
influences, and the closest rest face of every node. `load_part_sdf` checks the file and
builds the `PartSDF` (`gnochi_core.collision.sdf.fast`) that evaluates it.
"""

from __future__ import annotations

import json
from pathlib import Path

from gnochi_core.collision.sdf.fast import PartSDF
from gnochi_core.util.files import read_npz

__all__ = ["PART_SDF_FORMAT", "load_part_sdf", "part_sdf_path"]

PART_SDF_FORMAT = "gnochi-part-sdf/1"
_KEYS = (
    "spacing",
    "compand",
    "origins",
    "shapes",
    "value_offsets",
    "values",
    "face_grid",
    "rest_joints",
    "parents",
    "rest_vertices",
    "faces",
    "weight_index",
    "weight_value",
)


#: How to re-create a damaged part SDF file.
_REBAKE = (
    "re-create it with `python scripts/bake_part_sdf.py` (needs the [train] extra); for the "
    "shipped asset, reinstall gnochi"
)


def part_sdf_path() -> Path:
    """The shipped asset, ``gnochi_core/assets/open_body_sdf.npz``."""
    return Path(__file__).resolve().parents[2] / "assets" / "open_body_sdf.npz"


def load_part_sdf(path=None) -> "PartSDF":
    """Load a `gnochi-part-sdf/1` file (default: the shipped open-body asset)."""
    p = part_sdf_path() if path is None else Path(path)
    if not p.exists():
        raise FileNotFoundError(
            f"part SDF asset not found: {p}; bake it with "
            "`python scripts/bake_part_sdf.py` (needs the [train] extra)"
        )
    z = read_npz(p, "part SDF file", _REBAKE)
    fmt = str(z["format"]) if "format" in z else "<missing>"
    if fmt != PART_SDF_FORMAT:
        raise ValueError(
            f"{p}: part SDF format {fmt!r} is not {PART_SDF_FORMAT!r}; "
            "re-bake it with `python scripts/bake_part_sdf.py`"
        )
    missing = [k for k in _KEYS if k not in z]
    if missing:
        raise ValueError(f"{p}: part SDF file lacks {missing}; re-bake it")
    arrays = {k: z[k] for k in _KEYS}
    try:
        meta = json.loads(str(z["meta"])) if "meta" in z else {}
    except (json.JSONDecodeError, RecursionError) as e:
        raise ValueError(f"{p}: part SDF meta is not valid JSON ({e}); {_REBAKE}") from None
    sha = str(z["body_sha256"]) if "body_sha256" in z else ""
    return PartSDF(arrays, meta=meta, body_sha256=sha)
