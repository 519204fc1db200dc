"""A numpy-only software renderer: perspective camera, z-buffer, Lambert shading, soft floor.

Rasterization is vectorized per bucket of triangles whose screen bounding boxes round up to
the same power-of-two width and height: each triangle of a bucket tests the pixel centres of
its padded box at once. The few triangles with boxes above `_MAX_BOX` pixels go through a loop
over their own boxes. Fragments are resolved by sorting on (pixel, depth); only the nearest one
per pixel is shaded.

1. Project all vertices; drop triangles behind the near plane or with no pixel centre inside.
2. Rasterize by bucket -> fragments (pixel, 1/z, face, barycentrics).
3. Keep the nearest fragment per pixel.
4. Shade: interpolated vertex normals (or face normals) facing the camera, key + fill light and
   ambient, in linear light; convert to sRGB.
5. Floor: the ground plane below the bodies fades into the background, darkened by a soft
   contact shadow splatted from the bodies' surface near the ground.
6. Outline silhouettes and depth steps, then box-filter down when supersampling.
"""

from __future__ import annotations

import numpy as np

from gnochi_core.render.camera import DEFAULT_VIEW, Camera, frame_points
from gnochi_core.render.mesh import (
    Mesh,
    as_meshes,
    linear_to_srgb,
    scene_points,
    srgb_to_linear,
    vertex_normals,
)
from gnochi_core.render.png import write_png

__all__ = ["render_meshes", "write_png"]

BACKGROUND = (1.0, 1.0, 1.0)
FLOOR = (0.86, 0.86, 0.87)
_NEAR = 1e-3
_MAX_BOX = 1 << 14  # boxes up to 128 x 128 pixels are rasterized in buckets
_CHUNK = 1 << 20  # candidate pixels per vectorized step (bounds memory to ~100 MB)
_AMBIENT = 0.30
_KEY = 0.75
_FILL = 0.22


def _scene_arrays(meshes: list[Mesh], smooth: bool):
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes])
    verts = np.concatenate([m.vertices for m in meshes])
    faces = np.concatenate([m.faces + o for m, o in zip(meshes, offsets[:-1], strict=True)])
    mesh_of_face = np.repeat(np.arange(len(meshes)), [len(m.faces) for m in meshes])
    normals = (
        np.concatenate([vertex_normals(m.vertices, m.faces) for m in meshes]) if smooth else None
    )
    return verts, faces, mesh_of_face, normals


