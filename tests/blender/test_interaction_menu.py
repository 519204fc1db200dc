"""The Interaction menu and `blender batch --interaction`: with label-conditioned weights
(variant e, trained tiny here on the toy set's two labels, hug and back_to_back) the menu lists
Any, Hug, Back to back; Generate for hug gives candidates labelled hug whose refine reports
each of the hug's declared contacts truthfully (met <=> within 1 cm, measured as the touch
refine measures a target), the panel's candidate meets its met ones on the armatures, the
slider decodes with the candidates' own labels, and the conditioning stays bit-identical. The
batch refuses an unknown label before Blender loads, listing the valid ones, and records the
label per frame. With the shipped weights (variant e) the menu holds Any and every archetype."""

from __future__ import annotations

import io
from argparse import Namespace
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pytest
from _harness import run_bpy

from gnochi_core.cli.blender import check_interaction
from gnochi_core.models.loader import default_variant

LABELS = ["any", "hug", "back_to_back"]


def _gnochi(*argv) -> tuple[int, str, str]:
    from gnochi_core.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        rc = main(list(argv))
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def weights_e(labelled_weights):
    """The conftest's tiny variant e (hug, back_to_back): its weights folder."""
    return labelled_weights["w"]


SETUP = r"""
import time
import numpy as np
import _scene as S
from gnochi_core.copilot.copilot import slerp
from gnochi_core.synth.contacts import touch_alternatives

bridge = S.reset()
sess = importlib.import_module(ADDON + ".session")
cond = S.posed_mixamo(turn_hips=False)
before = S.snapshot(cond)
wm = bpy.context.window_manager
session, settings = wm.gnochi, bpy.context.scene.gnochi
cp = bridge.copilot()
FACES = np.asarray(cp.body.faces)
# The menu as Blender shows it (a dynamic enum: its items come from the add-on's callback)
props = importlib.import_module(ADDON + ".properties")
UI = bpy.types.UILayout
menu = [(ident, UI.enum_item_name(session, "interaction", ident),
         UI.enum_item_description(session, "interaction", ident))
        for ident, *_ in props._interaction_items(session, bpy.context)]
RESULT["menu"] = [m[:2] for m in menu]
try:
    session.interaction = "tango"
    raise AssertionError("the menu took an unknown interaction")
except TypeError:
    pass
RESULT["interactions"] = cp.interactions()


def distance(pose_r, pose_c, c_region, r_region):
    return S.region_distance(cp, pose_r, pose_c, c_region, r_region)
"""


