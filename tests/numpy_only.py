"""Run a snippet in a subprocess where torch, trimesh, igl, scipy, matplotlib and bpy cannot be
imported, as in stock Blender's Python or the numpy-only runtime venv."""

from __future__ import annotations

import subprocess
import sys
import textwrap

BLOCKED = ("torch", "trimesh", "igl", "scipy", "matplotlib", "bpy", "PIL")

_PRELUDE = f"""
import sys, importlib.abc
class _Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in {BLOCKED!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}} (blocked: numpy-only runtime)", name=name)
        return None
sys.meta_path.insert(0, _Block())
"""


def run_numpy_only(code: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", _PRELUDE + textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
