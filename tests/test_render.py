"""Pictures and mesh files: glb round trips, the numpy renderer, PNG, grids, the bpy backend."""

from __future__ import annotations

import json
import logging
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

from gnochi_core import render
from gnochi_core.render import (
    GREEN,
    GREY,
    PURPLE,
    VIEWS,
    frame_points,
    render_grid,
    render_meshes,
    render_png,
    write_glb,
    write_png,
)
from gnochi_core.render.font import GLYPH_H, GLYPH_W, GLYPHS, text_mask
from gnochi_core.render.glb import glb_bytes
from gnochi_core.render.mesh import as_meshes, srgb_to_linear, vertex_normals

# ---------------------------------------------------------------- test geometry (SMPL frame)


def capsule(a, b, radius, seg=44, rings=24):
    """Closed capsule from point a to b, outward counter-clockwise faces: (V, 3), (F, 3)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    length = float(np.linalg.norm(axis))
    th = np.linspace(0, np.pi, rings + 1)[1:-1]  # polar angle from the capsule's own +Y
    ph = np.linspace(0, 2 * np.pi, seg, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    y = radius * np.cos(T) + np.where(T < np.pi / 2, length / 2, -length / 2)
    ring = np.stack([radius * np.sin(T) * np.sin(P), y, radius * np.sin(T) * np.cos(P)], -1)
    v = np.concatenate(
        [[[0, radius + length / 2, 0]], ring.reshape(-1, 3), [[0, -radius - length / 2, 0]]]
    )
    j = np.arange(seg)
    jn = (j + 1) % seg
    i = np.arange(rings - 2)[:, None]
    p, q = 1 + i * seg + j, 1 + i * seg + jn
    base, last = 1 + (rings - 2) * seg, len(v) - 1
    f = np.concatenate(
        [
            np.stack([np.zeros(seg, int), 1 + j, 1 + jn], 1),
            np.stack([p, p + seg, q + seg], -1).reshape(-1, 3),
            np.stack([p, q + seg, q], -1).reshape(-1, 3),
            np.stack([np.full(seg, last), base + jn, base + j], 1),
        ]
    )
    yv = axis / length if length > 1e-9 else np.array([0.0, 1.0, 0.0])
    helper = np.array([1.0, 0, 0]) if abs(yv[0]) < 0.9 else np.array([0, 0, 1.0])
    xv = np.cross(yv, helper)
    xv /= np.linalg.norm(xv)
    R = np.stack([xv, yv, np.cross(xv, yv)], 1)
    return v @ R.T + 0.5 * (a + b), f


def stick_figure(reach=0.0, seg=44, rings=24):
    """A 1.69 m capsule person (about 28k triangles): feet on y = 0, facing +Z, left = +X.
    reach: 0 = T-pose arms, 1 = arms straight forward."""
    parts = [
        ((0, 1.58, 0), (0, 1.58, 0), 0.11),
        ((0, 1.40, 0), (0, 1.50, 0), 0.05),
        ((0, 1.00, 0), (0, 1.32, 0), 0.16),
        ((0, 0.90, 0), (0, 0.95, 0), 0.15),
    ]
    for s in (1, -1):
        sh = np.array([s * 0.20, 1.38, 0.0])
        d = np.array([s * np.cos(reach * np.pi / 2), 0, np.sin(reach * np.pi / 2)])
        parts += [
            (sh, sh + 0.28 * d, 0.05),
            (sh + 0.28 * d, sh + 0.54 * d, 0.04),
            ((s * 0.10, 0.88, 0), (s * 0.11, 0.50, 0), 0.07),
            ((s * 0.11, 0.48, 0), (s * 0.11, 0.10, -0.02), 0.055),
            ((s * 0.11, 0.05, -0.03), (s * 0.11, 0.05, 0.14), 0.045),
        ]
    vs, fs, off = [], [], 0
    for a, b, r in parts:
        v, f = capsule(a, b, r, seg, rings)
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs)


def turn_y(v, deg, t=(0.0, 0.0, 0.0)):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return v @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]).T + np.asarray(t, float)


def box(lo, hi):
    """Axis-aligned box with 24 vertices (4 per side, so normals stay flat), outward faces."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    verts, faces = [], []
    for axis in range(3):
        for side in (0, 1):
            u, w = (axis + 1) % 3, (axis + 2) % 3
            quad = []
            for a, b in ((0, 0), (1, 0), (1, 1), (0, 1)):
                p = np.empty(3)
                p[axis] = hi[axis] if side else lo[axis]
                p[u] = hi[u] if a else lo[u]
                p[w] = hi[w] if b else lo[w]
                quad.append(p)
            k = len(verts)
            verts += quad
            tri = [[k, k + 1, k + 2], [k, k + 2, k + 3]]
            faces += tri if side else [t[::-1] for t in tri]
    return np.array(verts), np.array(faces)


