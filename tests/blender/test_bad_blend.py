"""`gnochi blender batch` on a damaged .blend: one line naming the file (exit 2), neither bpy's
RuntimeError traceback nor Blender's own read errors, the input unchanged, nothing written."""

from __future__ import annotations

import sys

import pytest
from _harness import REPO, run_bpy

sys.path.insert(0, str(REPO / "tests"))
from cli_case import run_gnochi  # noqa: E402

pytestmark = [pytest.mark.blender]

SAVE_EMPTY = r"""
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.object.armature_add()
bpy.ops.wm.save_as_mainfile(filepath=os.environ["SHOT"], compress=False)
"""


@pytest.mark.parametrize("keep", [0.5, 0.05])
def test_truncated_blend_is_one_line(tmp_path, keep):
    shot = tmp_path / "shot.blend"
    run_bpy(SAVE_EMPTY, tmp_path / "user", tmp_path, enable=False, env={"SHOT": str(shot)})
    data = shot.read_bytes()
    assert data.startswith(b"BLENDER")
    bad = tmp_path / "cut.blend"
    bad.write_bytes(data[: int(len(data) * keep)])
    out = tmp_path / "out.blend"
    r = run_gnochi(
        ["blender", "batch", "--blend", bad, "--conditioning", "Armature", "--frames", "1-2"]
        + ["--out", out],
        inputs=[bad],
        timeout=300,
    )
    r.assert_user_error(names=[bad, "Blender could not read it", "truncated"])
    assert "RuntimeError" not in r.stderr and not out.exists()
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("gnochi blender: error: --blend"), r.stderr
