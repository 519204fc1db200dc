"""argparse `type=` functions whose errors name the flag, and the optional extras a verb needs.

    p.add_argument("--voxel", type=number("--voxel", lo=0, hi=0.005, lo_open=True))
    p.add_argument("--workers", type=whole("--workers", lo=0, hi=4096))

argparse prints a failed conversion with the flag, ``gnochi check: error: argument --voxel:
expected a number of metres > 0, got 'abc'``, and exits with status 2. Values are range-checked
here, so a 400-digit integer or ``1e999`` is refused at the command line, never handed to code
that would allocate for it.

`require_extra` refuses a verb in an install that lacks an optional extra, in one line that
names the extra; `missing_extra` describes a ModuleNotFoundError of such a module (`cli.main`).
"""

from __future__ import annotations

import argparse
import math

__all__ = [
    "OneLineParser",
    "number",
    "whole",
    "scale",
    "require_extra",
    "missing_extra",
    "EXTRA_OF",
]

#: Optional module -> (pip package, the gnochi extra that installs it).
EXTRA_OF: dict[str, tuple[str, str]] = {
    "torch": ("torch", "train"),
    "scipy": ("scipy", "train"),
    "igl": ("libigl", "train"),
    "trimesh": ("trimesh", "train"),
    "tqdm": ("tqdm", "train"),
    "matplotlib": ("matplotlib", "train"),
    "ray": ("ray", "ray"),
    "anny": ("anny", "bake"),
}


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr, exit status 2: the error, and
    where the usage is (`-h`), instead of the usage block. Sub-parsers inherit the class."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (usage: {self.prog} -h)\n")


def _short(text: str, n: int = 40) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


def _num(v) -> str:
    return str(v) if isinstance(v, int) else f"{v:g}"


def _bounds(lo, hi, lo_open: bool, hi_open: bool) -> str:
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{_num(lo)}, {_num(hi)}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {_num(lo)}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {_num(hi)}"
    return "finite"


def number(flag: str, lo=None, hi=None, *, lo_open: bool = False, hi_open: bool = False, unit=""):
    """A `type=` for a finite float in [lo, hi] (open ends with lo_open / hi_open)."""
    what = f"a number{f' of {unit}' if unit else ''} {_bounds(lo, hi, lo_open, hi_open)}"

    def parse(text: str) -> float:
        try:
            v = float(text)
        except (TypeError, ValueError):
            v = math.nan
        ok = math.isfinite(v)
        if ok and lo is not None:
            ok = v > lo if lo_open else v >= lo
        if ok and hi is not None:
            ok = v < hi if hi_open else v <= hi
        if not ok:
            raise argparse.ArgumentTypeError(f"expected {what}, got {_short(str(text))!r}")
        return v

    parse.__name__ = flag.lstrip("-").replace("-", "_")
    return parse


def whole(flag: str, lo: int | None = None, hi: int | None = None):
    """A `type=` for a whole number in [lo, hi] (a 400-digit one is refused, not stored)."""
    what = f"a whole number {_bounds(lo, hi, False, False)}"

    def parse(text: str) -> int:
        s = str(text).strip()
        try:
            if len(s.lstrip("+-0")) > 30:  # far beyond any bound here; int() never sees it
                raise ValueError
            v = int(s)
        except ValueError:
            v = None
        if v is None or (lo is not None and v < lo) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"expected {what}, got {_short(s)!r}")
        return v

    parse.__name__ = flag.lstrip("-").replace("-", "_")
    return parse


def scale(flag: str = "--scale"):
    """A `type=` for a BVH scale: 'auto' or a positive number of metres per file unit."""
    positive = number(flag, lo=0, lo_open=True)

    def parse(text: str):
        if str(text).strip() == "auto":
            return "auto"
        try:
            return positive(text)
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(
                f"expected a positive number of metres per BVH unit or 'auto', got "
                f"{_short(str(text))!r}"
            ) from None

    parse.__name__ = "scale"
    return parse


# ------------------------------------------------------------------------------ extras
def _importable(module: str) -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def _install_hint(extras: list[str]) -> str:
    spec = ",".join(sorted(set(extras)))
    return f"pip install 'gnochi[{spec}]' (in a source checkout: pip install -e '.[{spec}]')"


def require_extra(modules, what: str) -> None:
    """ValueError (one line) when any of `modules` cannot be imported: what needs it, which
    packages are missing, and the pip command that installs their extra."""
    missing = [m for m in modules if not _importable(m)]
    if missing:
        pkgs = [EXTRA_OF.get(m, (m, "train"))[0] for m in missing]
        extras = [EXTRA_OF.get(m, (m, "train"))[1] for m in missing]
        names = " and ".join(pkgs) if len(pkgs) == 2 else ", ".join(pkgs)
        raise ValueError(f"{what} needs {names}, which this install lacks: {_install_hint(extras)}")


def missing_extra(e: ModuleNotFoundError, verb: str) -> str | None:
    """One line for a ModuleNotFoundError of an optional module (None for any other module:
    that is a bug, not a user's install)."""
    top = (e.name or "").split(".")[0]
    if top not in EXTRA_OF:
        return None
    pkg, extra = EXTRA_OF[top]
    return f"gnochi {verb} needs {pkg}, which this install lacks: {_install_hint([extra])}"


def add_refine_flags(p, what: str) -> None:
    """--refine (the default, kept for old scripts) / --no-refine: the exact refine of `what`
    ("R, C held fixed", "every frame"): exact Inter <= 1 cm³, contact kept."""
    refine = p.add_mutually_exclusive_group()
    refine.add_argument(
        "--refine",
        dest="refine",
        action="store_true",
        default=True,
        help=f"exact SDF refine of {what}: exact Inter <= 1 cm3, contact kept (the default)",
    )
    refine.add_argument(
        "--no-refine",
        dest="refine",
        action="store_false",
        help="skip the exact refine (faster; the reactions may intersect C)",
    )
