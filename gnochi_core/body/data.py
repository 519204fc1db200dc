"""BodyData: the frozen, versioned description of an SMPL-compatible body.

Loading lives beside the dataclass (`from_npz`, `gnochi_core.body.smpl_loader`), never inside
the model constructor. Shapes:

- v_template: (V, 3) float64, rest T-pose, metres, SMPL frame (Y up, faces +Z, left = +X)
- faces: (F, 3) int64, outward-oriented triangles
- weights: (V, 24) float64, LBS weights, rows sum to 1
- J_regressor: (24, V) float64, joint locations = J_regressor @ vertices
- parents: (24,) int64, SMPL's parents
- shapedirs: (V, 3, K) float64 or None, linear shape directions (betas)
- posedirs: (V, 3, P) float64 or None, SMPL pose correctives over 207 = 23*9 features
- capsules: (24, 7) float64 or None, per joint [a_xyz, b_xyz, radius] in the joint frame
  (set by gnochi_core.collision.capsules when the body asset is baked)
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from gnochi_core.body.skeleton import NUM_JOINTS, PARENTS

BODY_FORMAT = "gnochi-body/1"
#: How to re-create a damaged body file (in error messages).
BODY_FIX = (
    "re-create it (`python scripts/bake_open_body.py` for the open body, or export the "
    "body again); reinstall gnochi if it is the shipped asset"
)


@dataclass(frozen=True)
class BodyData:
    v_template: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    J_regressor: np.ndarray
    parents: np.ndarray = field(default_factory=lambda: PARENTS.copy())
    shapedirs: np.ndarray | None = None
    posedirs: np.ndarray | None = None
    capsules: np.ndarray | None = None
    kind: str = "open"
    beta_names: tuple[str, ...] = ()
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        validate_body_data(self)

    @property
    def num_vertices(self) -> int:
        return int(self.v_template.shape[0])

    @property
    def num_betas(self) -> int:
        return 0 if self.shapedirs is None else int(self.shapedirs.shape[2])

    def with_capsules(self, capsules: np.ndarray) -> "BodyData":
        return replace(self, capsules=np.asarray(capsules, dtype=np.float64))

    # ------------------------------------------------------------------ files
    def to_npz(self, path: str | Path) -> None:
        """Write atomically (temp file + rename)."""
        arrays = {
            "format": np.array(BODY_FORMAT),
            "v_template": self.v_template,
            "faces": self.faces,
            "weights": self.weights,
            "J_regressor": self.J_regressor,
            "parents": self.parents,
            "kind": np.array(self.kind),
            "beta_names": np.array(json.dumps(list(self.beta_names))),
            "meta": np.array(json.dumps(self.meta, sort_keys=True)),
        }
        for name in ("shapedirs", "posedirs", "capsules"):
            value = getattr(self, name)
            if value is not None:
                arrays[name] = value
        from gnochi_core.util.files import atomic_write_npz

        atomic_write_npz(path, **arrays)

    @classmethod
    def from_npz(cls, path: str | Path) -> "BodyData":
        from gnochi_core.util.files import read_npz

        path = Path(path)
        z = read_npz(path, "body file", BODY_FIX)
        fmt = str(z["format"]) if "format" in z else "<missing>"
        if fmt != BODY_FORMAT:
            raise ValueError(
                f"{path}: body format {fmt!r} is not {BODY_FORMAT!r}; re-bake it with "
                "`python scripts/bake_open_body.py` or load SMPL with --body smpl"
            )
        missing = [
            k for k in ("v_template", "faces", "weights", "J_regressor", "parents") if k not in z
        ]
        if missing:
            raise ValueError(f"{path}: body file lacks {missing}")
        opt = {
            k: np.asarray(z[k], dtype=np.float64) if k in z else None
            for k in ("shapedirs", "posedirs", "capsules")
        }
        try:
            beta_names = tuple(json.loads(str(z["beta_names"]))) if "beta_names" in z else ()
            meta = json.loads(str(z["meta"])) if "meta" in z else {}
        except (json.JSONDecodeError, RecursionError) as e:
            raise ValueError(f"{path}: body beta_names or meta is not valid JSON ({e})") from None
        return cls(
            v_template=np.asarray(z["v_template"], dtype=np.float64),
            faces=np.asarray(z["faces"], dtype=np.int64),
            weights=np.asarray(z["weights"], dtype=np.float64),
            J_regressor=np.asarray(z["J_regressor"], dtype=np.float64),
            parents=np.asarray(z["parents"], dtype=np.int64),
            kind=str(z["kind"]) if "kind" in z else "open",
            beta_names=beta_names,
            meta=meta,
            **opt,
        )


def validate_body_data(d: BodyData) -> None:
    """Raise ValueError naming the first inconsistent array."""
    v = d.v_template
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"v_template must be (V, 3), got {v.shape}")
    nv = v.shape[0]
    checks = [
        ("faces", d.faces, (None, 3)),
        ("weights", d.weights, (nv, NUM_JOINTS)),
        ("J_regressor", d.J_regressor, (NUM_JOINTS, nv)),
        ("parents", d.parents, (NUM_JOINTS,)),
    ]
    if d.shapedirs is not None:
        checks.append(("shapedirs", d.shapedirs, (nv, 3, None)))
    if d.posedirs is not None:
        checks.append(("posedirs", d.posedirs, (nv, 3, (NUM_JOINTS - 1) * 9)))
    if d.capsules is not None:
        checks.append(("capsules", d.capsules, (NUM_JOINTS, 7)))
    for name, arr, shape in checks:
        arr = np.asarray(arr)
        if arr.ndim != len(shape) or any(
            s is not None and s != a for s, a in zip(shape, arr.shape, strict=False)
        ):
            raise ValueError(f"body {name} must have shape {shape} (None = any), got {arr.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError("body v_template contains NaN or inf")
    if d.faces.size and (d.faces.min() < 0 or d.faces.max() >= nv):
        raise ValueError("body faces index vertices out of range")
    if d.shapedirs is not None and len(d.beta_names) not in (0, d.shapedirs.shape[2]):
        raise ValueError("beta_names must name every shape direction")
