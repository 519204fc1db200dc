"""Render meshes with Blender's Workbench engine through the `bpy` module (imported lazily).

The picture matches the numpy renderer's camera (`camera.frame_points`): same view, field of
view and framing. Everything is built in a scene of its own, which is removed afterwards, so
the file open in Blender (if any) is left untouched. SMPL coordinates become Blender's only
here: blender (x, y, z) = (x, -z, y).

Headless (PyPI `bpy` 5.0.1, no display, no GPU) Workbench runs on Mesa's software EGL; Blender
prints a few harmless `EGL_BAD_MATCH` lines on stderr while it sets up its context.
"""

from __future__ import annotations

import logging
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from gnochi_core.render.camera import DEFAULT_VIEW, frame_points
from gnochi_core.render.mesh import GREY, as_meshes, scene_points, srgb_to_linear

log = logging.getLogger(__name__)

SMPL_TO_BLENDER = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # rows: blender x, y, z
ENGINES = ("BLENDER_WORKBENCH", "CYCLES", "BLENDER_EEVEE")


def _import_bpy():
    try:
        import bpy  # lazy on purpose: `import gnochi_core` never loads bpy
    except ImportError as e:
        raise BlenderRenderError(
            "the Blender render backend needs the `bpy` module (pip install bpy==5.0.1, "
            f"Python 3.11) or Blender's own Python: {e}"
        ) from e
    return bpy


def _to_blender(p: np.ndarray) -> np.ndarray:
    return np.asarray(p, dtype=np.float64) @ SMPL_TO_BLENDER.T


def _new_mesh(bpy, name: str, verts: np.ndarray, faces: np.ndarray, smooth: bool):
    me = bpy.data.meshes.new(name)
    nv, nf = len(verts), len(faces)
    me.vertices.add(nv)
    me.loops.add(3 * nf)
    me.polygons.add(nf)
    me.vertices.foreach_set("co", _to_blender(verts).astype(np.float32).ravel())
    me.loops.foreach_set("vertex_index", np.asarray(faces, dtype=np.int32).ravel())
    me.polygons.foreach_set("loop_start", np.arange(0, 3 * nf, 3, dtype=np.int32))
    me.polygons.foreach_set("use_smooth", np.full(nf, smooth, dtype=bool))
    me.update()
    if me.validate(verbose=False):
        log.warning("mesh %r had invalid geometry; Blender cleaned it", name)
    return me


def _disc(radius: float, y: float, centre_xz, n: int = 96):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack(
        [centre_xz[0] + radius * np.sin(a), np.full(n, y), centre_xz[1] + radius * np.cos(a)], 1
    )
    v = np.concatenate([[[centre_xz[0], y, centre_xz[1]]], ring])
    j = np.arange(n)
    f = np.stack([np.zeros(n, int), 1 + j, 1 + (j + 1) % n], 1)  # counter-clockwise from +Y
    return v, f


class BlenderRenderError(RuntimeError):
    """bpy is missing, or Blender could not build or render the scene."""