@pytest.fixture(scope="module")
def pair():
    """Two people facing each other 0.55 m apart: C (purple, T-pose), R (green, reaching)."""
    v, f = stick_figure(0.0)
    v2, f2 = stick_figure(0.8)
    return [
        {"vertices": v, "faces": f, "color": PURPLE, "name": "C"},
        {"vertices": turn_y(v2, 180, (0.1, 0, 0.55)), "faces": f2, "color": GREEN, "name": "R"},
    ]


@pytest.fixture(scope="module")
def sphere_and_box():
    sv, sf = capsule((-0.35, 1.0, 0), (-0.35, 1.0, 0), 0.3, seg=64, rings=32)
    bv, bf = box((0.05, 0.0, -0.25), (0.55, 1.7, 0.25))
    return [
        {"vertices": sv, "faces": sf, "color": PURPLE, "name": "sphere"},
        {"vertices": bv, "faces": bf, "color": (0.9, 0.55, 0.2), "name": "box"},
    ]


def _signed_volume(v, f):
    t = v[f]
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6)


def test_geometry_is_closed_and_outward(pair, sphere_and_box):
    v, f = capsule((0, 0, 0), (0, 1, 0), 0.5, 32, 16)
    assert 1.25 < _signed_volume(v, f) < 4 / 3 * np.pi * 0.125 + np.pi * 0.25
    bv, bf = box((0, 0, 0), (1, 2, 3))
    assert _signed_volume(bv, bf) == pytest.approx(6.0)
    assert 27_000 < len(pair[0]["faces"]) < 30_000
    lo, hi = pair[0]["vertices"].min(0), pair[0]["vertices"].max(0)
    assert lo[1] == pytest.approx(0.005, abs=1e-3) and 1.65 < hi[1] < 1.72


# ---------------------------------------------------------------------------------- glb


def test_glb_round_trip_through_trimesh(tmp_path, pair):
    trimesh = pytest.importorskip("trimesh")
    path = write_glb(tmp_path / "pair.glb", pair)
    assert path.read_bytes()[:4] == b"glTF"
    assert not list(tmp_path.glob(".*"))  # no temp file left behind
    scene = trimesh.load(path, process=False)
    assert set(scene.geometry) == {"C", "R"}
    for m in pair:
        g = scene.geometry[m["name"]]
        assert len(g.vertices) == len(m["vertices"])
        assert len(g.faces) == len(m["faces"])
        np.testing.assert_allclose(g.vertices, m["vertices"], atol=1e-6)
        np.testing.assert_array_equal(g.faces, m["faces"])
        want = np.round(srgb_to_linear(m["color"][:3]) * 255)
        np.testing.assert_allclose(g.visual.material.baseColorFactor[:3], want, atol=1)


def test_glb_structure(sphere_and_box):
    data = glb_bytes(sphere_and_box)
    magic, version, total = struct.unpack("<III", data[:12])
    assert (magic, version, total) == (0x46546C67, 2, len(data))
    jlen, jtype = struct.unpack("<II", data[12:20])
    assert jtype == 0x4E4F534A and jlen % 4 == 0
    doc = json.loads(data[20 : 20 + jlen])
    blen, btype = struct.unpack("<II", data[20 + jlen : 28 + jlen])
    assert btype == 0x004E4942 and blen == doc["buffers"][0]["byteLength"] and blen % 4 == 0
    binary = data[28 + jlen :]
    assert len(doc["nodes"]) == len(doc["meshes"]) == len(doc["materials"]) == 2
    for mesh, src in zip(doc["meshes"], sphere_and_box, strict=True):
        prim = mesh["primitives"][0]
        pos = doc["accessors"][prim["attributes"]["POSITION"]]
        nrm_acc = doc["accessors"][prim["attributes"]["NORMAL"]]
        idx = doc["accessors"][prim["indices"]]
        assert pos["componentType"] == 5126 and idx["componentType"] == 5125
        np.testing.assert_allclose(pos["min"], src["vertices"].min(0), atol=1e-6)
        np.testing.assert_allclose(pos["max"], src["vertices"].max(0), atol=1e-6)
        view = doc["bufferViews"][nrm_acc["bufferView"]]
        assert view["byteOffset"] % 4 == 0
        nrm = np.frombuffer(binary, "<f4", nrm_acc["count"] * 3, view["byteOffset"])
        np.testing.assert_allclose(np.linalg.norm(nrm.reshape(-1, 3), axis=1), 1.0, atol=1e-5)
        assert idx["count"] == src["faces"].size


