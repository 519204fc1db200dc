"""`gnochi` console script: one sub-command per verb (docs/contracts.md, "CLI verbs").

Each verb lives in its own module `gnochi_core.cli.<verb>` exposing `add_arguments(parser)` and
`run(args) -> dict`. `--json` prints the returned dict as one JSON object on stdout; logs and
progress go to stderr. User errors (bad values, missing or unreadable files, damaged archives,
refused pickles, inputs too deep or too large, an optional extra this install lacks) print one
line naming the file, the problem and the fix, and exit 2; `-v` adds the traceback. Ctrl-C
exits 130 with one line (a verb may add how to resume: its INTERRUPT_NOTE).
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import sys

# verb -> (module, help)
VERBS: dict[str, tuple[str, str]] = {
    "body": ("body", "pose the body; write a GLB mesh and a PNG picture"),
    "pose": ("pose", "single-person poses: import frames of a BVH take as pose files"),
    "check": ("check", "intersection volume, IoU, min distance, contact of a pair"),
    "resolve": ("resolve", "SDF penalty resolver on a pair"),
    "pairs": ("pairs", "procedural / BVH base pairs: synth, import-bvh, show"),
    "dataset": ("dataset", "build, inspect and show datasets"),
    "train": ("train", "train the pose prior, the cVAE or CapFix"),
    "eval": ("eval", "the paper's Table 1 metrics"),
    "generate": ("generate", "reaction poses for a conditioning pose"),
    "interpolate": ("interpolate", "latent interpolation between two reactions"),
    "bench": ("bench", "performance figures with baselines measured in the same run"),
    "blender": ("blender", "build the Blender extension; headless batch"),
}


def add_json_flag(parser: argparse.ArgumentParser) -> None:
    """`--json` for a nested sub-verb (`gnochi pairs synth ... --json`); keeps the verb's default."""
    parser.add_argument(
        "--json",
        action="store_true",
        default=argparse.SUPPRESS,
        help="print one JSON object on stdout",
    )


def build_parser() -> argparse.ArgumentParser:
    from gnochi_core.cli.argtypes import OneLineParser

    ap = OneLineParser(prog="gnochi", description="GNOCHI pose copilot")
    ap.add_argument("-v", "--verbose", action="store_true", help="debug logging on stderr")
    sub = ap.add_subparsers(dest="verb", required=True, metavar="VERB")
    for verb, (mod, help_) in VERBS.items():
        module = importlib.import_module(f"gnochi_core.cli.{mod}")
        p = sub.add_parser(verb, help=help_, description=help_)
        p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        module.add_arguments(p)
        p.set_defaults(_module=mod)
    return ap


def _jsonable(o):
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o)}")


def describe_error(e: BaseException) -> str:
    """One line for a user error: what went wrong, on which file, and the fix."""
    import errno
    import pickle
    import zipfile

    if isinstance(e, OSError) and not isinstance(e, (FileNotFoundError, FileExistsError)):
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        fixes = {
            errno.ENOTDIR: "a parent of this path is a file, not a folder; choose another path",
            errno.ENAMETOOLONG: "a name in this path is too long (most file systems allow 255 "
            "bytes per name); choose a shorter one",
            errno.EACCES: "permission denied; choose a path you can write, or fix its permissions",
            errno.EISDIR: "this is a folder; give a file path",
            errno.ENOSPC: "the disk is full; free space and rerun",
            errno.EROFS: "the file system is read-only; choose another path",
        }
        fix = fixes.get(e.errno, e.strerror or str(e))
        return f"{where}{fix}"
    if isinstance(e, FileExistsError) and getattr(e, "filename", None):
        return (
            f"{e.filename} already exists; pass --overwrite to replace it, or choose another path"
        )
    if isinstance(e, zipfile.BadZipFile):
        return f"{e} (a truncated or damaged .npz/.zip file); re-create or re-download the file"
    if isinstance(e, (pickle.UnpicklingError, EOFError)):
        return f"refused to load a pickle: {e or 'it ends early'}; give an unmodified model file"
    if isinstance(e, RecursionError):
        return "the input is nested too deeply to be a GNOCHI file (JSON, BVH hierarchy or pickle)"
    if isinstance(e, OverflowError):
        return f"a number in the input is too large ({e}); check the file or flag values"
    if isinstance(e, MemoryError):
        return "not enough memory for this input; use a smaller input or a coarser setting"
    return str(e)


#: What a user's input can raise besides ValueError; each becomes one line and exit code 2.
USER_ERRORS = (ValueError, OSError, EOFError, RecursionError, OverflowError, MemoryError)


def main(argv: list[str] | None = None) -> int:
    import pickle
    import zipfile

    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # argparse printed its one-line error (or the help)
        return e.code if isinstance(e.code, int) else 2
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(message)s",
        stream=sys.stderr,
    )
    module = importlib.import_module(f"gnochi_core.cli.{args._module}")
    try:
        result = module.run(args)
    except KeyboardInterrupt:
        note = getattr(module, "INTERRUPT_NOTE", "")
        print(f"gnochi {args.verb}: interrupted{'; ' + note if note else ''}", file=sys.stderr)
        return 130
    except (*USER_ERRORS, zipfile.BadZipFile, pickle.UnpicklingError, ModuleNotFoundError) as e:
        line = describe_error(e)
        if isinstance(e, ModuleNotFoundError):
            from gnochi_core.cli.argtypes import missing_extra

            line = missing_extra(e, args.verb)
            if line is None:  # not an optional extra: a bug, shown with its traceback
                raise
        if args.verbose:
            import traceback

            traceback.print_exc()
        print(f"gnochi {args.verb}: error: {line}", file=sys.stderr)
        return 2
    if args.json:
        json.dump(result, sys.stdout, default=_jsonable)
        sys.stdout.write("\n")
    elif getattr(module, "format_text", None):
        print(module.format_text(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
