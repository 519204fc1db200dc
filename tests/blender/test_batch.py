"""Headless batch over 10 frames: a new .blend with 10 reaction keys, the input untouched
(checksum), through `gnochi blender batch` and through the shipped script as Blender runs it."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from _harness import REPO, run_bpy

pytestmark = [pytest.mark.blender, pytest.mark.slow]

MAKE_SHOT = r"""
import _scene as S
bpy.ops.wm.read_factory_settings(use_empty=True)
cond = S.build_rig("Mixamo", "mixamo", fbx_style=True)
P = "mixamorig:"
S.pose_rig(cond, {P + "LeftArm": ((0, 0, 1), -0.8), P + "RightForeArm": ((1, 0, 0), 0.5),
                  P + "Hips": ((0, 1, 0), 0.2)}, key_frames=(1, 5, 10))
bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 10
bpy.ops.wm.save_as_mainfile(filepath=os.environ["SHOT"])
"""

CHECK_OUT = r"""
import _scene as S
bpy.ops.wm.open_mainfile(filepath=os.environ["OUT"])
reaction = bpy.data.objects[os.environ["REACTION"]]
frames = set()
for fc in S.fcurves(reaction):
    frames.update(round(k.co[0]) for k in fc.keyframe_points)
RESULT["reaction_key_frames"] = sorted(frames)
RESULT["reaction_fcurves"] = len(S.fcurves(reaction))
RESULT["cond"] = S.snapshot(bpy.data.objects["Mixamo"])["keys"]
"""


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _shot(user: Path, tmp_path: Path) -> Path:
    shot = tmp_path / "shot.blend"
    run_bpy(MAKE_SHOT, user, tmp_path, enable=False, env={"SHOT": str(shot)})
    return shot


def _check(user: Path, tmp_path: Path, out: Path, shot: Path, reaction: str) -> dict:
    res = run_bpy(CHECK_OUT, user, tmp_path, env={"OUT": str(out), "REACTION": reaction})
    base = run_bpy(
        CHECK_OUT.replace('os.environ["OUT"]', 'os.environ["SHOT"]').replace(
            'reaction = bpy.data.objects[os.environ["REACTION"]]',
            'reaction = bpy.data.objects["Mixamo"]',
        ),
        user,
        tmp_path,
        env={"SHOT": str(shot), "REACTION": "Mixamo"},
    )
    assert res["reaction_key_frames"] == list(range(1, 11))
    assert res["cond"] == base["cond"], "the batch changed the conditioning's keys"
    return res


def test_shipped_script_as_blender_runs_it(installed_user_dir, tmp_path):
    """`blender -b shot.blend --python batch.py -- ...`, emulated with the bpy module: open the
    file, then run the installed extension's batch.py as __main__ with Blender's argv."""
    user = Path(installed_user_dir["user_dir"])
    shot = _shot(user, tmp_path)
    sha = _sha(shot)
    out = tmp_path / "keyed.blend"
    res = run_bpy(
        r"""
import runpy
shot, out = os.environ["SHOT"], os.environ["OUT"]
bpy.ops.wm.open_mainfile(filepath=shot)
script = os.path.join(os.path.dirname(bridge.__file__), "batch.py")
argv = ["--conditioning", "Mixamo", "--frames", "1-10", "--samples", "2", "--seed", "4",
        "--out", out, "--json"]
# a bad call first: the input as the output is refused (exit 2), nothing written
sys.argv = ["blender", "-b", shot, "--python", script, "--"] + argv[:-2] + ["--out", shot]
try:
    runpy.run_path(script, run_name="__main__")
except SystemExit as e:
    RESULT["refused"] = e.code
import io, contextlib
sys.argv = ["blender", "-b", shot, "--python", script, "--"] + argv
buf = io.StringIO()
with contextlib.redirect_stdout(buf):
    try:
        runpy.run_path(script, run_name="__main__")
    except SystemExit as e:
        RESULT["code"] = e.code
