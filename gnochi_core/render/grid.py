"""Contact sheets: several scenes rendered side by side in a grid, with short labels."""

from __future__ import annotations

import numpy as np

from gnochi_core.render.camera import DEFAULT_VIEW, frame_points
from gnochi_core.render.font import draw_text
from gnochi_core.render.mesh import as_meshes, scene_points
from gnochi_core.render.raster import render_meshes

LINE = (205, 205, 210)
INK = (40, 40, 48)


def render_grid(
    scenes,
    ncols: int = 4,
    cell: tuple[int, int] = (256, 384),
    labels=None,
    view=DEFAULT_VIEW,
    *,
    shared_camera: bool = False,
    supersample: int = 1,
    label_scale: int = 2,
    **render_kw,
) -> np.ndarray:
    """Render each scene (a list of meshes) into one cell of a grid; returns (H, W, 3) uint8.

    ncols: cells per row (fewer when there are fewer scenes). cell: (width, height) pixels.
    labels: one short string per scene (5x7 font, capitals, digits, a few symbols) or None.
    shared_camera: one camera framing every scene, so sizes and places compare across cells;
    otherwise each cell frames its own scene. Other keywords go to `render_meshes`.
    """
    scenes = [as_meshes(s) for s in scenes]
    if not scenes:
        raise ValueError("render_grid needs at least one scene")
    if ncols < 1:
        raise ValueError(f"ncols must be >= 1, got {ncols}")
    if labels is not None and len(labels) != len(scenes):
        raise ValueError(f"got {len(labels)} labels for {len(scenes)} scenes")
    cw, ch = (int(c) for c in cell)
    ncols = min(ncols, len(scenes))
    nrows = -(-len(scenes) // ncols)
    line = 2
    sheet = np.empty(
        (nrows * ch + (nrows - 1) * line, ncols * cw + (ncols - 1) * line, 3), dtype=np.uint8
    )
    sheet[:] = LINE
    camera = None
    if shared_camera:
        camera = frame_points(np.concatenate([scene_points(s) for s in scenes]), cw, ch, view)
    for i, meshes in enumerate(scenes):
        r, c = divmod(i, ncols)
        y, x = r * (ch + line), c * (cw + line)
        img = render_meshes(
            meshes, cw, ch, view, camera=camera, supersample=supersample, **render_kw
        )
        if labels is not None and labels[i]:
            draw_text(img, str(labels[i]), 6, 6, INK, scale=label_scale, background=(255, 255, 255))
        sheet[y : y + ch, x : x + cw] = img
    for i in range(len(scenes), nrows * ncols):  # empty cells stay white
        r, c = divmod(i, ncols)
        y, x = r * (ch + line), c * (cw + line)
        sheet[y : y + ch, x : x + cw] = 255
    return sheet
