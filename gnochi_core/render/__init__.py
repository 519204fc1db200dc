"""Pictures and mesh files of posed bodies.

- `render_png(path, meshes, ...)`: one picture, with Blender's Workbench when `bpy` works here,
  else the numpy renderer.
- `render_meshes(meshes, ...) -> (H, W, 3) uint8`: the numpy software renderer.
- `render_grid(scenes, ...)`: a labelled contact sheet of several scenes.
- `write_glb(path, meshes)`: glTF 2.0 binary, one node, mesh and material per body.
- `write_png(path, image)`: PNG with zlib alone.

A mesh is a dict or object with `vertices (V, 3)` (metres, SMPL frame: Y up, facing +Z, left
= +X), `faces (F, 3)`, and optional `color` (RGBA 0..1, sRGB) and `name`.
Importing this package loads numpy alone; bpy is imported only by the Blender backend.
"""

from __future__ import annotations

import logging
from pathlib import Path

from gnochi_core.render.camera import DEFAULT_VIEW, VIEWS, Camera, frame_points
from gnochi_core.render.glb import write_glb
from gnochi_core.render.grid import render_grid
from gnochi_core.render.mesh import GREY, Mesh, as_meshes
from gnochi_core.render.png import write_png
from gnochi_core.render.raster import render_meshes

__all__ = [
    "DEFAULT_VIEW",
    "GREEN",
    "GREY",
    "PURPLE",
    "VIEWS",
    "Camera",
    "Mesh",
    "as_meshes",
    "blender_available",
    "frame_points",
    "render_grid",
    "render_meshes",
    "render_png",
    "write_glb",
    "write_png",
]

log = logging.getLogger(__name__)

#: The conditioning body C, as in the GNOCHI paper's figures.
PURPLE = (0.55, 0.35, 0.75, 1.0)
#: The reaction body R.
GREEN = (0.35, 0.70, 0.40, 1.0)

BACKENDS = ("auto", "numpy", "blender")
_probe: tuple[bool, str] | None = None


def blender_available(refresh: bool = False) -> tuple[bool, str]:
    """Whether `bpy` imports and Workbench renders a tiny picture in this process: (ok, why).

    The probe runs once per process (about 0.5 s, plus bpy's import); `refresh` reruns it."""
    global _probe
    if _probe is None or refresh:
        from gnochi_core.render.blender import probe_blender

        _probe = probe_blender()
        log.debug("blender probe: %s", _probe[1])
    return _probe


def render_png(
    path: str | Path,
    meshes,
    width: int = 512,
    height: int = 768,
    view=DEFAULT_VIEW,
    backend: str = "auto",
) -> str:
    """Render `meshes` to the PNG `path` (written atomically). Returns the backend used.

    backend: 'numpy' (software renderer, 2x supersampled), 'blender' (Workbench through bpy;
    raises RuntimeError if it fails) or 'auto' (blender when `blender_available()`, else numpy
    with a logged warning). view: a name in VIEWS or (azimuth_deg, elevation_deg).
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    meshes = as_meshes(meshes)
    if backend in ("auto", "blender"):
        ok, why = blender_available() if backend == "auto" else (True, "")
        if ok:
            from gnochi_core.render.blender import BlenderRenderError, render_with_blender

            try:
                render_with_blender(meshes, path, width, height, view)
                return "blender"
            except BlenderRenderError as e:
                if backend == "blender":
                    raise
                why = str(e)
        # bpy simply not installed (the numpy-only runtime) is normal: say so quietly
        (log.info if "needs the `bpy` module" in why else log.warning)(
            "Blender rendering unavailable (%s); using the numpy renderer", why
        )
    write_png(path, render_meshes(meshes, width, height, view, supersample=2))
    return "numpy"
