"""Atomic file writes (a temp file in the same folder, fsync, then a rename) and the checked
readers of input files: `check_input_file`, `read_json`, `read_versioned`, `read_npz`.

The readers turn what a damaged or wrong input raises (a folder or FIFO where a file should
be, invalid UTF-8 or JSON, JSON nested too deeply, a truncated or damaged zip archive) into
a FileNotFoundError or ValueError whose message names the file, the problem and the fix."""

from __future__ import annotations

import json
import os
import stat
import tempfile
import zipfile
import zlib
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


def check_input_file(path: str | Path, what: str = "file", fix: str = "") -> Path:
    """`path` as a Path when it is a regular file (or a link to one).

    Raises FileNotFoundError when nothing is there, and ValueError when it is a folder or not
    a regular file (a FIFO, a device such as /dev/zero, a socket), which must not be read as
    input. `what` names the file's role ("weights file"); `fix`, when given, ends the
    not-found message."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} not found: {path}" + (f"; {fix}" if fix else "")) from None
    except NotADirectoryError:
        raise FileNotFoundError(
            f"{what} not found: {path} (a parent of this path is a file, not a folder)"
        ) from None
    if stat.S_ISDIR(mode):
        raise ValueError(f"{path}: the {what} is a folder, not a file; give the file itself")
    if not stat.S_ISREG(mode):
        kind = (
            "a FIFO (named pipe)"
            if stat.S_ISFIFO(mode)
            else "a device"
            if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
            else "a socket"
            if stat.S_ISSOCK(mode)
            else "not a regular file"
        )
        raise ValueError(
            f"{path}: the {what} is {kind}, not a regular file; give a file saved on disk"
        )
    return path


def parse_json_text(text: str, source: str, what: str = "JSON file"):
    """json.loads with errors as ValueErrors naming `source` (syntax, nesting too deep)."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(
            f"{source}: not valid JSON ({e.msg} at line {e.lineno}, column {e.colno}); "
            f"fix the syntax or re-create the {what}"
        ) from None
    except RecursionError:
        raise ValueError(
            f"{source}: JSON nested too deeply to be a {what}; re-create the file"
        ) from None


def read_json(path: str | Path, what: str = "JSON file"):
    """Parse a JSON file; `check_input_file`'s errors, then ValueErrors naming the file for
    text that is not UTF-8, not JSON, or nested too deeply."""
    path = check_input_file(path, what)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a UTF-8 text file; expected the {what} as JSON") from None
    return parse_json_text(text, str(path), what)


#: What reading a damaged .npz (a zip archive of .npy files) can raise.
_NPZ_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, MemoryError)


def read_npz(path: str | Path, what: str, fix: str, keys=None) -> dict:
    """Every array (or those of `keys` that are present) of an .npz file, read at once with
    ``allow_pickle=False``: {name: array}.

    Raises `check_input_file`'s errors, and one ValueError naming the file, the problem and
    `fix` (how to re-create it) for a file that is not a zip archive, is truncated or damaged
    (bad CRC, a short member), or holds pickled objects. `what` names the file's role."""
    path = check_input_file(path, what)
    with open(path, "rb") as f:
        head = f.read(4)
    if head[:2] != b"PK":
        raise ValueError(
            f"{path}: not a readable {what}: it is not an .npz archive"
            f"{' (the file is empty)' if not head else ''}; {fix}"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            names = z.files if keys is None else [k for k in keys if k in z.files]
            return {k: z[k] for k in names}
    except _NPZ_ERRORS as e:
        if isinstance(e, ValueError) and "pickle" in str(e):
            problem = "it holds pickled Python objects, which GNOCHI never loads"
        else:
            problem = f"it is truncated or damaged ({type(e).__name__}: {e})"
        raise ValueError(f"{path}: not a readable {what}: {problem}; {fix}") from None


def read_versioned(path: str | Path, fmt: str, what: str) -> dict:
    """Read a versioned JSON or TOML file (by suffix: ``.toml`` is TOML) whose top-level
    ``format`` must be `fmt`. Returns the parsed object, ``format`` included.

    Raises `check_input_file`'s errors, and ValueError naming the file and the fix when it is
    not UTF-8, not valid JSON/TOML, not an object, or of another format. `what` names the
    file's role in messages ("region table")."""
    path = check_input_file(path, what)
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
        obj = parse_json_text(text, str(path), what)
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