@pytest.mark.blender
@pytest.mark.slow
def test_interaction_menu_generates_labelled_candidates(installed_user_dir, tmp_path, weights_e):
    res = run_bpy(
        SETUP
        + r"""
assert session.interaction == "any"  # the default: the first item
docs = cp.interaction_docs()
for ident, name, desc in menu:
    assert docs[ident].split(" (")[0] in desc, (ident, desc)

# Hug: every candidate is decoded for hug, and its refine reports the hug's declared contacts
# (one reading of them) truthfully; seeds are tried until the panel's candidate meets one.
readings = [sorted((t.c_region, t.r_region) for t in ts) for _, ts in touch_alternatives("hug")]
session.interaction, session.samples = "hug", 3
assert session.interaction == "hug"
found, log = None, []
for seed in (0, 2, 1, 3, 4):
    session.seed = seed
    t0 = time.perf_counter()
    assert bpy.ops.gnochi.generate_reaction() == {"FINISHED"}
    dt = time.perf_counter() - t0
    pose_c = sess.unpack_pose(session.pose_c_hex)
    reactions = sess._state["reactions"]
    for c, r in zip(session.candidates, reactions):
        assert c.interaction == r.interaction == "hug", (c.interaction, r.interaction)
        assert c.refined and c.touch_target and r.info["refine_inter_cm3"] <= 1.0
        targets = r.info["targets"]
        assert sorted((t["c_region"], t["r_region"]) for t in targets) in readings, targets
        assert c.touch_count == len(targets)
        assert c.touch_met_count == sum(t["met"] for t in targets)
        pose_r = sess.unpack_pose(c.pose_hex)
        for t in targets:
            d = distance(pose_r, pose_c, t["c_region"], t["r_region"])
            log.append((seed, c.index, t["c_region"], t["r_region"], t["met"], d))
            assert t["met"] == (d <= 0.01), (t, d)
            assert abs(d - t["distance_after_m"]) < 1e-6, (t, d)
            assert t["met"] or t["reason"], "an unmet contact says why"
    counts = [c.touch_met_count for c in session.candidates]
    assert session.active_candidate == counts.index(max(counts)), (session.active_candidate, counts)
    if max(counts) > 0:
        found, RESULT["hug_click_s"] = seed, dt
        break
RESULT["log"], RESULT["seed"], RESULT["status"] = log, found, session.status
assert found is not None, log
assert "hug contacts" in session.status, session.status
assert "met)" in session.shown_touch, session.shown_touch

# The panel's candidate, on the armatures: its met contacts within 2 cm.
i = session.active_candidate
dg = bpy.context.evaluated_depsgraph_get()
pr, _ = bridge.read_pose(settings.reaction, dg, ground_scale=session.ground_scale)
pc, _ = bridge.read_pose(cond, dg)
posed = [distance(pr, pc, t["c_region"], t["r_region"])
         for t in sess._state["reactions"][i].info["targets"] if t["met"]]
RESULT["posed_m"] = posed
assert posed and max(posed) <= 0.02, posed
assert S.snapshot(cond) == before, "Generate for hug changed the conditioning"

# Any, no refine: each candidate keeps the label the classifier drew, decoding its z with it
# reproduces it, and the slider decodes with the nearer candidate's label.
session.interaction, session.exact_refine, session.samples, session.seed = "any", False, 8, 5
assert bpy.ops.gnochi.generate_reaction() == {"FINISHED"}
pose_c = sess.unpack_pose(session.pose_c_hex)
cands = list(session.candidates)
RESULT["any_labels"] = [c.interaction for c in cands]
assert {c.interaction for c in cands} <= {"hug", "back_to_back"}
for c in cands:
    again = cp.decode(pose_c, sess.unpack(c.z_hex, (-1,)), interaction=c.interaction)
    shown = sess.unpack_pose(c.pose_hex)  # equal up to float32 batching (about 1e-6)
    assert np.abs(again.pose.axis_angle - shown.axis_angle).max() < 1e-5
    assert np.abs(again.pose.transl - shown.transl).max() < 1e-5
    assert not c.touch_target  # no refine, no contacts
pair = next(((i, j) for i in range(8) for j in range(8)
             if cands[i].interaction != cands[j].interaction), None)
RESULT["mixed_pair"] = pair is not None
if pair is None:  # the classifier drew one label for all: give B the other one
    pair = (0, 1)
    cands[1].interaction = "hug" if cands[0].interaction == "back_to_back" else "back_to_back"
session.candidate_a, session.candidate_b = pair
a, b = cands[pair[0]], cands[pair[1]]
z = slerp(sess.unpack(a.z_hex, (-1,)), sess.unpack(b.z_hex, (-1,)), 0.5)
_, tr_a = cp.decode_poses(pose_c, z, labels=a.interaction)
_, tr_b = cp.decode_poses(pose_c, z, labels=b.interaction)
assert np.abs(tr_a - tr_b).max() > 0.1  # the labels place R apart: the check below tells them
# each end's offset from its own plain decode, which the slider carries along (nonzero for a
# candidate relabelled above)
offset = []
for c in (a, b):
    _, tr_c = cp.decode_poses(pose_c, sess.unpack(c.z_hex, (-1,)), fix=session.fix_collisions,
                              labels=c.interaction)
    offset.append(sess.unpack_pose(c.pose_hex).transl - tr_c[0])
for t in (0.25, 0.5, 0.75):
    session.blend_t = t
    label = a.interaction if t <= 0.5 else b.interaction
    assert sess._state["shown"][1]["label"] == label, (sess._state["shown"][1]["label"], label)
    z = slerp(sess.unpack(a.z_hex, (-1,)), sess.unpack(b.z_hex, (-1,)), t)
    aa, tr = cp.decode_poses(pose_c, z, fix=session.fix_collisions, labels=label)
    want = tr[0] + (1 - t) * offset[0] + t * offset[1]
    dg = bpy.context.evaluated_depsgraph_get()
    pr, _ = bridge.read_pose(settings.reaction, dg, ground_scale=session.ground_scale)
    assert np.abs(pr.transl - want).max() < 0.01, (pr.transl, want)
assert sess.measure_shown(bpy.context)
RESULT["pair_labels"] = [a.interaction, b.interaction]
assert S.snapshot(cond) == before
""",
        Path(installed_user_dir["user_dir"]),
        tmp_path,
        env={"GNOCHI_WEIGHTS": str(weights_e)},
    )
    assert res["interactions"] == LABELS
    assert res["menu"] == [["any", "Any"], ["hug", "Hug"], ["back_to_back", "Back to back"]]
    print({k: v for k, v in res.items() if k != "log"})


