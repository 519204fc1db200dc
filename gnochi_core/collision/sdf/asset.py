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

import numpy as np

from gnochi_core.collision.sdf.fast import PartSDF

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


def part_sdf_path() -> Path:
    """The shipped asset, ``gnochi_core/assets/open_body_sdf.npz``."""
    return Path(__file__).resolve().parents[2] / "assets" / "open_body_sdf.npz"


def load_part_sdf(path=None) -> "PartSDF":
    """Load a `gnochi-part-sdf/1` file (default: the shipped open-body asset)."""
    p = part_sdf_path() if path is None else Path(path)
    if not p.is_file():
        raise FileNotFoundError(
            f"part SDF asset not found: {p}; bake it with "
            "`python scripts/bake_part_sdf.py` (needs the [train] extra)"
        )
    with np.load(p, allow_pickle=False) as z:
        fmt = str(z["format"]) if "format" in z.files else "<missing>"
        if fmt != PART_SDF_FORMAT:
            raise ValueError(
                f"{p}: part SDF format {fmt!r} is not {PART_SDF_FORMAT!r}; "
                "re-bake it with `python scripts/bake_part_sdf.py`"
            )
        missing = [k for k in _KEYS if k not in z.files]
        if missing:
            raise ValueError(f"{p}: part SDF file lacks {missing}; re-bake it")
        arrays = {k: z[k] for k in _KEYS}
        meta = json.loads(str(z["meta"])) if "meta" in z.files else {}
        sha = str(z["body_sha256"]) if "body_sha256" in z.files else ""
    return PartSDF(arrays, meta=meta, body_sha256=sha)
