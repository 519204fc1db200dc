"""The README picture: a headless Workbench render of a conditioning GNOCHI body posed from a
shipped example and the reaction Generate gives it, both as Blender deformed them.

The test writes to a temp folder only. `scripts/blender_picture.sh` runs it with
GNOCHI_DOCS_PICTURE set, which also copies the render to docs/img/blender_reaction.png (with
the shipped weights only: untrained test weights make no picture worth showing)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from _harness import REPO, run_bpy, weights_kind

pytestmark = [pytest.mark.blender, pytest.mark.slow]

DOCS_PNG = REPO / "docs" / "img" / "blender_reaction.png"


def test_render_conditioning_and_reaction(installed_user_dir, tmp_path):
    target = tmp_path / "blender_reaction.png"
    res = run_bpy(
        r"""
import numpy as np
from gnochi_core.io.examples import resolve_pose
from gnochi_core.rig.frames import blender_to_gnochi
from gnochi_core.render import GREEN, PURPLE
from gnochi_core.render.blender import render_with_blender

import _scene as S
bridge = S.reset()
assert bpy.ops.gnochi.add_body() == {"FINISHED"}
cond = bpy.context.active_object
cond.name = "Conditioning"
bridge.write_pose(cond, resolve_pose(os.environ["EXAMPLE"]))
wm = bpy.context.window_manager
wm.gnochi.samples, wm.gnochi.seed = 4, 0
assert bpy.ops.gnochi.generate_reaction() == {"FINISHED"}
reaction = bpy.context.scene.gnochi.reaction
assert bpy.ops.gnochi.measure_candidates() == {"FINISHED"}
assert all(c.measured for c in wm.gnochi.candidates)
# the closest candidate that does not interpenetrate much
best = min(range(len(wm.gnochi.candidates)),
           key=lambda i: (wm.gnochi.candidates[i].inter_cm3 > 5.0,
                          abs(wm.gnochi.candidates[i].min_distance_m)))
wm.gnochi.active_candidate = best
dg = bpy.context.evaluated_depsgraph_get()
meshes = []
for arm, color in ((cond, PURPLE), (reaction, GREEN)):
    ob = [c for c in arm.children if c.type == "MESH"][0].evaluated_get(dg)
    me = ob.to_mesh()
    v = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", v)
    v = (np.array(ob.matrix_world) @ np.c_[v.reshape(-1, 3), np.ones(len(me.vertices))].T).T[:, :3]
    f = np.empty(len(me.polygons) * 3, np.int32)
    me.polygons.foreach_get("vertices", f)
    meshes.append({"vertices": blender_to_gnochi(v), "faces": f.reshape(-1, 3),
                   "color": color, "name": arm.name})
    ob.to_mesh_clear()
render_with_blender(meshes, os.environ["PNG"], 768, 768, view=(35.0, 10.0))
c = wm.gnochi.candidates[best]
RESULT.update(inter=c.inter_cm3, dist=c.min_distance_m, contact=c.contact, best=best)
""",
        Path(installed_user_dir["user_dir"]),
        tmp_path,
        env={"PNG": str(target), "EXAMPLE": "hand_on_shoulder"},
    )
    mpimg = pytest.importorskip("matplotlib.image")
    img = np.round(mpimg.imread(target) * 255)
    assert img.shape[:2] == (768, 768)
    px = img.reshape(-1, img.shape[-1])[:, :3].astype(int)
    purple = ((px[:, 2] - px[:, 1]) > 40) & ((px[:, 0] - px[:, 1]) > 20)
    green = ((px[:, 1] - px[:, 0]) > 30) & ((px[:, 1] - px[:, 2]) > 30)
    assert purple.mean() > 0.01 and green.mean() > 0.01, (purple.mean(), green.mean())
    print(res, target)
    assert np.isfinite(res["inter"])
    if os.environ.get("GNOCHI_DOCS_PICTURE") and weights_kind() == "shipped":
        shutil.copyfile(target, DOCS_PNG)