RESULT["summary"] = json.loads(buf.getvalue().strip().splitlines()[-1])
RESULT["session_file"] = bpy.data.filepath
""",
        user,
        tmp_path,
        env={"SHOT": str(shot), "OUT": str(out)},
    )
    assert res["refused"] == 2
    assert res["code"] == 0
    s = res["summary"]
    assert {"frames", "keys", "inter_cm3_mean", "contact_rate", "out"} <= set(s)
    assert s["frames"] == 10 and s["keys"] == 10 and s["out"] == str(out.resolve())
    assert 0.0 <= s["contact_rate"] <= 1.0 and s["inter_cm3_mean"] >= 0.0
    assert Path(res["session_file"]) == shot  # saved a copy; the session stayed on the input
    assert _sha(shot) == sha == s["input_sha256"]
    _check(user, tmp_path, out, shot, s["reaction"])


def test_cli_batch(installed_user_dir, tmp_path):
    user = Path(installed_user_dir["user_dir"])
    shot = _shot(user, tmp_path)
    sha = _sha(shot)
    out = tmp_path / "out" / "keyed.blend"
    env = dict(os.environ)
    for k in ("RESOURCES", "CONFIG", "SCRIPTS", "EXTENSIONS"):
        env["BLENDER_USER_" + k] = str(tmp_path / "cli_user" / k.lower())
    cmd = [
        sys.executable,
        "-m",
        "gnochi_core.cli.main",
        "blender",
        "batch",
        "--blend",
        str(shot),
        "--conditioning",
        "Mixamo",
        "--frames",
        "1-10",
        "--samples",
        "1",
        "--seed",
        "7",
        "--smooth",
        "1",
        "--out",
        str(out),
        "--json",
    ]
    env["GNOCHI_PROGRESS_S"] = "0"  # a progress line on every frame, not every 5 s
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    s = json.loads(proc.stdout)
    assert s["frames"] == 10 and s["keys"] == 10 and s["out"] == str(out.resolve())
    assert {"frames", "keys", "inter_cm3_mean", "contact_rate", "out"} <= set(s)
    # progress: done / total, rate and ETA while it runs, then the final count
    assert "GNOCHI batch: decoded 1/10 frames (10.0%)" in proc.stderr
    assert "ETA" in proc.stderr and "GNOCHI batch: decoded 10/10 frames" in proc.stderr
    assert _sha(shot) == sha
    _check(user, tmp_path, out, shot, s["reaction"])
    # Writing over the input, or over an existing output without --force, is refused.
    for extra in (["--out", str(shot)], ["--out", str(out)]):
        bad = cmd[: cmd.index("--out")] + extra
        p = subprocess.run(bad, capture_output=True, text=True, env=env, cwd=REPO, timeout=600)
        assert p.returncode == 2 and "error:" in p.stderr, p.stderr[-2000:]
    assert _sha(shot) == sha


def test_shipped_script_from_a_bare_copy(extension_zip, tmp_path):
    """batch.py run from an unzipped copy of the extension in a Blender where it is not
    installed: it loads its own package and unpacks the bundled wheel into a temp folder."""
    import zipfile

    user = tmp_path / "bare_user"
    shot = _shot(user, tmp_path)
    sha = _sha(shot)
    copy = tmp_path / "copy" / "gnochi_copilot"
    with zipfile.ZipFile(extension_zip.zip) as z:
        z.extractall(copy)
    files_before = sorted(p.relative_to(copy) for p in copy.rglob("*"))
    out = tmp_path / "bare.blend"
    res = run_bpy(
        r"""
import runpy, io, contextlib
shot, out, script = os.environ["SHOT"], os.environ["OUT"], os.environ["SCRIPT"]
try:
    import gnochi_core  # noqa: F401
    raise SystemExit("gnochi_core must not be importable before the script runs")
except ImportError:
    pass
bpy.ops.wm.open_mainfile(filepath=shot)
sys.argv = ["blender", "-b", shot, "--python", script, "--", "--conditioning", "Mixamo",
            "--frames", "1-10", "--out", out, "--json"]
buf = io.StringIO()
with contextlib.redirect_stdout(buf):
    try:
        runpy.run_path(script, run_name="__main__")
    except SystemExit as e:
        RESULT["code"] = e.code
RESULT["summary"] = json.loads(buf.getvalue().strip().splitlines()[-1])
import gnochi_core
RESULT["core"] = gnochi_core.__file__
""",
        user,
        tmp_path,
        enable=False,
        env={"SHOT": str(shot), "OUT": str(out), "SCRIPT": str(copy / "batch.py")},
    )
    assert res["code"] == 0
    assert res["summary"]["frames"] == 10 and res["summary"]["keys"] == 10
    assert not Path(res["core"]).is_relative_to(copy)  # unpacked into a temp folder
    assert sorted(p.relative_to(copy) for p in copy.rglob("*")) == files_before
    assert _sha(shot) == sha
