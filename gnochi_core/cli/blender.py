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

from gnochi_core.cli.argtypes import OneLineParser, add_refine_flags, whole

log = logging.getLogger(__name__)

_ADDON_MODULE = "gnochi_copilot"


#: Blender's last frame number (MAXFRAME): no scene frame lies beyond it.
MAX_FRAME = 1_048_574
#: Largest --samples of the batch (candidates sampled at the first frame).
MAX_SAMPLES = 1000
#: Largest --smooth K (a window of 2K + 1 frames).
MAX_SMOOTH = 1000

# Magic bytes a .blend starts with: plain, zstd-compressed (Blender 3.0+), gzip (older).
_BLEND_MAGIC = (b"BLENDER", b"\x28\xb5\x2f\xfd", b"\x1f\x8b")


def parse_frames(text: str) -> tuple[int, int]:
    """'A-B' (inclusive) or 'A' -> (first, last), frames in [0, MAX_FRAME]; a ValueError naming
    the fix otherwise."""
    s = str(text).strip()
    parts = s.split("-", 1) if not s.startswith("-") else None
    shown = repr(s if len(s) <= 40 else s[:37] + "...")
    try:
        if parts is None or any(len(p.strip()) > 30 for p in parts):
            raise ValueError
        first = int(parts[0])
        last = int(parts[1]) if len(parts) == 2 else first
    except ValueError:
        raise ValueError(
            f"--frames {shown}: expected A-B (inclusive, e.g. 1-10) or one frame A, "
            f"with frames from 0 to {MAX_FRAME:,}"
        ) from None
    if last < first:
        raise ValueError(f"--frames {shown}: the last frame is before the first")
    if first < 0 or last > MAX_FRAME:
        raise ValueError(
            f"--frames {shown}: Blender's frames run from 0 to {MAX_FRAME:,}; give a range "
            "inside them"
        )
    return first, last


def check_blend(blend: Path) -> Path:
    """The --blend input as a readable .blend file: FileNotFoundError / ValueError naming the
    flag, the file and the fix (checked without Blender)."""
    from gnochi_core.util.files import check_input_file

    blend = Path(blend).expanduser()
    if not blend.exists():
        raise FileNotFoundError(f"--blend {blend}: no such file")
    check_input_file(blend, "--blend file")
    if blend.suffix.lower() != ".blend":
        raise ValueError(f"--blend must be a .blend file, got {blend}")
    with open(blend, "rb") as f:
        head = f.read(8)
    if not head.startswith(_BLEND_MAGIC):
        raise ValueError(
            f"--blend {blend}: not a .blend file (it does not start with Blender's file "
            f"header{'; the file is empty' if not head else ''}); give a file saved by Blender"
        )
    return blend


def blender_error(flag: str, path, e: RuntimeError, action: str = "read") -> ValueError:
    """One line for bpy's RuntimeError on a file (its first line says why)."""
    why = next((ln.strip() for ln in str(e).splitlines() if ln.strip()), type(e).__name__)
    why = why.rsplit(": ", 1)[-1].strip() or type(e).__name__  # the reason, after the paths
    fix = (
        "the file may be truncated or damaged: save it again from Blender"
        if action == "read"
        else "choose a folder you can write"
    )
    return ValueError(f"{flag} {path}: Blender could not {action} it ({why[:120]}); {fix}")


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
    p.add_argument(
        "--samples",
        type=whole("--samples", 1, MAX_SAMPLES),
        default=1,
        help="candidates sampled at the first frame",
    )
    p.add_argument(
        "--seed", type=whole("--seed", 0, 2**63 - 1), default=0, help="seed of the latent samples"
    )
    p.add_argument(
        "--candidate",
        type=whole("--candidate", 0, MAX_SAMPLES - 1),
        default=0,
        help="which candidate's z is kept for the whole range",
    )
    p.add_argument(
        "--reaction",
        metavar="NAME",
        help="the armature to key (default: the scene's GNOCHI reaction, else a new GNOCHI body)",
    )
    p.add_argument(
        "--smooth",
        type=whole("--smooth", 0, MAX_SMOOTH),
        default=0,
        metavar="K",
        help="average the reaction over 2K+1 frames (0: off)",
    )
    p.add_argument("--no-fix", action="store_true", help="skip CapFix (the collision fix)")
    add_refine_flags(p, "every frame")
    p.add_argument(
        "--touch",
        metavar="T",
        help="contact targets C_REGION:R_REGION[,...] (regions of gnochi_core/body/regions.toml, "
        "e.g. left_shoulder_top:right_palm) or an interaction label, as `gnochi generate "
        "--touch`: the refine also pulls each target within 1 cm on every frame, or says why "
        "not (needs the refine)",
    )
    p.add_argument(
        "--interaction",
        default="any",
        metavar="NAME",
        help="the interaction label to decode (any, or a label of label-conditioned weights, "
        "e.g. hug); with the refine, R is also brought into the label's contacts unless "
        "--touch names others (default: any, the copilot chooses)",
    )
    p.add_argument("--force", action="store_true", help="replace --out if it exists")


