"""The Touch option and the default exact refine: the panel's Touch menus, a Generate whose
reaction touches C's shoulder with a palm (measured on the armatures, within 1 cm, and every
candidate's report truthful), the conditioning left bit-identical, and the batch refining by
default (`--no-refine` off, `--touch` reported per frame)."""

from __future__ import annotations

from pathlib import Path

import pytest
from _harness import run_bpy

from gnochi_core.cli.blender import batch_parser, check_touch

SETUP = r"""
import time
import numpy as np
import _scene as S
bridge = S.reset()
sess = importlib.import_module(ADDON + ".session")
cond = S.posed_mixamo()
before = S.snapshot(cond)
cp = bridge.copilot()


def target_distance(pose_r, pose_c, target):
    return S.region_distance(cp, pose_r, pose_c, *target.split(":"))
"""


@pytest.mark.blender
@pytest.mark.slow
def test_touch_menu_generates_a_touch_on_the_shoulder(installed_user_dir, tmp_path):
    res = run_bpy(
        SETUP
        + r"""
wm = bpy.context.window_manager
session, settings = wm.gnochi, bpy.context.scene.gnochi
# Defaults: exact refine on, no touch, the nearest palm.
assert session.exact_refine is True
assert (session.touch_region, session.touch_with) == ("NONE", "NEAREST_PALM")
items = {i.identifier: i for i in session.bl_rna.properties["touch_region"].enum_items}
assert items["NONE"].name == "None"
assert items["left_shoulder_top"].name == "Left shoulder top"
assert "left_shoulder_top" in items["left_shoulder_top"].description
assert {"right_palm", "left_palm"} <= {
    i.identifier for i in session.bl_rna.properties["touch_with"].enum_items}

# A plain click refines by default; the Blender click's time, after the first.
session.samples, session.seed = 4, 3
clicks = []
for _ in range(3):
    t0 = time.perf_counter()
    assert bpy.ops.gnochi.generate_reaction() == {"FINISHED"}
    clicks.append(time.perf_counter() - t0)
RESULT["refine_click_s"] = clicks
assert all(c.refined and not c.touch_target for c in session.candidates)
reactions = sess._state["reactions"]
assert all(r.info["refine_inter_cm3"] <= 1.0 for r in reactions)
assert session.shown_touch == ""

# Touch: C's left shoulder top, the nearest palm. Every candidate's report is truthful
# (met <=> its pose is within 1 cm); the first seed with a met candidate is kept.
session.touch_region = "left_shoulder_top"
pose_c = sess.unpack_pose(session.pose_c_hex)
found, log = None, []
for seed in (3, 2, 0, 1, 4, 5, 6, 7):
    session.seed = seed
    t0 = time.perf_counter()
    assert bpy.ops.gnochi.generate_reaction() == {"FINISHED"}
    dt = time.perf_counter() - t0
    pose_c = sess.unpack_pose(session.pose_c_hex)
    for c in session.candidates:
        assert c.refined and c.touch_target.startswith("left_shoulder_top:"), c.touch_target
        assert c.touch_target.split(":")[1] in ("right_palm", "left_palm")
        d = target_distance(sess.unpack_pose(c.pose_hex), pose_c, c.touch_target)
        log.append((seed, c.index, c.touch_met, float(d), c.touch_reason))
        assert c.touch_met == (d <= 0.01), (c.touch_met, d, c.touch_reason)
        assert abs(d - c.touch_distance_m) < 1e-6, (d, c.touch_distance_m)
        assert c.touch_met or c.touch_reason, "an unmet target says why"
    if any(c.touch_met for c in session.candidates):
        found = seed
        RESULT["touch_click_s"] = dt
        break
RESULT["log"], RESULT["seed"], RESULT["status"] = log, found, session.status
assert found is not None, log
met = [i for i, c in enumerate(session.candidates) if c.touch_met]
assert session.active_candidate == met[0], (session.active_candidate, met)
assert f"touch met by {len(met)}/4" in session.status, session.status
assert session.shown_touch.startswith("right palm on C's left shoulder top: met") or \
    session.shown_touch.startswith("left palm on C's left shoulder top: met"), session.shown_touch

# Measured on the armatures: the reaction as posed, then as keyed.
shown = session.candidates[session.active_candidate]
reaction = settings.reaction
def on_armatures():
    dg = bpy.context.evaluated_depsgraph_get()
    pr, _ = bridge.read_pose(reaction, dg, ground_scale=session.ground_scale)
    pc, _ = bridge.read_pose(cond, dg)
    return float(target_distance(pr, pc, shown.touch_target))
RESULT["posed_m"] = on_armatures()
assert RESULT["posed_m"] <= 0.01, RESULT["posed_m"]
assert bpy.ops.gnochi.keyframe_reaction() == {"FINISHED"}
bpy.context.scene.frame_set(1)
bpy.context.scene.frame_set(5)
RESULT["keyed_m"] = on_armatures()
assert RESULT["keyed_m"] <= 0.01, RESULT["keyed_m"]
assert S.snapshot(cond) == before, "Generate with a touch changed the conditioning"

# One region of R named: the candidates touch with it (or say why not).
session.touch_with, session.samples, session.exact_refine = "left_palm", 1, False
assert bpy.ops.gnochi.generate_reaction() == {"FINISHED"}
c = session.candidates[0]
assert c.refined and c.touch_target == "left_shoulder_top:left_palm"
d = target_distance(sess.unpack_pose(c.pose_hex), pose_c, c.touch_target)
assert c.touch_met == (d <= 0.01) and (c.touch_met or c.touch_reason)
# The slider between candidates is not refined, and the readout says so.
session.touch_with, session.samples = "NEAREST_PALM", 2
assert bpy.ops.gnochi.generate_reaction() == {"FINISHED"}
session.blend_t = 0.5
assert session.shown_touch == "not refined between candidates"
assert S.snapshot(cond) == before
""",
        Path(installed_user_dir["user_dir"]),
        tmp_path,
    )
    print({k: v for k, v in res.items() if k != "log"})


