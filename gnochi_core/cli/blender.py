"""`gnochi blender build-extension --out DIR` and `gnochi blender batch --blend F ...`.

build-extension: the installable extension zip (`gnochi_core.cli.blender_build`).
batch: the add-on's headless batch (`blender_addon/batch.py`) through the `bpy` module; the
same script runs in Blender itself as `blender -b F --python batch.py -- ARGS`. Its arguments
are defined here once (`add_batch_arguments`), bpy-free, and the shipped script reuses them.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import logging
import os
import sys
from pathlib import Path

log = logging.getLogger(__name__)

_ADDON_MODULE = "gnochi_copilot"


def parse_frames(text: str) -> tuple[int, int]:
    """'A-B' (inclusive) or 'A' -> (first, last); a ValueError naming the fix otherwise."""
    s = str(text).strip()
    parts = s.split("-", 1) if not s.startswith("-") else None
    try:
        if parts is None:
            raise ValueError
        first = int(parts[0])
        last = int(parts[1]) if len(parts) == 2 else first
    except ValueError:
        raise ValueError(
            f"--frames {text!r}: expected A-B (inclusive, e.g. 1-10) or one frame A, "
            "with frames >= 0"
        ) from None
    if last < first:
        raise ValueError(f"--frames {text!r}: the last frame is before the first")
    return first, last


def add_batch_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--conditioning",
        required=True,
        metavar="NAME",
        help="the conditioning armature's object name (only read)",
    )
    p.add_argument("--frames", required=True, metavar="A-B", help="frame range, inclusive")
    p.add_argument(
        "--out",
        required=True,
        type=Path,
        metavar="G",
        help="the new .blend to write (never the input)",
    )
    p.add_argument("--samples", type=int, default=1, help="candidates sampled at the first frame")
    p.add_argument("--seed", type=int, default=0, help="seed of the latent samples")
    p.add_argument(
        "--candidate", type=int, default=0, help="which candidate's z is kept for the whole range"
    )
    p.add_argument(
        "--reaction",
        metavar="NAME",
        help="the armature to key (default: the scene's GNOCHI reaction, else a new GNOCHI body)",
    )
    p.add_argument(
        "--smooth",
        type=int,
        default=0,
        metavar="K",
        help="average the reaction over 2K+1 frames (0: off)",
    )
    p.add_argument("--no-fix", action="store_true", help="skip CapFix (the collision fix)")
    p.add_argument("--refine", action="store_true", help="exact SDF refine on every frame (slow)")
    p.add_argument("--force", action="store_true", help="replace --out if it exists")


def batch_parser(prog: str = "gnochi blender batch") -> argparse.ArgumentParser:
    """The batch's own parser (the shipped script's)."""
    p = argparse.ArgumentParser(prog=prog, description="key a GNOCHI reaction over a frame range")
    add_batch_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    from gnochi_core.cli.main import add_json_flag

    sub = p.add_subparsers(dest="blender_verb", required=True, metavar="SUBVERB")
    b = sub.add_parser(
        "build-extension",
        help="build the installable extension zip",
        description="build the Blender 4.2+ extension zip (gnochi_copilot)",
    )
    b.add_argument("--out", required=True, type=Path, metavar="DIR", help="folder for the zip")
    add_json_flag(b)
    bt = sub.add_parser(
        "batch",
        help="headless batch: key a reaction over a frame range",
        description="key a GNOCHI reaction on every frame of a range into a new "
        ".blend (needs the bpy module)",
    )
    bt.add_argument("--blend", required=True, type=Path, metavar="F", help="the input .blend")
    add_batch_arguments(bt)
    add_json_flag(bt)


def load_addon():
    """The add-on package from the source checkout, imported as `gnochi_copilot` and
    registered (once per process). Needs bpy."""
    from gnochi_core.cli.blender_build import addon_source_dir

    mod = sys.modules.get(_ADDON_MODULE)
    if mod is None:
        src = addon_source_dir()
        spec = importlib.util.spec_from_file_location(
            _ADDON_MODULE, src / "__init__.py", submodule_search_locations=[str(src)]
        )
        mod = importlib.util.module_from_spec(spec)
        sys.modules[_ADDON_MODULE] = mod
        try:
            spec.loader.exec_module(mod)
        except BaseException:
            del sys.modules[_ADDON_MODULE]
            raise
    import bpy

    if not hasattr(bpy.types.WindowManager, "gnochi"):
        mod.register()
    return mod


def _flush_c_stdio() -> None:
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):  # no C runtime to reach (e.g. some Windows builds)
        pass


@contextlib.contextmanager
def _blender_stdout_to_stderr():
    """Blender prints to the C-level stdout (file reads, saves); send that to stderr, so that
    `--json` leaves exactly one JSON object on stdout."""
    sys.stdout.flush()
    _flush_c_stdio()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        _flush_c_stdio()
        os.dup2(saved, 1)
        os.close(saved)


def _run_batch(args) -> dict:
    blend = Path(args.blend).expanduser()
    if not blend.is_file():
        raise FileNotFoundError(f"--blend {blend}: no such file")
    if blend.suffix.lower() != ".blend":
        raise ValueError(f"--blend must be a .blend file, got {blend}")
    parse_frames(args.frames)  # fail before loading Blender
    try:
        import bpy
    except ImportError as e:
        raise ValueError(
            "gnochi blender batch needs the bpy module (pip install bpy==5.0.1 on Python 3.11); "
            f"or run the shipped script in Blender: blender -b F --python batch.py -- ... ({e})"
        ) from None
    from importlib import import_module

    with _blender_stdout_to_stderr():
        bpy.ops.wm.open_mainfile(filepath=str(blend.resolve()), load_ui=False)
        addon = load_addon()
        batch = import_module(f"{_ADDON_MODULE}.batch")
        return batch.run(args, addon.bridge)


def run(args) -> dict:
    if args.blender_verb == "build-extension":
        from gnochi_core.cli.blender_build import build_extension

        r = build_extension(args.out)
        return {
            "zip": str(r.zip),
            "wheel": r.wheel,
            "version": r.version,
            "size_bytes": r.size_bytes,
            "weights": list(r.weights),
            "members": list(r.members),
        }
    return _run_batch(args)


def format_text(r: dict) -> str:
    if "zip" in r:
        w = f"{len(r['weights'])} weight files" if r["weights"] else "NO weights"
        return f"built {r['zip']} ({r['size_bytes'] / 1e6:.1f} MB; {r['wheel']}, {w})"
    return (
        f"{r['frames']} frames ({r['first_frame']}-{r['last_frame']}), {r['keys']} keyed; "
        f"mean Inter {r['inter_cm3_mean']:.1f} cm3; contact rate "
        f"{100 * r['contact_rate']:.0f}%; {r['seconds']:.1f} s -> {r['out']}"
    )
