"""The extension zip: manifest, contents, Blender's own validator, a stock install."""

from __future__ import annotations

import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest
from _harness import REPO, run_bpy

pytestmark = pytest.mark.blender


def _manifest(zip_path: Path) -> dict:
    with zipfile.ZipFile(zip_path) as z:
        return tomllib.loads(z.read("blender_manifest.toml").decode("utf-8"))


def test_manifest_and_contents(extension_zip):
    m = _manifest(extension_zip.zip)
    with open(REPO / "pyproject.toml", "rb") as f:
        version = tomllib.load(f)["project"]["version"]
    assert m["id"] == "gnochi_copilot"
    assert m["type"] == "add-on"
    assert m["version"] == version == extension_zip.version
    assert tuple(int(x) for x in m["blender_version_min"].split(".")) >= (4, 2, 0)
    # Minimal permissions: no network, clipboard, camera or microphone.
    assert set(m.get("permissions", {})) <= {"files"}
    assert m["wheels"] == [f"./wheels/{extension_zip.wheel}"]
    assert extension_zip.wheel.endswith("-py3-none-any.whl")  # pure Python: any platform
    assert "platforms" not in m
    names = set(extension_zip.members)
    for f in (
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
        "blender_manifest.toml",
        f"wheels/{extension_zip.wheel}",
    ):
        assert f in names
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]
    with zipfile.ZipFile(extension_zip.zip) as z:
        with z.open(f"wheels/{extension_zip.wheel}") as w, zipfile.ZipFile(w) as wheel:
            inner = set(wheel.namelist())
    assert "gnochi_core/assets/open_body.npz" in inner
    assert any(n.startswith("gnochi_core/assets/poses/") and n.endswith(".json") for n in inner)
    assert "gnochi_core/copilot/copilot.py" in inner
    # numpy-only runtime: nothing compiled, no torch
    assert not [n for n in inner if n.endswith((".so", ".pyd", ".dylib"))]


def test_blender_validator_accepts_the_zip(extension_zip, tmp_path):
    import importlib.util

    import bpy  # noqa: F401  (only to find Blender's bundled extension tool)

    spec = importlib.util.find_spec("bpy")
    tool = next(Path(spec.origin).parent.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    proc = subprocess.run(
        [sys.executable, str(tool), "validate", str(extension_zip.zip)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_build_is_reproducible(tmp_path):
    from gnochi_core.cli.blender_build import build_extension

    a = build_extension(tmp_path / "a")
    b = build_extension(tmp_path / "b")
    assert a.zip.read_bytes() == b.zip.read_bytes()


def test_install_enable_disable_in_stock_blender(installed_user_dir, tmp_path):
    # Installed from the zip (conftest), gnochi_core came from the extension's own wheel.
    user = Path(installed_user_dir["user_dir"])
    assert Path(installed_user_dir["gnochi_core"]).is_relative_to(user)
    res = run_bpy(
        """
    import gnochi_core
    RESULT["core"] = gnochi_core.__file__
    wm = bpy.context.window_manager
    RESULT["ops"] = sorted(n for n in dir(bpy.ops.gnochi))
    RESULT["props"] = [hasattr(bpy.types.Object, "gnochi"), hasattr(bpy.types.Scene, "gnochi"),
                       hasattr(bpy.types.WindowManager, "gnochi")]
    RESULT["panels"] = sorted(n for n in dir(bpy.types) if n.startswith("GNOCHI_"))
    RESULT["torch"] = "torch" in sys.modules
    bpy.ops.preferences.addon_disable(module=ADDON)
    RESULT["props_after"] = [hasattr(bpy.types.Object, "gnochi"),
                             hasattr(bpy.types.Scene, "gnochi"),
                             hasattr(bpy.types.WindowManager, "gnochi")]
    RESULT["ops_after"] = sorted(n for n in dir(bpy.ops.gnochi))
    """,
        user,
        tmp_path,
    )
    assert Path(res["core"]).is_relative_to(user), res["core"]
    assert res["ops"] == [
        "add_body",
        "generate_reaction",
        "keyframe_reaction",
        "measure_candidates",
        "swap_roles",
    ]
    assert res["props"] == [True, True, True]
    assert "GNOCHI_PT_main" in res["panels"] and "GNOCHI_PT_candidates" in res["panels"]
    assert not res["torch"]
    assert res["props_after"] == [False, False, False]
    assert res["ops_after"] == []
