"""Resolve a body spec ("open", "smpl", or a file path) to BodyData, with a cache.

- ``None`` / ``"open"``: the shipped open body, ``gnochi_core/assets/open_body.npz``
  (baked from the anny package; Apache-2.0 code, CC0 MakeHuman/MPFB2 assets).
- ``"smpl"``: the SMPL model at ``$GNOCHI_SMPL_PATH`` (a file the user downloaded).
- a ``.npz`` holding ``gnochi-body/1``: `BodyData.from_npz`.
- a ``.pkl``, or a ``.npz`` with SMPL's keys: `load_smpl`.

Bodies are cached by resolved path (and the file's size and mtime, so a re-baked file is
re-read). Cached arrays are shared between callers, so they are made read-only: copy an
array before changing it (``np.array(body.v_template)``).
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from gnochi_core.body.data import BODY_FIX, BODY_FORMAT, BodyData
from gnochi_core.body.smpl_loader import SMPL_HELP, load_smpl
from gnochi_core.util.files import check_input_file, read_npz

__all__ = ["load_body_data", "open_body_path", "resolve_body_path", "clear_body_cache", "SMPL_ENV"]

SMPL_ENV = "GNOCHI_SMPL_PATH"
_ARRAY_FIELDS = (
    "v_template",
    "faces",
    "weights",
    "J_regressor",
    "parents",
    "shapedirs",
    "posedirs",
    "capsules",
)


def open_body_path() -> Path:
    """Path of the shipped open body asset (it may not exist in a fresh source tree)."""
    return Path(__file__).resolve().parent.parent / "assets" / "open_body.npz"


def resolve_body_path(spec: str | os.PathLike | None = None) -> Path:
    """The file a body spec names, resolved; raises FileNotFoundError with the fix."""
    if spec is None or str(spec) == "open":
        path = open_body_path()
        if not path.is_file():
            raise FileNotFoundError(
                f"the open body asset is missing: {path}; re-bake it with "
                "`python scripts/bake_open_body.py` (needs the [bake] extra), or reinstall gnochi"
            )
        return path
    if str(spec) == "smpl":
        value = os.environ.get(SMPL_ENV, "").strip()
        if not value:
            raise FileNotFoundError(f"--body smpl needs ${SMPL_ENV}, which is not set. {SMPL_HELP}")
        path = Path(value).expanduser()
        if not path.exists():
            raise FileNotFoundError(
                f"${SMPL_ENV} points to {path}, which does not exist. {SMPL_HELP}"
            )
        if path.is_dir():
            raise ValueError(
                f"${SMPL_ENV} points to {path}, which is a folder; set it to the model file "
                "itself (e.g. .../SMPL_NEUTRAL.pkl or .npz)"
            )
        check_input_file(path, f"SMPL model (${SMPL_ENV})")
        return path.resolve()
    path = Path(spec).expanduser()
    if path.suffix.lower() not in (".npz", ".pkl"):
        raise ValueError(
            f"unknown body {str(spec)!r}: expected 'open', 'smpl', a gnochi-body/1 .npz, "
            "or an SMPL .pkl / .npz path"
        )
    check_input_file(path, "body file", "see assets_readme.md")
    return path.resolve()


def load_body_data(spec: str | os.PathLike | None = None, *, num_betas: int = 10) -> BodyData:
    """BodyData for a body spec: None/"open", "smpl", or a path (.npz / .pkl).

    num_betas only applies to SMPL files (the first K shape directions are kept).
    The result is cached and its arrays are read-only.
    """
    path = resolve_body_path(spec)
    st = path.stat()
    return _load_cached(str(path), st.st_size, st.st_mtime_ns, int(num_betas))


def clear_body_cache() -> None:
    _load_cached.cache_clear()


@functools.lru_cache(maxsize=8)
def _load_cached(path: str, size: int, mtime_ns: int, num_betas: int) -> BodyData:
    del size, mtime_ns  # part of the cache key only
    p = Path(path)
    if p.suffix.lower() == ".pkl" or not _is_gnochi_body(p):
        body = load_smpl(p, num_betas=num_betas)
    else:
        body = BodyData.from_npz(p)
    for name in _ARRAY_FIELDS:
        arr = getattr(body, name)
        if isinstance(arr, np.ndarray):
            arr.flags.writeable = False
    return body


def _is_gnochi_body(path: Path) -> bool:
    """True for a gnochi-body npz; False for an SMPL-style npz; ValueError otherwise."""
    z = read_npz(path, "body file", BODY_FIX)
    files = set(z)
    if "format" in files:
        fmt = str(z["format"])
        if fmt == BODY_FORMAT:
            return True
        raise ValueError(f"{path}: body format {fmt!r} is not {BODY_FORMAT!r}")
    if {"v_template", "kintree_table"} <= files:
        return False
    raise ValueError(
        f"{path}: neither a {BODY_FORMAT} file (no 'format' key) nor an SMPL model "
        f"(no v_template/kintree_table); found keys {sorted(files)}"
    )