def check_touch(args) -> None:
    """A bad --touch, or --touch with --no-refine, fails before Blender loads anything."""
    if getattr(args, "touch", None) is None:
        return
    from gnochi_core.synth.contacts import label_names, parse_touch

    if args.touch not in label_names():
        try:
            parse_touch(args.touch)
        except ValueError as e:
            raise ValueError(f"--touch {args.touch!r}: {e}") from None
    if not args.refine:
        raise ValueError(
            "--touch needs the exact refine, which makes the contact; drop --no-refine"
        )


def check_interaction(args, copilot=None) -> None:
    """An --interaction the weights do not know fails with one line listing the valid ones
    (against `copilot`, or the weights the batch will load, `Copilot.from_files()`'s: checked
    before Blender loads)."""
    name = getattr(args, "interaction", "any")
    if name == "any":
        return
    if copilot is None:
        from gnochi_core.copilot.copilot import Copilot

        copilot = Copilot.from_files()
    try:
        copilot.check_interaction(name)
    except ValueError as e:
        raise ValueError(f"--interaction: {e}") from None


def batch_parser(prog: str = "gnochi blender batch") -> argparse.ArgumentParser:
    """The batch's own parser (the shipped script's)."""
    p = OneLineParser(prog=prog, description="key a GNOCHI reaction over a frame range")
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
    b.add_argument(
        "--overwrite", action="store_true", help="replace a zip of the same version in DIR"
    )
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


@contextlib.contextmanager
def _c_output_kept_on_success():
    """Hold what Blender prints (C-level stdout and stderr) while it runs; pass it on to
    stderr when the block succeeds, drop it when it raises (the error line says why)."""
    import tempfile

    sys.stdout.flush()
    sys.stderr.flush()
    _flush_c_stdio()
    saved = os.dup(1), os.dup(2)
    ok = False
    with tempfile.TemporaryFile() as held:
        try:
            os.dup2(held.fileno(), 1)
            os.dup2(held.fileno(), 2)
            yield
            ok = True
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            _flush_c_stdio()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            if ok:
                held.seek(0)
                sys.stderr.write(held.read().decode("utf-8", "replace"))
                sys.stderr.flush()


def _run_batch(args) -> dict:
    blend = check_blend(args.blend)
    parse_frames(args.frames)  # fail before loading Blender
    check_touch(args)
    check_interaction(args)
    try:
        import bpy
    except ImportError as e:
        raise ValueError(
            "gnochi blender batch needs the bpy module (pip install bpy==5.0.1 on Python 3.11); "
            f"or run the shipped script in Blender: blender -b F --python batch.py -- ... ({e})"
        ) from None
    from importlib import import_module

    with _blender_stdout_to_stderr():
        with _c_output_kept_on_success():
            try:
                bpy.ops.wm.open_mainfile(filepath=str(blend.resolve()), load_ui=False)
            except RuntimeError as e:
                raise blender_error("--blend", blend, e) from None
        addon = load_addon()
        batch = import_module(f"{_ADDON_MODULE}.batch")
        return batch.run(args, addon.bridge)


def run(args) -> dict:
    if args.blender_verb == "build-extension":
        from gnochi_core.cli.blender_build import build_extension

        r = build_extension(args.out, overwrite=args.overwrite)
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
    touch = ""
    if r.get("touch"):
        touch = f"; touch {r['touch']} met on {100 * r['touch_met_rate']:.0f}% of frames"
    if r.get("interaction", "any") != "any":
        touch += f"; interaction {r['interaction']}"
    return (
        f"{r['frames']} frames ({r['first_frame']}-{r['last_frame']}), {r['keys']} keyed; "
        f"mean Inter {r['inter_cm3_mean']:.1f} cm3; contact rate "
        f"{100 * r['contact_rate']:.0f}%{touch}; {r['seconds']:.1f} s -> {r['out']}"
    )