def test_vertex_normals_point_out():
    v, f = capsule((0, 0, 0), (0, 0, 0), 1.0, 32, 16)
    n = vertex_normals(v, f)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.all(np.sum(n * v, axis=1) > 0.99)


def test_mesh_validation():
    one = as_meshes({"vertices": np.eye(3), "faces": [[0, 1, 2]]})
    assert len(one) == 1 and one[0].color == GREY and one[0].name == "mesh0"
    with pytest.raises(ValueError, match="vertices"):
        as_meshes([{"vertices": np.zeros((3, 2)), "faces": [[0, 1, 2]]}])
    with pytest.raises(ValueError, match="face indices"):
        as_meshes([{"vertices": np.zeros((3, 3)), "faces": [[0, 1, 3]]}])
    with pytest.raises(ValueError, match="0..1"):
        as_meshes([{"vertices": np.zeros((3, 3)), "faces": [[0, 1, 2]], "color": (255, 0, 0)}])
    with pytest.raises(ValueError, match="no meshes"):
        as_meshes([])
    with pytest.raises(ValueError, match="unknown view"):
        frame_points(np.zeros((1, 3)), 10, 10, "above")


# ------------------------------------------------------------------------- numpy renderer


def _object_mask(img):
    """Pixels that differ from the white background."""
    return np.any(img < 250, axis=-1)


def test_numpy_render_covers_and_colours(sphere_and_box):
    img = render_meshes(sphere_and_box, 256, 384, "front", floor=False)
    assert img.shape == (384, 256, 3) and img.dtype == np.uint8
    mask = _object_mask(img)
    assert 0.15 < mask.mean() < 0.6  # framed with a margin: neither tiny nor cropped
    ys, xs = np.nonzero(mask)
    assert ys.min() > 5 and xs.min() > 5 and ys.max() < 378 and xs.max() < 250
    assert ys.max() - ys.min() > 0.75 * 384  # the 1.7 m box fills the height
    # Shading is multiplicative in linear light: every object pixel has one object's hue.
    lin = srgb_to_linear(img[mask] / 255.0)
    lin_dir = lin / np.linalg.norm(lin, axis=1, keepdims=True)
    cols = srgb_to_linear(np.array([m["color"][:3] for m in sphere_and_box]))
    cols /= np.linalg.norm(cols, axis=1, keepdims=True)
    best = np.max(lin_dir @ cols.T, axis=1)
    assert np.mean(best > 0.995) > 0.97
    which = np.argmax(lin_dir @ cols.T, axis=1)
    assert 0.15 < np.mean(which == 0) < 0.6  # both objects are visible
    # Lit pixels reach the requested colour; shaded ones are darker but visible.
    for k, m in enumerate(sphere_and_box):
        px = img[mask][which == k].astype(float)
        brightest = px[np.argmax(px.sum(1))] / 255
        np.testing.assert_allclose(brightest, m["color"][:3], atol=0.06)
        assert np.percentile(px.sum(1), 5) > 0.15 * 255 * sum(m["color"][:3])


def test_depth_order(sphere_and_box):
    """A sphere in front of the box hides it where they overlap, from either side."""
    sv, sf = capsule((0.3, 1.0, 0.6), (0.3, 1.0, 0.6), 0.2, 48, 24)
    scene = [sphere_and_box[1], {"vertices": sv, "faces": sf, "color": (0.2, 0.4, 0.9)}]
    for order in (scene, scene[::-1]):
        img = render_meshes(order, 200, 300, "front", floor=False, outline=False)
        cam = frame_points(np.concatenate([m["vertices"] for m in scene]), 200, 300, "front")
        (x, y), _ = cam.project(np.array([0.3, 1.0, 0.8]))
        b = img[int(y), int(x)].astype(int)
        assert b[2] > b[0]  # blue sphere, not the orange box


