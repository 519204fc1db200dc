"""Build the installable Blender extension zip (`gnochi blender build-extension --out DIR`).

The zip holds the add-on's sources (`blender_addon/`), its manifest, and gnochi_core as one
pure-Python wheel in ``wheels/`` with the open body, the example poses and the weights inside.
Blender 4.2+ unpacks the wheel itself when the extension is enabled (no pip, no network);
numpy comes with Blender. Building needs a source checkout (pyproject.toml and blender_addon/
beside gnochi_core/) and pip with setuptools, which every virtual environment has.

Builds are reproducible: fixed timestamps in the zip, SOURCE_DATE_EPOCH for the wheel.
This module never imports bpy.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
import zipfile
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "EXTENSION_ID",
    "ADDON_FILES",
    "BuildResult",
    "source_root",
    "addon_source_dir",
    "build_wheel",
    "build_extension",
]

from gnochi_core.util.outputs import check_output_file

log = logging.getLogger(__name__)

EXTENSION_ID = "gnochi_copilot"
#: Everything the zip takes from blender_addon/ (the manifest is written separately).
ADDON_FILES = (
    "__init__.py",
    "operators.py",
    "panels.py",
    "properties.py",
    "bridge.py",
    "controls.py",
    "convert.py",
    "session.py",
    "touch.py",
    "batch.py",
)
MANIFEST = "blender_manifest.toml"
#: Wheel members the extension cannot run without.
REQUIRED_IN_WHEEL = (
    "gnochi_core/__init__.py",
    "gnochi_core/copilot/copilot.py",
    "gnochi_core/assets/open_body.npz",
)
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)
_SOURCE_DATE_EPOCH = "315532800"  # 1980-01-01, the earliest time a zip can hold


@dataclass(frozen=True)
class BuildResult:
    """zip: the extension archive; wheel: the bundled wheel's file name; members: the zip's
    file names; weights: the weight files (.npz) inside the wheel; size_bytes: the zip's size."""

    zip: Path
    wheel: str
    members: tuple[str, ...]
    weights: tuple[str, ...]
    size_bytes: int
    version: str


def source_root() -> Path:
    """The source checkout holding gnochi_core/, pyproject.toml and blender_addon/."""
    root = Path(__file__).resolve().parents[2]
    missing = [
        n for n in ("pyproject.toml", "blender_addon/" + MANIFEST) if not (root / n).is_file()
    ]
    if missing:
        raise FileNotFoundError(
            f"building the Blender extension needs a source checkout of gnochi; {root} lacks "
            f"{', '.join(missing)}. Clone the repository and run `gnochi blender build-extension` there"
        )
    return root


def addon_source_dir() -> Path:
    """blender_addon/ of the source checkout (FileNotFoundError naming the fix if absent)."""
    return source_root() / "blender_addon"


def _project_version(root: Path) -> str:
    with open(root / "pyproject.toml", "rb") as f:
        return str(tomllib.load(f)["project"]["version"])


def _copy_sources(root: Path, dst: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", ".*")
    for name in ("pyproject.toml", "README.md"):
        if (root / name).is_file():
            shutil.copy2(root / name, dst / name)
    shutil.copytree(root / "gnochi_core", dst / "gnochi_core", ignore=ignore)


def _check_setuptools(root: Path) -> None:
    """ValueError (one line) when this environment's setuptools is older than the
    ``setuptools>=N`` that pyproject.toml's build-system requires (the build runs without
    isolation, so it uses this one)."""
    import re
    import tomllib
    from importlib.metadata import PackageNotFoundError, version

    requires = tomllib.loads((root / "pyproject.toml").read_text())["build-system"]["requires"]
    need = next((m for r in requires if (m := re.fullmatch(r"setuptools>=([\d.]+)", r))), None)
    try:
        have = version("setuptools")
    except PackageNotFoundError:
        have = None

    def key(v: str) -> tuple[int, ...]:
        return tuple(int(x) for x in re.findall(r"\d+", v)[:3])

    if have is None or (need is not None and key(have) < key(need.group(1))):
        want = f"setuptools>={need.group(1)}" if need else "setuptools"
        raise ValueError(
            f"building the extension needs {want} in this environment (found "
            f"{have or 'none'}): {sys.executable} -m pip install -U '{want}'"
        )


def build_wheel(out_dir: str | Path, root: Path | None = None) -> Path:
    """Build gnochi's pure-Python wheel into `out_dir` from a temp copy of the sources.

    `pip wheel --no-deps --no-build-isolation --no-index` with the setuptools of this
    environment, so nothing is downloaded and the checkout is left untouched.
    """
    root = source_root() if root is None else root
    _check_setuptools(root)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="gnochi_wheel_") as tmp:
        src = Path(tmp) / "src"
        src.mkdir()
        _copy_sources(root, src)
        cmd = [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "--disable-pip-version-check",
            "-q",
            "-w",
            str(out_dir),
            str(src),
        ]
        env = dict(os.environ, SOURCE_DATE_EPOCH=_SOURCE_DATE_EPOCH, PIP_NO_INPUT="1")
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp)
        if proc.returncode != 0:
            raise RuntimeError(
                "building gnochi's wheel failed (needs pip and setuptools>=68 in this "
                f"environment): {' '.join(cmd)}\n{proc.stdout[-2000:]}{proc.stderr[-2000:]}"
            )
    wheels = sorted(out_dir.glob("gnochi-*-py3-none-any.whl"))
    if len(wheels) != 1:
        raise RuntimeError(
            f"expected one pure-Python gnochi wheel in {out_dir}, found "
            f"{[w.name for w in out_dir.glob('*.whl')]}"
        )
    return wheels[0]


