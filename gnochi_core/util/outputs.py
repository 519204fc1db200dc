"""May a command write here? The one check every `gnochi` verb runs before it writes anything.

The rules (README, "What we promise"):

- An output is never one of the command's inputs, even with ``--overwrite``: paths are
  compared as files (`os.path.samefile`: the same device and inode, through symlinks and
  hard links), not as strings.
- An existing file is replaced only with ``--overwrite``.
- An output folder is written when it is new or empty. A folder that holds an earlier output
  of the same verb (its record file, the files that record lists, and files named the way the
  verb names its outputs) is replaced only with ``--overwrite``, and then the earlier files
  the new run does not write are removed, so nothing stale is left. A folder that holds
  anything else is refused, with or without ``--overwrite``: nothing the verb did not write
  is replaced or deleted.

Every check runs before the first write; `FolderPlan.prepare` makes the changes once the
verb has checked everything else. Refusals are ValueError (an input, a foreign folder) or
FileExistsError (an earlier output without ``--overwrite``), each one line naming the path
and the flag.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

__all__ = [
    "FolderPlan",
    "check_output_file",
    "input_clash",
    "plan_output_folder",
    "same_file",
]

#: Leftovers of an interrupted atomic write (`util.files`: ".NAME.XXXXXXXX.tmp").
_TMP = re.compile(r"^\.(?P<name>.+)\.[^.]+\.(?:tmp|part)$")


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """True when `a` and `b` are the same existing file (device and inode, symlinks followed)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def input_clash(path: str | os.PathLike, inputs: Iterable) -> Path | None:
    """The first of `inputs` that `path` is (as a file), or None."""
    for inp in inputs:
        if inp is not None and same_file(path, inp):
            return Path(inp)
    return None


def _refuse_input(path: Path, inp: Path, flag: str, doing: str = "writes over") -> None:
    what = f"{flag} {path}" if flag else str(path)
    same = "" if Path(os.path.abspath(path)) == Path(os.path.abspath(inp)) else f" ({inp})"
    raise ValueError(
        f"{what} is one of this command's inputs{same}; gnochi never {doing} its own "
        f"input, even with --overwrite: choose another {flag or 'output path'}"
    )


def check_output_file(
    path: str | os.PathLike, *, flag: str, overwrite: bool, inputs: Iterable = ()
) -> Path:
    """Before writing the file `path` (given by `flag`, e.g. "--out"): ValueError when it is one
    of `inputs` or a folder, FileExistsError when it exists and `overwrite` is False."""
    path = Path(path)
    inp = input_clash(path, inputs)
    if inp is not None:
        _refuse_input(path, inp, flag)
    if path.is_dir():
        raise ValueError(f"{flag} {path} is a folder; give a file path")
    if os.path.lexists(path) and not overwrite:
        raise FileExistsError(
            f"{flag} {path} already exists; pass --overwrite to replace it, or choose "
            f"another {flag}"
        )
    return path


@dataclass
class FolderPlan:
    """An output folder that passed `plan_output_folder`: `earlier` are the files of an
    earlier output there (relative POSIX paths), `record` the earlier record file among them."""

    folder: Path
    earlier: list[str] = field(default_factory=list)
    record: str | None = None

    def prepare(self, writes: Iterable[str]) -> list[str]:
        """Make the folder and remove what the earlier output left that this run does not
        write (`writes`: relative paths), the earlier record first, so an interrupted run never
        looks complete. Returns the removed paths. Folders left empty are removed too."""
        keep = {str(w) for w in writes}
        self.folder.mkdir(parents=True, exist_ok=True)
        stale = [r for r in self.earlier if r not in keep and r != self.record]
        if self.record in self.earlier:  # the record goes first, even when it is rewritten
            stale.insert(0, self.record)
        parents = set()
        for rel in stale:
            p = self.folder / rel
            if rel.endswith("/"):
                parents.add(Path(rel))
            elif os.path.lexists(p):
                os.unlink(p)
            parents.update(q for q in Path(rel).parents if str(q) != ".")
        for d in sorted(parents, key=lambda q: len(q.parts), reverse=True):
            try:
                (self.folder / d).rmdir()  # only when empty
            except OSError:
                pass
        return stale


def _walk(folder: Path) -> list[str]:
    """Every file, symlink and empty folder under `folder`, as relative POSIX paths (empty
    folders end in "/"); symlinked folders are entries, never followed."""
    out = []
    for root, dirs, files in os.walk(folder, followlinks=False):
        rel_root = Path(root).relative_to(folder)
        for d in list(dirs):
            if os.path.islink(os.path.join(root, d)):
                out.append((rel_root / d).as_posix())
                dirs.remove(d)
        for f in files:
            out.append((rel_root / f).as_posix())
        if not dirs and not files and root != str(folder):
            out.append(rel_root.as_posix() + "/")
    return sorted(out)


def _owned(rel: str, owns: Callable[[str], bool], listed: set[str]) -> bool:
    if rel in listed or owns(rel):
        return True
    head, _, name = rel.rpartition("/")
    m = _TMP.match(name)
    if m is None:
        return False
    inner = f"{head}/{m['name']}" if head else m["name"]
    return inner in listed or owns(inner)


def plan_output_folder(
    folder: str | os.PathLike,
    *,
    flag: str,
    verb: str,
    overwrite: bool,
    owns: Callable[[str], bool],
    listed: Iterable[str] = (),
    record: str | None = None,
    inputs: Iterable = (),
) -> FolderPlan:
    """Check the output folder `folder` of `gnochi VERB` before anything is written.

    owns(rel): whether a relative POSIX path is named the way the verb names its outputs
    (a folder is asked with a trailing "/"); listed: what the earlier output's record lists
    (the record included, when it is the verb's own); record: the record's name.
    Raises ValueError for a file where the folder should be, for a folder holding anything the
    verb did not write, or when an earlier output's file is one of `inputs`; FileExistsError
    for an earlier output without `overwrite`. Creates nothing."""
    folder = Path(folder)
    where = f"{flag} {folder}"
    if os.path.lexists(folder) and not folder.is_dir():
        raise ValueError(f"{where} is a file, not a folder; choose a folder path")
    if not folder.is_dir():
        return FolderPlan(folder)
    listed = {str(x) for x in listed}
    entries = _walk(folder)
    foreign = [e for e in entries if not _owned(e, owns, listed)]
    if foreign:
        more = f" (and {len(foreign) - 1} more)" if len(foreign) > 1 else ""
        raise ValueError(
            f"{where} holds {foreign[0].rstrip('/')}{more}, which `gnochi {verb}` did not "
            "write; gnochi writes only into a new or empty folder or over its own earlier "
            f"output, and never deletes anything else: choose another {flag}"
        )
    files = [e for e in entries if not e.endswith("/")]
    for rel in files:
        inp = input_clash(folder / rel, inputs)
        if inp is not None:
            _refuse_input(folder / rel, inp, flag, "replaces")
    if files and not overwrite:
        more = f" and {len(files) - 1} more" if len(files) > 1 else ""
        raise FileExistsError(
            f"{where} already holds an earlier `gnochi {verb}` output ({files[0]}{more}); "
            f"pass --overwrite to replace it (its stale files are removed), or choose "
            f"another {flag}"
        )
    return FolderPlan(folder, files + [e for e in entries if e.endswith("/")], record)