def test_open_mesh_seen_from_behind_is_lit():
    quad = {
        "vertices": np.array([[0, 0, 0], [1, 0, 0], [1, 1.7, 0], [0, 1.7, 0]], float),
        "faces": np.array([[0, 1, 2], [0, 2, 3]]),
        "color": GREEN,
    }  # front faces +Z
    front = render_meshes([quad], 64, 96, "front", floor=False, outline=False)
    back = render_meshes([quad], 64, 96, "back", floor=False, outline=False)
    assert _object_mask(front).mean() > 0.3 and _object_mask(back).mean() > 0.3
    assert abs(float(front[48, 32].sum()) - float(back[48, 32].sum())) < 30


@pytest.mark.parametrize("view", sorted(VIEWS) + [(60.0, 30.0)])
def test_every_view_frames_the_pair(pair, view):
    cam = frame_points(np.concatenate([m["vertices"] for m in pair]), 160, 240, view)
    xy, z = cam.project(np.concatenate([m["vertices"] for m in pair]))
    assert np.all(z > 0)
    assert np.all((xy >= 0) & (xy <= (160, 240)))
    span = (xy.max(0) - xy.min(0)) / (160, 240)
    assert span.max() > 0.8  # tight: the margin is 8% of the half frame
    img = render_meshes(pair, 160, 240, view, floor=False)
    assert _object_mask(img).mean() > 0.05


def test_pair_render_speed_and_look(tmp_path, pair):
    render_meshes(pair[:1], 64, 96)  # warm up numpy
    t = time.perf_counter()
    img = render_meshes(pair)
    seconds = time.perf_counter() - t
    logging.getLogger(__name__).info(
        "numpy render of 2 x %d triangles at 512x768: %.2fs", len(pair[0]["faces"]), seconds
    )
    assert seconds < 6.0  # about 0.3 s on one core; the bound only catches a pathology
    assert img.shape == (768, 512, 3)
    # the floor is drawn below the bodies, light grey, darker under the feet (shadow)
    bottom = img[-20:].reshape(-1, 3).astype(int)
    assert 180 < np.median(bottom) < 250
    write_png(tmp_path / "pair.png", img)


def test_supersampling_keeps_the_picture(pair):
    a = render_meshes(pair, 128, 192, floor=False).astype(float)
    b = render_meshes(pair, 128, 192, floor=False, supersample=2).astype(float)
    assert np.abs(a - b).mean() < 8.0


# ---------------------------------------------------------------------------------- PNG


