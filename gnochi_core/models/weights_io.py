"""Weights files: ``.npz`` with a format version, a kind, a JSON config and the parameters.

Layout of a ``gnochi-weights/1`` file (read with ``np.load(allow_pickle=False)``):

- ``__format__``: ``"gnochi-weights/1"``
- ``__kind__``: ``"prior"`` | ``"cvae"`` | ``"capfix"``
- ``__config__``: JSON of the model config (`config.PriorConfig`, ...), which fixes every shape
- ``__meta__``: JSON of free metadata (training config, data set, steps, seconds, code version)
- one array per parameter, named as the torch state dict (see `arch`); float32 on disk

A file with another version, another kind, a missing or unexpected array, or a shape that does
not match its config is refused with a ValueError that names the problem and the fix.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gnochi_core.models.arch import KINDS, config_class, expected_shapes
from gnochi_core.models.config import config_from_json, config_to_json
from gnochi_core.util.files import atomic_write_npz, read_npz

#: Overrides the shipped weights folder.
WEIGHTS_ENV = "GNOCHI_WEIGHTS"

WEIGHTS_FORMAT = "gnochi-weights/1"
_RESERVED = ("__format__", "__kind__", "__config__", "__meta__")
_FIX = "retrain it with `gnochi train` or re-export it with this version of gnochi"
#: A file that cannot be read at all (truncated, damaged, not an archive).
_REDO = (
    "re-create it with `gnochi train` (or copy it again); for the shipped weights, reinstall gnochi"
)


@dataclass(frozen=True)
class Weights:
    """A validated weights file: kind, config (dataclass), arrays (name -> ndarray), meta."""

    kind: str
    config: object
    arrays: dict
    meta: dict
    path: str = ""

    def digest(self) -> str:
        return arrays_digest(self.arrays)


def arrays_digest(arrays: dict) -> str:
    """sha256 over names, shapes and float32 bytes (identifies a network's parameters)."""
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(np.asarray(arrays[k], dtype=np.float32))
        h.update(k.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def check_arrays(kind: str, cfg, arrays: dict, where: str) -> None:
    """Raise ValueError unless `arrays` holds exactly the parameters of `kind` built from `cfg`."""
    want = expected_shapes(kind, cfg)
    missing = sorted(set(want) - set(arrays))
    unexpected = sorted(set(arrays) - set(want))
    wrong = sorted(
        f"{k}: file {tuple(np.shape(arrays[k]))}, config {want[k]}"
        for k in set(want) & set(arrays)
        if tuple(np.shape(arrays[k])) != want[k]
    )
    problems = []
    if missing:
        problems.append(f"missing arrays {missing[:6]}{' ...' if len(missing) > 6 else ''}")
    if unexpected:
        problems.append(
            f"unexpected arrays {unexpected[:6]}{' ...' if len(unexpected) > 6 else ''}"
        )
    if wrong:
        problems.append(f"mismatched shapes {wrong[:6]}{' ...' if len(wrong) > 6 else ''}")
    if problems:
        raise ValueError(
            f"{where}: {kind} weights do not match their config: "
            + "; ".join(problems)
            + f". The file is damaged or stale: {_FIX}"
        )
    for k, a in arrays.items():
        a = np.asarray(a)
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise ValueError(f"{where}: {kind} array {k!r} contains NaN or inf; {_FIX}")


def save_weights(
    path: str | Path, kind: str, config, arrays: dict, meta: dict | None = None
) -> Path:
    """Validate and write a weights file atomically; floats are stored as float32."""
    if kind not in KINDS:
        raise ValueError(f"unknown weights kind {kind!r}; expected one of {KINDS}")
    if not isinstance(config, config_class(kind)):
        raise ValueError(
            f"{kind} weights need a {config_class(kind).__name__}, got {type(config).__name__}"
        )
    clean = {}
    for k, v in arrays.items():
        if k in _RESERVED:
            raise ValueError(f"array name {k!r} is reserved")
        a = np.asarray(v)
        clean[k] = a.astype(np.float32) if a.dtype.kind == "f" else a
    check_arrays(kind, config, clean, str(path))
    header = {
        "__format__": np.array(WEIGHTS_FORMAT),
        "__kind__": np.array(kind),
        "__config__": np.array(config_to_json(config)),
        "__meta__": np.array(json.dumps(meta or {}, sort_keys=True, default=_json_default)),
    }
    return atomic_write_npz(path, **header, **clean)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def load_weights(path: str | Path, kind: str | None = None) -> Weights:
    """Read and validate a weights file; `kind` (if given) must match the file's kind."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"weights file not found: {path}; train one with `gnochi train` "
            "or omit --weights to use the shipped weights"
        )
    z = read_npz(path, "weights file", _REDO)
    files = set(z)
    fmt = str(z["__format__"]) if "__format__" in files else "<missing>"
    if fmt != WEIGHTS_FORMAT:
        raise ValueError(f"{path}: weights format {fmt!r} is not {WEIGHTS_FORMAT!r}; {_FIX}")
    for key in ("__kind__", "__config__"):
        if key not in files:
            raise ValueError(f"{path}: weights file lacks {key!r}; {_FIX}")
    file_kind = str(z["__kind__"])
    if file_kind not in KINDS:
        raise ValueError(f"{path}: unknown weights kind {file_kind!r}; expected one of {KINDS}")
    if kind is not None and file_kind != kind:
        raise ValueError(f"{path}: holds {file_kind} weights, but {kind} weights were expected")
    cfg = config_from_json(config_class(file_kind), str(z["__config__"]), f"{path}: config")
    try:
        meta = json.loads(str(z["__meta__"])) if "__meta__" in files else {}
    except (json.JSONDecodeError, RecursionError) as e:
        raise ValueError(f"{path}: __meta__ is not valid JSON ({e}); {_FIX}") from None
    arrays = {k: np.asarray(v) for k, v in z.items() if k not in _RESERVED}
    check_arrays(file_kind, cfg, arrays, str(path))
    return Weights(kind=file_kind, config=cfg, arrays=arrays, meta=meta, path=str(path))


def default_weights_dir() -> Path:
    """``$GNOCHI_WEIGHTS`` when set, else the shipped ``gnochi_core/assets/weights``."""
    env = os.environ.get(WEIGHTS_ENV, "").strip()
    if env:
        return Path(env).expanduser()
    return Path(__file__).resolve().parents[1] / "assets" / "weights"