@pytest.mark.blender
@pytest.mark.slow
def test_shipped_weights_offer_every_interaction(installed_user_dir, tmp_path):
    """The shipped weights (variant e): the menu offers Any and every archetype; a click for
    Hug (4 samples, seed 0, the default exact refine) gives candidates decoded for hug, each
    at exact Inter <= 1 cm³, whose report of the hug's declared contacts is truthful (met <=>
    within 1 cm, measured on the candidate's pose); the conditioning is left bit-identical.
    How many contacts the shipped model meets is measured in docs/results.md."""
    from gnochi_core.synth.contacts import label_names

    res = run_bpy(
        SETUP
        + r"""
from gnochi_core.synth.contacts import label_realization
assert session.interaction == "any"
session.interaction, session.samples, session.seed = "hug", 4, 0
assert bpy.ops.gnochi.generate_reaction() == {"FINISHED"}
pose_c = sess.unpack_pose(session.pose_c_hex)
RESULT["labels"] = [c.interaction for c in session.candidates]
RESULT["inter"], RESULT["truthful"], RESULT["hug"] = [], [], []
for c, r in zip(session.candidates, sess._state["reactions"]):
    RESULT["inter"].append(r.info["refine_inter_cm3"])
    pose_r = sess.unpack_pose(c.pose_hex)
    for t in r.info["targets"]:
        d = distance(pose_r, pose_c, t["c_region"], t["r_region"])
        RESULT["truthful"].append(bool(t["met"]) == (d <= 0.01) and bool(t["met"] or t["reason"]))
    vc = cp.body.forward(pose_c.axis_angle, pose_c.transl).vertices
    vr = cp.body.forward(pose_r.axis_angle, pose_r.transl).vertices
    RESULT["hug"].append(label_realization(vc, vr, FACES, cp.regions, "hug")["worst_m"])
assert S.snapshot(cond) == before
""",
        Path(installed_user_dir["user_dir"]),
        tmp_path,
    )
    assert default_variant(None) == "e"
    assert res["interactions"] == ["any"] + label_names()
    assert [m[0] for m in res["menu"]] == ["any"] + label_names()
    assert res["labels"] == ["hug"] * 4
    assert max(res["inter"]) <= 1.0, res
    assert res["truthful"] and all(res["truthful"]), res
    print(res)