def test_png_is_valid(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    path = write_png(tmp_path / "x.png", img)
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    mpimg = pytest.importorskip("matplotlib.image")
    back = mpimg.imread(path)
    np.testing.assert_array_equal(np.round(back[..., :3] * 255).astype(np.uint8), img)
    grey = write_png(tmp_path / "g.png", img[..., 0])
    np.testing.assert_array_equal(np.round(mpimg.imread(grey) * 255).astype(np.uint8), img[..., 0])
    with pytest.raises(ValueError):
        write_png(tmp_path / "bad.png", np.zeros((4, 4, 2), np.uint8))


def test_render_png_numpy_backend(tmp_path, pair):
    mpimg = pytest.importorskip("matplotlib.image")
    assert render_png(tmp_path / "a.png", pair, 128, 192, "side", backend="numpy") == "numpy"
    img = mpimg.imread(tmp_path / "a.png")
    assert img.shape[:2] == (192, 128)
    with pytest.raises(ValueError, match="backend"):
        render_png(tmp_path / "b.png", pair, backend="povray")


def test_auto_falls_back_to_numpy(tmp_path, pair, monkeypatch, caplog):
    monkeypatch.setattr(render, "_probe", (False, "no bpy in this test"))
    with caplog.at_level(logging.WARNING, logger="gnochi_core.render"):
        used = render_png(tmp_path / "a.png", pair[:1], 64, 96, backend="auto")
    assert used == "numpy" and (tmp_path / "a.png").exists()
    assert "no bpy in this test" in caplog.text


# ------------------------------------------------------------------------- grid and font


def test_font_glyphs():
    for ch, g in GLYPHS.items():
        assert g.shape == (GLYPH_H, GLYPH_W), ch
    m = text_mask("C+R 12", scale=2)
    assert m.shape == (14, 2 * (6 * 5 + 5))
    assert m.any() and not m[:, 2 * 17 : 2 * 24].any()  # the space is blank


def test_grid_of_scenes(pair):
    scenes = [pair, pair[:1], pair[1:]]
    sheet = render_grid(scenes, ncols=2, cell=(96, 144), labels=["PAIR", "C", "R 1"])
    assert sheet.shape == (2 * 144 + 2, 2 * 96 + 2, 3)
    assert np.all(sheet[144 + 2 :, 96 + 2 :] == 255)  # the empty fourth cell
    label = sheet[4:22, 4:60]
    assert (label < 100).all(axis=-1).any()  # dark label ink
    shared = render_grid(scenes, ncols=3, cell=(96, 144), shared_camera=True)
    assert shared.shape == (144, 3 * 96 + 4, 3)
    with pytest.raises(ValueError, match="labels"):
        render_grid(scenes, labels=["x"])


def test_import_loads_numpy_only():
    code = (
        "import sys, gnochi_core.render\n"
        "heavy = {'bpy', 'trimesh', 'torch', 'matplotlib', 'PIL', 'mathutils'}\n"
        "print(sorted(heavy & {m.split('.')[0] for m in sys.modules}))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


# ------------------------------------------------------------------------- Blender backend


@pytest.mark.blender
def test_blender_workbench_matches_numpy(tmp_path, pair):
    pytest.importorskip("bpy")
    mpimg = pytest.importorskip("matplotlib.image")
    from gnochi_core.render.blender import render_with_blender

    ok, why = render.blender_available()
    assert ok, why
    t = time.perf_counter()
    path = render_with_blender(pair, tmp_path / "pair.png", 256, 384, "three_quarter")
    logging.getLogger(__name__).info("blender workbench 256x384: %.2fs", time.perf_counter() - t)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob(".*"))
    img = mpimg.imread(path)[..., :3]
    assert img.shape == (384, 256, 3)
    mine = render_meshes(pair, 256, 384, "three_quarter") / 255.0

    def bodies(im):  # saturated pixels: the purple and green bodies, not floor or sky
        return im.max(-1) - im.min(-1) > 0.15

    a, b = bodies(img), bodies(mine)
    iou = (a & b).sum() / (a | b).sum()
    assert iou > 0.9, iou  # same camera, same framing
    for col in (PURPLE, GREEN):  # both bodies are there with their hues
        d = img[a] / np.linalg.norm(img[a], axis=1, keepdims=True)
        c = np.asarray(col[:3]) / np.linalg.norm(col[:3])
        assert np.mean(d @ c > 0.98) > 0.2
    import bpy

    n_scenes, n_objects = len(bpy.data.scenes), len(bpy.data.objects)
    render_with_blender(pair[:1], tmp_path / "one.png", 64, 96, "side")
    assert (len(bpy.data.scenes), len(bpy.data.objects)) == (n_scenes, n_objects)  # cleaned up
    assert render_png(tmp_path / "auto.png", pair, 64, 96, backend="auto") == "blender"


@pytest.mark.blender
def test_blender_imports_our_glb(tmp_path, pair):
    bpy = pytest.importorskip("bpy")
    path = write_glb(tmp_path / "pair.glb", pair)
    before = set(bpy.data.objects)
    assert bpy.ops.import_scene.gltf(filepath=str(path)) == {"FINISHED"}
    new = [o for o in bpy.data.objects if o not in before]
    try:
        got = {o.name: o for o in new if o.type == "MESH"}
        assert set(got) == {"C", "R"}
        assert len(got["C"].data.vertices) == len(pair[0]["vertices"])
        assert got["C"].dimensions[2] == pytest.approx(1.685, abs=0.01)  # tall along Blender Z
    finally:
        for o in new:
            bpy.data.objects.remove(o)


def test_blender_missing_is_a_clean_error(tmp_path, monkeypatch, pair):
    import builtins

    from gnochi_core.render import blender

    real_import = builtins.__import__

    def no_bpy(name, *args, **kw):
        if name == "bpy":
            raise ImportError("No module named 'bpy'")
        return real_import(name, *args, **kw)

    monkeypatch.setattr(builtins, "__import__", no_bpy)
    with pytest.raises(RuntimeError, match="needs the `bpy` module"):
        blender.render_with_blender(pair[:1], tmp_path / "x.png", 32, 48)
    assert not (tmp_path / "x.png").exists()