def _build_scene(
    bpy, scene, meshes, cam, engine, floor, outline, smooth, samples, studio_light, made
):
    from mathutils import Matrix  # ships with bpy

    def link(name, data):
        obj = bpy.data.objects.new(name, data)
        scene.collection.objects.link(obj)
        made.insert(0, (bpy.data.objects, obj))  # objects go before their data
        return obj

    def material(name, rgba, roughness=0.6):
        mat = bpy.data.materials.new(name)
        made.append((bpy.data.materials, mat))
        lin = [float(c) for c in srgb_to_linear(rgba[:3])] + [float(rgba[3])]
        mat.diffuse_color = lin  # what Workbench shows with color_type MATERIAL
        mat.roughness = roughness
        if engine != "BLENDER_WORKBENCH":
            mat.use_nodes = True
            bsdf = mat.node_tree.nodes.get("Principled BSDF")
            if bsdf is not None:
                bsdf.inputs["Base Color"].default_value = lin
                bsdf.inputs["Roughness"].default_value = roughness
        return mat

    def mesh_object(name, verts, faces, rgba, smooth_faces, roughness=0.6):
        me = _new_mesh(bpy, name, verts, faces, smooth_faces)
        made.append((bpy.data.meshes, me))
        me.materials.append(material(name, rgba, roughness))
        return link(name, me)

    for m in meshes:
        mesh_object(m.name, m.vertices, m.faces, m.color, smooth)
    if floor:
        pts = scene_points(meshes)
        lo, hi = pts.min(0), pts.max(0)
        radius = max(0.6, 0.5 * float(np.hypot(hi[0] - lo[0], hi[2] - lo[2]))) * 1.8
        v, f = _disc(radius, float(lo[1]), 0.5 * (lo + hi)[[0, 2]])
        # white: Workbench's camera-facing studio light shows a grazing floor light grey
        mesh_object("gnochi_floor", v, f, (1.0, 1.0, 1.0, 1.0), False, roughness=1.0)

    cam_data = bpy.data.cameras.new("gnochi_camera")
    made.append((bpy.data.cameras, cam_data))
    cam_data.sensor_fit = "VERTICAL"
    cam_data.angle_y = cam.fov_y
    cam_data.clip_start, cam_data.clip_end = 0.01, 1000.0
    cam_obj = link("gnochi_camera", cam_data)
    mw = np.eye(4)  # Blender cameras look down their local -Z with +Y up
    mw[:3, 0], mw[:3, 1], mw[:3, 2] = (
        _to_blender(cam.right),
        _to_blender(cam.up),
        -_to_blender(cam.forward),
    )
    mw[:3, 3] = _to_blender(cam.eye)
    cam_obj.matrix_world = Matrix(mw.tolist())
    scene.camera = cam_obj

    world = bpy.data.worlds.new("gnochi_world")
    made.append((bpy.data.worlds, world))
    world.color = (1.0, 1.0, 1.0)
    scene.world = world
    if engine != "BLENDER_WORKBENCH":
        world.use_nodes = True
        bg = world.node_tree.nodes.get("Background")
        if bg is not None:
            bg.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)

    r = scene.render
    r.engine = engine
    r.resolution_x, r.resolution_y, r.resolution_percentage = cam.width, cam.height, 100
    r.film_transparent = False
    r.image_settings.file_format = "PNG"
    r.image_settings.color_mode = "RGB"
    r.image_settings.color_depth = "8"
    r.use_file_extension = True
    scene.view_settings.view_transform = "Standard"  # colours as given, not AgX's
    scene.view_settings.look = "None"
    if engine == "BLENDER_WORKBENCH":
        shading = scene.display.shading
        shading.light = "STUDIO"
        shading.studio_light = studio_light
        shading.show_specular_highlight = False
        shading.color_type = "MATERIAL"
        shading.show_shadows = False  # Workbench's stencil shadows band the bodies
        shading.show_object_outline = outline
        shading.object_outline_color = (0.05, 0.05, 0.05)
        scene.display.render_aa = "8"
    elif engine == "CYCLES":
        scene.cycles.device = "CPU"
        scene.cycles.samples = int(samples)
        scene.cycles.use_denoising = False
    else:
        scene.eevee.taa_render_samples = int(samples)


def render_with_blender(
    meshes,
    path: str | Path,
    width: int = 512,
    height: int = 768,
    view=DEFAULT_VIEW,
    *,
    engine: str = "BLENDER_WORKBENCH",
    floor: bool = True,
    outline: bool = True,
    smooth: bool = True,
    samples: int = 16,
    studio_light: str = "paint.sl",
) -> Path:
    """Render `meshes` (dicts/objects with vertices, faces, color, name; SMPL frame) to the PNG
    `path` with Blender, framed like `render_meshes(meshes, width, height, view)`.

    engine: 'BLENDER_WORKBENCH' (default: studio light `studio_light`, material colours,
    outlines), 'CYCLES' (CPU path tracing with `samples` samples) or 'BLENDER_EEVEE' (slow
    without a GPU: its shaders compile on the CPU). Raises BlenderRenderError (a RuntimeError)
    when bpy is missing or the render fails. The file is written atomically; returns its path.
    """
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    meshes = as_meshes(meshes)
    bpy = _import_bpy()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cam = frame_points(scene_points(meshes), width, height, view)
    t0 = time.perf_counter()
    scene = bpy.data.scenes.new("gnochi_render")
    made = []  # (bpy.data collection, datablock) to remove afterwards
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        _build_scene(
            bpy, scene, meshes, cam, engine, floor, outline, smooth, samples, studio_light, made
        )
        scene.render.filepath = tmp
        result = bpy.ops.render.render(write_still=True, scene=scene.name)
        if "FINISHED" not in result or os.path.getsize(tmp) == 0:
            raise BlenderRenderError(f"Blender {engine} render did not finish ({result})")
        os.replace(tmp, path)
    except BlenderRenderError:
        raise
    except (RuntimeError, AttributeError, TypeError, KeyError, ValueError) as e:
        raise BlenderRenderError(f"Blender {engine} render failed: {type(e).__name__}: {e}") from e
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
        for coll, block in made:
            coll.remove(block)
        bpy.data.scenes.remove(scene)
    log.info(
        "blender %s render %dx%d in %.2fs -> %s",
        engine,
        width,
        height,
        time.perf_counter() - t0,
        path,
    )
    return path


def probe_blender(engine: str = "BLENDER_WORKBENCH") -> tuple[bool, str]:
    """Whether bpy imports and `engine` renders a tiny picture here: (ok, reason)."""
    tri = {
        "vertices": np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float),
        "faces": np.array([[0, 1, 2]]),
        "color": GREY,
        "name": "probe",
    }
    with tempfile.TemporaryDirectory(prefix="gnochi_probe_") as d:
        try:
            render_with_blender(
                [tri], Path(d) / "probe.png", 16, 16, "front", engine=engine, floor=False
            )
        except BlenderRenderError as e:
            return False, str(e)
    return True, f"bpy {engine} works"
