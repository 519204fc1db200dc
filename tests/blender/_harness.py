"""Run Blender (the PyPI `bpy` module) in a fresh subprocess per test.

bpy's state is global, so every test body runs in its own interpreter, with Blender's user
folders (config, scripts, extensions) in a temporary directory. The body is plain Python; it
fails by raising (the interpreter exits non-zero and the test fails with its output). It can
set ``RESULT = {...}`` to hand numbers back to pytest.

`isolated=True` hides the source checkout's editable gnochi install from the subprocess (and
runs it outside the checkout), so gnochi_core can only come from the installed extension's
wheel, and blocks what stock Blender's Python lacks (torch, scipy, trimesh, igl, matplotlib,
PIL): this is how the tests show that the zip is self-contained and numpy-only.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
ADDON_MODULE = "bl_ext.user_default.gnochi_copilot"
_MARK = "GNOCHI_RESULT "

PRELUDE = r"""
import json, os, sys
USER_DIR = os.environ["GNOCHI_TEST_USER_DIR"]
for _k in ("RESOURCES", "CONFIG", "SCRIPTS", "EXTENSIONS"):
    os.environ["BLENDER_USER_" + _k] = os.path.join(USER_DIR, _k.lower())
if os.environ.get("GNOCHI_TEST_ISOLATED") == "1":
    import importlib.abc
    class _Block(importlib.abc.MetaPathFinder):  # what stock Blender's Python lacks
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ("torch", "trimesh", "igl", "scipy", "matplotlib", "PIL"):
                raise ModuleNotFoundError(f"No module named {name!r} (blocked: stock Blender)",
                                          name=name)
            return None
    sys.meta_path.insert(0, _Block())
    sys.meta_path[:] = [f for f in sys.meta_path if "__editable__" not in repr(f)]
    sys.path_hooks[:] = [h for h in sys.path_hooks if "__editable__" not in repr(h)]
    sys.path[:] = [p for p in sys.path if "__editable__" not in p and p not in ("", ".")]
    sys.path_importer_cache.clear()
sys.path.insert(0, os.environ["GNOCHI_TEST_HELPERS"])
import bpy
ADDON = "bl_ext.user_default.gnochi_copilot"
RESULT = {}
"""

ENABLE = r"""
import addon_utils
bpy.ops.preferences.addon_enable(module=ADDON)
if ADDON not in bpy.context.preferences.addons:
    raise SystemExit(f"the extension {ADDON} did not enable")
import importlib
bridge = importlib.import_module(ADDON + ".bridge")
"""

EPILOGUE = r"""
print("GNOCHI_RESULT " + json.dumps(RESULT), flush=True)
"""


SHIPPED_WEIGHTS = REPO / "gnochi_core" / "assets" / "weights"


def weights_kind() -> str:
    """'shipped' (trained weights in the package), 'env' ($GNOCHI_WEIGHTS) or 'random'
    (untrained weights of the shipped architecture, written by the conftest while no trained
    ones exist: the real Copilot runs, its proposals are just not meaningful)."""
    if os.environ.get("GNOCHI_TEST_RANDOM_WEIGHTS"):
        return "random"
    if os.environ.get("GNOCHI_WEIGHTS", "").strip():
        return "env"
    return "shipped" if (SHIPPED_WEIGHTS / "cvae.npz").is_file() else "random"


def run_bpy(
    body: str,
    user_dir: Path,
    tmp_path: Path,
    *,
    enable: bool = True,
    isolated: bool = True,
    timeout: float = 600,
    env: dict | None = None,
) -> dict:
    """Run `body` after the prelude (and the add-on enable step) in a fresh interpreter."""
    script = tmp_path / "bpy_test_body.py"
    code = PRELUDE + (ENABLE if enable else "") + textwrap.dedent(body) + EPILOGUE
    script.write_text(code, encoding="utf-8")
    full_env = dict(os.environ)
    full_env.update(
        {
            "GNOCHI_TEST_USER_DIR": str(user_dir),
            "GNOCHI_TEST_HELPERS": str(HERE),
            "GNOCHI_TEST_ISOLATED": "1" if isolated else "0",
            "GNOCHI_TEST_REPO": str(REPO),
            "PYTHONDONTWRITEBYTECODE": "1",
        }
    )
    full_env.pop("PYTHONPATH", None)
    full_env.update(env or {})
    cwd = tmp_path / "cwd"
    cwd.mkdir(exist_ok=True)
    proc = subprocess.run(
        [sys.executable, str(script)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=full_env,
        cwd=cwd,
    )
    if proc.returncode != 0:
        pytest.fail(
            f"Blender subprocess exited with {proc.returncode}\n--- stdout ---\n"
            f"{proc.stdout[-6000:]}\n--- stderr ---\n{proc.stderr[-6000:]}",
            pytrace=False,
        )
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith(_MARK):
            return json.loads(line[len(_MARK) :])
    pytest.fail(f"no result line in the subprocess output\n{proc.stdout[-4000:]}", pytrace=False)