def _check_wheel(wheel: Path, root: Path) -> tuple[str, ...]:
    """Raise if the wheel lacks a required file or any asset of the checkout; return the
    weight files it holds (gnochi_core/assets/weights/*.npz)."""
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
    missing = [n for n in REQUIRED_IN_WHEEL if n not in names]
    if not any(n.startswith("gnochi_core/assets/poses/") and n.endswith(".json") for n in names):
        missing.append("gnochi_core/assets/poses/*.json")
    assets = root / "gnochi_core" / "assets"
    missing += sorted(
        p.relative_to(root).as_posix()
        for p in assets.rglob("*")
        if p.is_file()
        and "__pycache__" not in p.parts
        and not p.name.startswith(".")
        and p.relative_to(root).as_posix() not in names
    )
    if missing:
        raise RuntimeError(
            f"{wheel.name} lacks {', '.join(missing)}: add them to "
            "[tool.setuptools.package-data] in pyproject.toml (and check that they exist)"
        )
    weights = tuple(
        sorted(
            n for n in names if n.startswith("gnochi_core/assets/weights/") and n.endswith(".npz")
        )
    )
    if not weights:
        log.warning(
            "%s holds no model weights (gnochi_core/assets/weights/*.npz): the add-on "
            "will load, but Generate reaction will report the missing weights",
            wheel.name,
        )
    return weights


def _manifest_text(src: Path, wheel_name: str, version: str) -> str:
    text = src.read_text(encoding="utf-8")
    data = tomllib.loads(text)
    if data.get("id") != EXTENSION_ID:
        raise ValueError(f"{src}: id must be {EXTENSION_ID!r}, found {data.get('id')!r}")
    if data.get("version") != version:
        raise ValueError(
            f"{src}: version {data.get('version')!r} differs from pyproject.toml's "
            f"{version!r}; make them equal"
        )
    text, n = re.subn(r"(?m)^wheels\s*=\s*\[[^\]]*\]", f'wheels = ["./wheels/{wheel_name}"]', text)
    if n != 1:
        raise ValueError(f"{src}: expected one `wheels = [...]` line for the build to fill in")
    if tomllib.loads(text)["wheels"] != [f"./wheels/{wheel_name}"]:
        raise RuntimeError("internal error: the generated manifest does not list the wheel")
    return text


def _zip_add(z: zipfile.ZipFile, name: str, data: bytes) -> None:
    info = zipfile.ZipInfo(name, date_time=_ZIP_TIME)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = 0o644 << 16
    z.writestr(info, data)


def build_extension(out_dir: str | Path, overwrite: bool = False) -> BuildResult:
    """Build `out_dir/gnochi_copilot-<version>.zip`, installable in Blender 4.2+ as is.

    The zip is written through a temp file and a rename. An existing zip of the same version
    in `out_dir` is replaced only with `overwrite` (FileExistsError otherwise, before any
    work). Returns a `BuildResult`.
    """
    root = source_root()
    addon = root / "blender_addon"
    version = _project_version(root)
    missing = [n for n in ADDON_FILES if not (addon / n).is_file()]
    if missing:
        raise FileNotFoundError(f"{addon} lacks {', '.join(missing)}")
    out_dir = Path(out_dir)
    target = out_dir / f"{EXTENSION_ID}-{version}.zip"
    check_output_file(target, flag="--out", overwrite=overwrite)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="gnochi_ext_") as tmp:
        wheel = build_wheel(Path(tmp) / "wheels", root)
        weights = _check_wheel(wheel, root)
        manifest = _manifest_text(addon / MANIFEST, wheel.name, version)
        fd, part = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=out_dir)
        os.close(fd)
        try:
            with zipfile.ZipFile(part, "w") as z:
                _zip_add(z, MANIFEST, manifest.encode("utf-8"))
                for name in ADDON_FILES:
                    _zip_add(z, name, (addon / name).read_bytes())
                presets = addon / "presets"
                if presets.is_dir():
                    for p in sorted(presets.rglob("*")):
                        if p.is_file() and "__pycache__" not in p.parts:
                            _zip_add(z, p.relative_to(addon).as_posix(), p.read_bytes())
                _zip_add(z, f"wheels/{wheel.name}", wheel.read_bytes())
                members = tuple(z.namelist())
            os.chmod(part, 0o644)
            os.replace(part, target)
        finally:
            if os.path.exists(part):
                os.unlink(part)
    size = target.stat().st_size
    log.debug(
        "built %s (%.1f MB, wheel %s, %d weight files)",
        target,
        size / 1e6,
        wheel.name,
        len(weights),
    )
    return BuildResult(
        zip=target,
        wheel=wheel.name,
        members=members,
        weights=weights,
        size_bytes=size,
        version=version,
    )
