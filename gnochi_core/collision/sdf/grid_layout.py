"""Layout of the fast part SDF's per-part grids in its flat arrays (numpy only; runs in Blender).

`PartSDF` (`gnochi_core.collision.sdf.fast`) decodes the asset into one flat value array
and one flat closest-face array. A `_Part` record says where one part's grids lie in them,
their local boxes and the part's bounding sphere; `_PartRows` holds the same fields as
arrays, one row per part or per (point, part) pair. The kernels of
`gnochi_core.collision.sdf.kernels` read both.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: number of parts: one per SMPL joint
_NJ = 24


@dataclass(frozen=True)
class _Part:
    base: int  # offset of the NaN-padded value grid in the flat value array
    s0: int
    s1: int
    origin: np.ndarray  # (3,) padded-grid origin, local frame
    hi: np.ndarray  # (3,) largest padded grid coordinate a lookup may take
    fbase: int  # offset of the (unpadded) face grid in the flat face array
    fs0: int
    fs1: int
    forigin: np.ndarray  # (3,) unpadded origin, local frame
    fhi: np.ndarray  # (3,) int, last node index per axis
    centre: np.ndarray  # (3,) box centre, local frame
    radius: float
    box: tuple  # (lo (3,), hi (3,)) float32, local frame: where the face grid has a nearest node


@dataclass(frozen=True)
class _PartRows:
    """The `_Part` fields a rigid lookup needs, one row per part (or, after `take`, per
    (point, part) pair): `trilinear` reads them as it reads one `_Part`, so a whole batch of
    pairs on different parts is one call."""

    base: np.ndarray  # (k,) int64
    s0: np.ndarray  # (k,) int64
    s1: np.ndarray  # (k,) int64
    origin: np.ndarray  # (k, 3) float32
    hi: np.ndarray  # (k, 3) float32
    box_lo: np.ndarray  # (k, 3) float32
    box_hi: np.ndarray  # (k, 3) float32

    @classmethod
    def of(cls, parts) -> "_PartRows":
        return cls(
            base=np.array([p.base for p in parts], dtype=np.int64),
            s0=np.array([p.s0 for p in parts], dtype=np.int64),
            s1=np.array([p.s1 for p in parts], dtype=np.int64),
            origin=np.stack([p.origin for p in parts]),
            hi=np.stack([p.hi for p in parts]),
            box_lo=np.stack([p.box[0] for p in parts]),
            box_hi=np.stack([p.box[1] for p in parts]),
        )

    def take(self, idx: np.ndarray) -> "_PartRows":
        return _PartRows(*(getattr(self, f).take(idx, axis=0) for f in self.__dataclass_fields__))