BATCH = r"""
import contextlib, importlib, io
import _scene as S
shot = os.environ["SHOT"]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.preferences.addon_enable(module=ADDON)
cond = S.build_rig("Mixamo", "mixamo", fbx_style=True)
P = "mixamorig:"
S.pose_rig(cond, {P + "LeftArm": ((0, 0, 1), -0.8), P + "RightForeArm": ((1, 0, 0), 0.5)},
           key_frames=(1, 2))
bpy.ops.wm.save_as_mainfile(filepath=shot)
batch = importlib.import_module(ADDON + ".batch")
for name, extra in (("hug", ["--interaction", "hug"]), ("tango", ["--interaction", "tango"]),
                    ("any", ["--no-refine", "--samples", "4", "--candidate", "3"])):
    bpy.ops.wm.open_mainfile(filepath=shot)
    out = os.path.join(os.path.dirname(shot), name + ".blend")
    argv = ["--conditioning", "Mixamo", "--frames", "1-2", "--seed", "0", "--out", out,
            "--json"] + extra
    buf, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        code = batch.main(argv)
    lines = buf.getvalue().strip().splitlines()
    RESULT[name] = {"code": code, "summary": json.loads(lines[-1]) if code == 0 else None,
                    "err": [ln for ln in err.getvalue().splitlines() if "error" in ln]}
"""


@pytest.mark.blender
@pytest.mark.slow
def test_batch_interaction(installed_user_dir, tmp_path, weights_e):
    res = run_bpy(
        BATCH,
        Path(installed_user_dir["user_dir"]),
        tmp_path,
        enable=False,
        env={"SHOT": str(tmp_path / "shot.blend"), "GNOCHI_WEIGHTS": str(weights_e)},
    )
    hug, anyr = res["hug"]["summary"], res["any"]["summary"]
    assert res["hug"]["code"] == 0 and res["any"]["code"] == 0, res
    assert hug["interaction"] == "hug" and hug["labels"] == ["hug", "hug"]
    assert hug["refine"] is True and hug["refine_inter_cm3_max"] <= 1.0
    assert hug["frames"] == hug["keys"] == 2
    # any: the picked candidate's drawn label, kept for the range
    assert anyr["interaction"] == "any" and anyr["labels"][0] in ("hug", "back_to_back")
    assert anyr["labels"] == anyr["labels"][:1] * 2
    assert res["tango"]["code"] == 2
    assert res["tango"]["err"] == [
        "gnochi batch: error: --interaction: unknown interaction 'tango'; valid: any, hug, "
        "back_to_back"
    ], res["tango"]
    print({k: v["summary"] and v["summary"]["seconds"] for k, v in res.items()})


def test_cli_batch_refuses_an_unknown_interaction_before_blender(tmp_path, monkeypatch, weights_e):
    blend = tmp_path / "shot.blend"
    blend.write_bytes(b"BLENDER-v500" + bytes(64))  # a .blend header: checked, never opened
    monkeypatch.setenv("GNOCHI_WEIGHTS", str(weights_e))
    assert default_variant() == "e"
    argv = ["blender", "batch", "--blend", str(blend), "--conditioning", "C", "--frames", "1"]
    argv += ["--out", str(tmp_path / "g.blend"), "--interaction", "tango"]
    rc, out, err = _gnochi(*argv)
    assert rc == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "valid: any, hug, back_to_back" in lines[0], err
    assert "--interaction" in lines[0] and "Traceback" not in err
    check_interaction(Namespace(interaction="back_to_back"))  # a known label passes


def test_unlabelled_weights_refuse_a_label(tmp_path, monkeypatch, d_weights):
    assert default_variant(tmp_path) == "d"  # no cvae_e.npz there
    monkeypatch.setenv("GNOCHI_WEIGHTS", str(d_weights))
    assert default_variant() == "d"
    check_interaction(Namespace(interaction="any"))
    with pytest.raises(ValueError, match=r"--interaction: unknown interaction 'hug'; valid: any"):
        check_interaction(Namespace(interaction="hug"))