def _rasterize(xy: np.ndarray, z: np.ndarray, faces: np.ndarray, width: int, height: int):
    """Nearest fragment per pixel. xy: (V, 2) pixel coords, z: (V,) depth, faces: (F, 3).

    Returns (pixel index, face index, b0, b1, 1/z) of the visible fragments, each (K,)."""
    tri = xy[faces]  # (F, 3, 2)
    tz = z[faces]
    keep = np.all(tz > _NEAR, axis=1)
    lo = np.ceil(tri.min(1) - 0.5).astype(np.int64)
    hi = np.floor(tri.max(1) - 0.5).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [width - 1, height - 1])
    keep &= np.all(hi >= lo, axis=1)
    x0, y0 = tri[:, 0, 0], tri[:, 0, 1]
    x1, y1 = tri[:, 1, 0], tri[:, 1, 1]
    x2, y2 = tri[:, 2, 0], tri[:, 2, 1]
    area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
    keep &= np.abs(area) > 1e-12
    ids = np.nonzero(keep)[0]
    inv = 1.0 / np.where(keep, area, 1.0)
    # Barycentrics are affine in the pixel centre: b = A * x + B * y, from the box's first centre.
    a0, g0 = -(y2 - y1) * inv, (x2 - x1) * inv
    a1, g1 = -(y0 - y2) * inv, (x0 - x2) * inv
    cx, cy = lo[:, 0] + 0.5, lo[:, 1] + 0.5
    base0 = ((x2 - x1) * (cy - y1) - (y2 - y1) * (cx - x1)) * inv
    base1 = ((x0 - x2) * (cy - y2) - (y0 - y2) * (cx - x2)) * inv
    box = hi - lo + 1
    iz = 1.0 / np.where(tz > _NEAR, tz, 1.0)
    out = []

    def emit(fid, dj, di):
        # fid: (n,) faces; dj, di: (1 or n, k) pixel offsets from each face's box corner.
        b0 = base0[fid, None] + a0[fid, None] * dj + g0[fid, None] * di
        b1 = base1[fid, None] + a1[fid, None] * dj + g1[fid, None] * di
        m = (b0 >= -1e-9) & (b1 >= -1e-9) & (b0 + b1 <= 1.0 + 1e-9)
        m &= (dj < box[fid, 0, None]) & (di < box[fid, 1, None])
        rows, cols = np.nonzero(m)
        f = fid[rows]
        b0, b1 = b0[rows, cols], b1[rows, cols]
        dj = np.broadcast_to(dj, m.shape)[rows, cols]
        di = np.broadcast_to(di, m.shape)[rows, cols]
        inv_z = b0 * iz[f, 0] + b1 * iz[f, 1] + (1.0 - b0 - b1) * iz[f, 2]
        out.append(((lo[f, 1] + di) * width + lo[f, 0] + dj, f, b0, b1, inv_z))

    # 2. buckets of boxes padded to (2^a, 2^b) pixels; boxes above _MAX_BOX pixels go one by one.
    la = np.ceil(np.log2(box[ids])).astype(np.int64)
    key = la[:, 0] * 64 + la[:, 1]
    big = []
    for kk in np.unique(key):
        sel = ids[key == kk]
        bw, bh = 1 << int(kk // 64), 1 << int(kk % 64)
        if bw * bh > _MAX_BOX:
            big.append(sel)
            continue
        dj, di = np.meshgrid(np.arange(bw), np.arange(bh))
        dj, di = dj.ravel()[None], di.ravel()[None]
        step = max(1, _CHUNK // (bw * bh))
        for a in range(0, len(sel), step):
            emit(sel[a : a + step], dj, di)
    for fid in np.concatenate(big) if big else ():
        xs = np.arange(box[fid, 0])
        rows_per = max(1, _CHUNK // len(xs))
        for ya in range(0, box[fid, 1], rows_per):
            dj, di = np.meshgrid(xs, np.arange(ya, min(ya + rows_per, box[fid, 1])))
            emit(np.array([fid]), dj.reshape(1, -1), di.reshape(1, -1))
    if not out:
        empty = np.zeros(0)
        return empty.astype(np.int64), empty.astype(np.int64), empty, empty, empty
    pix, fid, b0, b1, inv_z = (np.concatenate(c) for c in zip(*out, strict=True))
    # 3. nearest fragment per pixel: sort on pixel + depth rank in [0, 1) (nearest first).
    near = 1.0 / inv_z
    span = max(float(near.max() - near.min()), 1e-12)
    order = np.argsort(pix + 0.999 * (near - near.min()) / span)
    ps = pix[order]
    first = order[np.r_[True, ps[1:] != ps[:-1]]]
    return pix[first], fid[first], b0[first], b1[first], inv_z[first]


def _ray_dirs(cam: Camera) -> np.ndarray:
    """World-space unit ray direction through every pixel centre, (H, W, 3)."""
    f = cam.focal
    u = (np.arange(cam.width) + 0.5 - 0.5 * cam.width) / f
    v = (0.5 * cam.height - np.arange(cam.height) - 0.5) / f
    d = u[None, :, None] * cam.right + v[:, None, None] * cam.up + cam.forward
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _blur(a: np.ndarray, sigma: float) -> np.ndarray:
    r = max(1, int(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    a = np.apply_along_axis(lambda x: np.convolve(x, k, mode="same"), 0, a)
    return np.apply_along_axis(lambda x: np.convolve(x, k, mode="same"), 1, a)


def _floor(cam: Camera, verts: np.ndarray, faces: np.ndarray, background: np.ndarray) -> np.ndarray:
    """Linear-light floor colour per pixel (H, W, 3), fading into `background`.

    The floor is the plane y = min(vertices.y); its soft contact shadow is the bodies' surface
    area near the ground (weight exp(-height / 0.25 m)), splatted on a grid and blurred."""
    rays = _ray_dirs(cam)
    floor_y = verts[:, 1].min()
    lo, hi = verts.min(0), verts.max(0)
    centre = 0.5 * (lo + hi)[[0, 2]]
    radius = max(0.6, 0.5 * float(np.hypot(hi[0] - lo[0], hi[2] - lo[2]))) * 1.8
    dy = rays[..., 1]
    hit = dy < -1e-6
    t = np.where(hit, (floor_y - cam.eye[1]) / np.where(hit, dy, -1.0), 0.0)
    hit &= t > 0
    hx = cam.eye[0] + t * rays[..., 0] - centre[0]
    hz = cam.eye[2] + t * rays[..., 2] - centre[1]
    rho = np.hypot(hx, hz) / radius
    fade = np.where(hit, np.clip((rho - 0.45) / 0.55, 0.0, 1.0), 1.0)
    fade = fade * fade * (3 - 2 * fade)  # smoothstep
    n = 256
    cell = 2 * radius / n
    tri = verts[faces]
    cen = tri.mean(1)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    w = area * np.exp(-(cen[:, 1] - floor_y) / 0.25)
    gi = np.floor((cen[:, 0] - centre[0] + radius) / cell).astype(np.int64)
    gj = np.floor((cen[:, 2] - centre[1] + radius) / cell).astype(np.int64)
    ok = (gi >= 0) & (gi < n) & (gj >= 0) & (gj < n)
    grid = np.bincount(gi[ok] * n + gj[ok], weights=w[ok], minlength=n * n).reshape(n, n)
    grid = _blur(grid / (cell * cell), sigma=max(1.0, 0.035 / cell))
    # bilinear lookup at the hit points (grid values sit at cell centres)
    u = np.clip(np.where(hit, (hx + radius) / cell - 0.5, 0.0), 0.0, n - 1.001)
    v = np.clip(np.where(hit, (hz + radius) / cell - 0.5, 0.0), 0.0, n - 1.001)
    i0, j0 = u.astype(np.int64), v.astype(np.int64)
    fu, fv = u - i0, v - j0
    dens = (
        (1 - fu) * (1 - fv) * grid[i0, j0]
        + fu * (1 - fv) * grid[i0 + 1, j0]
        + (1 - fu) * fv * grid[i0, j0 + 1]
        + fu * fv * grid[i0 + 1, j0 + 1]
    )
    shade = np.where(hit, 1.0 - 0.6 * (1.0 - np.exp(-dens / 1.5)), 1.0)
    col = srgb_to_linear(FLOOR) * shade[..., None]
    return col * (1 - fade[..., None]) + background * fade[..., None]


def _outline(depth: np.ndarray, mesh_id: np.ndarray, width_px: int) -> np.ndarray:
    """Pixels on a silhouette, a depth step, or a boundary with a farther body, (H, W) bool."""
    edge = np.zeros(depth.shape, dtype=bool)
    covered = mesh_id >= 0
    thresh = np.maximum(0.05, 0.03 * depth)
    for r in range(1, width_px + 1):
        for dy, dx in ((r, 0), (-r, 0), (0, r), (0, -r)):
            nd = np.full_like(depth, np.inf)
            nm = np.full_like(mesh_id, -1)
            ys = slice(max(dy, 0), depth.shape[0] + min(dy, 0))
            yd = slice(max(-dy, 0), depth.shape[0] + min(-dy, 0))
            xs = slice(max(dx, 0), depth.shape[1] + min(dx, 0))
            xd = slice(max(-dx, 0), depth.shape[1] + min(-dx, 0))
            nd[yd, xd] = depth[ys, xs]
            nm[yd, xd] = mesh_id[ys, xs]
            edge |= covered & ((nd > depth + thresh) | ((nm != mesh_id) & (nd > depth)))
    return edge


def render_meshes(
    meshes,
    width: int = 512,
    height: int = 768,
    view=DEFAULT_VIEW,
    *,
    camera: Camera | None = None,
    background=BACKGROUND,
    floor: bool = True,
    outline: bool = True,
    smooth: bool = True,
    supersample: int = 1,
) -> np.ndarray:
    """Render `meshes` (dicts/objects with vertices, faces, color, name) to an (H, W, 3) uint8
    sRGB image.

    view: a name in `camera.VIEWS` ('three_quarter' default, 'front', 'side', 'back', 'top') or
    (azimuth_deg, elevation_deg); ignored when `camera` is given (its size must match).
    smooth: interpolated vertex normals (else one normal per face). supersample: render at
    k times the size and box-filter down (antialiasing; time grows about k^2). Colours are
    drawn opaque (alpha is ignored). About 0.3 s for two 28k-triangle bodies at 512x768 on one
    core, 0.75 s with supersample=2.
    """
    meshes = as_meshes(meshes)
    k = int(supersample)
    if k < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample}")
    if camera is None:
        camera = frame_points(scene_points(meshes), width, height, view)
    elif (camera.width, camera.height) != (width, height):
        raise ValueError(f"camera is {camera.width}x{camera.height}, image is {width}x{height}")
    cam = Camera(
        camera.eye, camera.right, camera.up, camera.forward, camera.fov_y, width * k, height * k
    )
    W, H = cam.width, cam.height
    verts, faces, mesh_of_face, normals = _scene_arrays(meshes, smooth)
    xy, z = cam.project(verts)
    pix, fid, b0, b1, inv_z = _rasterize(xy, z, faces, W, H)

    bg = srgb_to_linear(np.asarray(background, dtype=np.float64)[:3])
    if floor:  # smooth: computed at the output size, then repeated
        img = _floor(camera, verts, faces, bg)
        img = np.repeat(np.repeat(img, k, axis=0), k, axis=1) if k > 1 else img
    else:
        img = np.broadcast_to(bg, (H, W, 3)).copy()
    img = img.reshape(-1, 3)

    # 4. shading of the visible fragments, in linear light.
    f = faces[fid]
    t = verts[f]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])  # face normals
    ray = (
        ((pix % W + 0.5 - 0.5 * W) / cam.focal)[:, None] * cam.right
        + ((0.5 * H - pix // W - 0.5) / cam.focal)[:, None] * cam.up
        + cam.forward
    )
    facing = np.where(np.sum(n * ray, axis=1) > 0, -1.0, 1.0)[:, None]  # back faces face us too
    if smooth:
        n = (
            b0[:, None] * normals[f[:, 0]]
            + b1[:, None] * normals[f[:, 1]]
            + (1.0 - b0 - b1)[:, None] * normals[f[:, 2]]
        )
    n *= facing / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    key = -0.40 * cam.right + 0.55 * cam.up - 0.73 * cam.forward
    fill = 0.70 * cam.right + 0.05 * cam.up - 0.71 * cam.forward
    key /= np.linalg.norm(key)
    fill /= np.linalg.norm(fill)
    light = _AMBIENT + _KEY * np.clip(n @ key, 0, None) + _FILL * np.clip(n @ fill, 0, None)
    colors = srgb_to_linear(np.array([m.color[:3] for m in meshes]))
    mid = mesh_of_face[fid]
    img[pix] = colors[mid] * np.minimum(light, 1.0)[:, None]

    if outline:
        depth = np.full(H * W, np.inf)
        depth[pix] = 1.0 / inv_z
        mesh_id = np.full(H * W, -1, dtype=np.int64)
        mesh_id[pix] = mid
        edge = _outline(depth.reshape(H, W), mesh_id.reshape(H, W), max(1, k)).ravel()
        img[edge] *= 0.25
    img = img.reshape(H, W, 3)
    if k > 1:
        img = img.reshape(height, k, width, k, 3).mean(axis=(1, 3))
    return np.round(linear_to_srgb(img) * 255.0).astype(np.uint8)
