"""Atomic file writes: a temp file in the same folder, fsync, then a rename."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np


def _atomic(path: str | Path, write) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file normal permissions
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write bytes to `path` through a temp file in the same folder and an atomic rename."""
    return _atomic(path, lambda f: f.write(data))


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | Path, obj) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=1, sort_keys=False) + "\n")


def atomic_write_npz(path: str | Path, **arrays) -> Path:
    """np.savez_compressed through a temp file + rename; never leaves a half-written file."""
    return _atomic(path, lambda f: np.savez_compressed(f, **arrays))


def read_versioned(path: str | Path, fmt: str, what: str) -> dict:
    """Read a versioned JSON or TOML file (by suffix: ``.toml`` is TOML) whose top-level
    ``format`` must be `fmt`. Returns the parsed object, ``format`` included.

    Raises FileNotFoundError when `path` is not there, ValueError naming the file and the fix
    when it is not a regular file, not UTF-8, not valid JSON/TOML, not an object, or of
    another format. `what` names the file's role in messages ("region table")."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{what} not found: {path}")
    if not path.is_file():
        raise ValueError(f"{path}: the {what} must be a regular file, not a folder or device")
    toml = path.suffix.lower() == ".toml"
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(
            f"{path}: not a UTF-8 text file; expected the {what} as {'TOML' if toml else 'JSON'}"
        ) from None
    if toml:
        import tomllib

        try:
            obj = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"{path}: not valid TOML ({e})") from None
    else:
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from None
        except RecursionError:
            raise ValueError(f"{path}: JSON nested too deeply to be a {what}") from None
    if not isinstance(obj, dict):
        raise ValueError(
            f"{path}: expected an object with format {fmt!r}, got {type(obj).__name__}"
        )
    if obj.get("format") != fmt:
        raise ValueError(
            f"{path}: format {obj.get('format')!r} is not {fmt!r}; expected a "
            f"{what} (format = {fmt!r})"
        )
    return obj