BATCH = r"""
import contextlib, importlib, io
import _scene as S
shot = os.environ["SHOT"]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.preferences.addon_enable(module=ADDON)
cond = S.build_rig("Mixamo", "mixamo", fbx_style=True)
P = "mixamorig:"
S.pose_rig(cond, {P + "LeftArm": ((0, 0, 1), -0.8), P + "RightForeArm": ((1, 0, 0), 0.5),
                  P + "Hips": ((0, 1, 0), 0.2)}, key_frames=(1, 3))
bpy.ops.wm.save_as_mainfile(filepath=shot)
batch = importlib.import_module(ADDON + ".batch")
for name, extra in (("default", []), ("no_refine", ["--no-refine"]),
                    ("touch", ["--touch", "left_shoulder_top:right_palm"]),
                    ("touch_no_refine", ["--touch", "left_shoulder_top:right_palm",
                                         "--no-refine"])):
    bpy.ops.wm.open_mainfile(filepath=shot)
    out = os.path.join(os.path.dirname(shot), name + ".blend")
    argv = ["--conditioning", "Mixamo", "--frames", "1-3", "--seed", "3", "--out", out,
            "--json"] + extra
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = batch.main(argv)
    lines = buf.getvalue().strip().splitlines()
    RESULT[name] = {"code": code, "summary": json.loads(lines[-1]) if code == 0 else None}
"""


@pytest.mark.blender
@pytest.mark.slow
def test_batch_refines_by_default(installed_user_dir, tmp_path):
    res = run_bpy(
        BATCH,
        Path(installed_user_dir["user_dir"]),
        tmp_path,
        enable=False,
        env={"SHOT": str(tmp_path / "shot.blend")},
    )
    on, off, touch = (res[k]["summary"] for k in ("default", "no_refine", "touch"))
    assert res["default"]["code"] == res["no_refine"]["code"] == res["touch"]["code"] == 0
    assert on["refine"] is True and on["frames"] == on["keys"] == 3
    assert on["refine_inter_cm3_max"] <= 1.0, on  # the refine's exact Inter, every frame
    assert on["touch"] is None and on["touch_met_rate"] is None and on["touch_unmet"] == []
    assert off["refine"] is False and off["refine_inter_cm3_max"] is None
    assert off["frames"] == off["keys"] == 3
    assert touch["refine"] is True and touch["refine_inter_cm3_max"] <= 1.0
    assert touch["touch"] == "left_shoulder_top:right_palm"
    assert 0.0 <= touch["touch_met_rate"] <= 1.0
    unmet = touch["touch_unmet"]
    assert len(unmet) == round(3 * (1.0 - touch["touch_met_rate"]))
    assert all(
        u["frame"] in (1, 2, 3) and "left_shoulder_top:right_palm: " in u["reason"] for u in unmet
    ), unmet
    assert res["touch_no_refine"]["code"] == 2  # --touch needs the refine
    print(
        {
            k: v["summary"]
            and {
                kk: v["summary"][kk]
                for kk in ("seconds", "touch_met_rate", "refine_inter_cm3_max", "inter_cm3_mean")
            }
            for k, v in res.items()
        }
    )


def test_batch_refine_flags_and_touch_parse():
    base = ["--conditioning", "C", "--frames", "1", "--out", "g.blend"]
    p = batch_parser()
    assert p.parse_args(base).refine is True
    assert p.parse_args(base + ["--refine"]).refine is True
    assert p.parse_args(base + ["--no-refine"]).refine is False
    with pytest.raises(SystemExit):
        p.parse_args(base + ["--refine", "--no-refine"])
    a = p.parse_args(base + ["--touch", "left_shoulder_top:right_palm"])
    check_touch(a)  # a valid target
    assert a.touch == "left_shoulder_top:right_palm"
    with pytest.raises(ValueError, match="--touch 'left_shoulder_top:nose'.*valid regions"):
        check_touch(p.parse_args(base + ["--touch", "left_shoulder_top:nose"]))
    with pytest.raises(ValueError, match="drop --no-refine"):
        check_touch(p.parse_args(base + ["--touch", "left_shoulder_top:right_palm", "--no-refine"]))
