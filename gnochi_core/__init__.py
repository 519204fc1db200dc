"""GNOCHI pose copilot: the numpy-only runtime.

`import gnochi_core` needs numpy alone; torch, trimesh, igl and bpy are imported lazily by the
training and tooling modules that need them.
"""

from __future__ import annotations

try:
    from importlib.metadata import PackageNotFoundError, version

    __version__ = version("gnochi")
except PackageNotFoundError:  # source tree, not installed
    __version__ = "0.0.0+src"
