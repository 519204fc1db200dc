"""The touch refine (`copilot.contact_refine`): each guarantee on shipped example poses, an
unreachable target, label and explicit targets, bad names, and its fast paths."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from gnochi_core.body.balance import balance, convex_hull_2d, outside_distance, solid_centroid
from gnochi_core.body.joint_limits import limit_violation
from gnochi_core.copilot.copilot import Copilot
from gnochi_core.io.examples import resolve_pose
from gnochi_core.pose import Pose
from gnochi_core.synth.contacts import (
    ContactTarget,
    label_targets,
    parse_touch,
    region_faces,
    surface_distance,
    surface_distance_reference,
    touch_alternatives,
)

SHOULDER = ("left_shoulder_top", "right_palm")


@pytest.fixture(scope="module")
def cp():
    return Copilot.default()


def _decoded(cp, name, seed, index, n=4):
    """Reaction `index` of `n` decoded for the example `name` (CapFix on, no refine)."""
    pose = resolve_pose(name)
    aa, t = cp.decode_poses(pose, cp.sample_latents(n, seed))
    return pose, Pose(aa[index], t[index])


def _target_distance(cp, pose_c, pose_r, c_region, r_region) -> float:
    """The target's distance measured from scratch: every R-region vertex against every
    triangle of C's region surface."""
    reg = cp.regions
    vc = cp.body.forward(pose_c.axis_angle, pose_c.transl).vertices
    vr = cp.body.forward(pose_r.axis_angle, pose_r.transl).vertices
    tri = vc[cp.body.faces[region_faces(cp.body.faces, reg[c_region])]]
    return surface_distance_reference(vr[reg[r_region]], tri)


@pytest.fixture(scope="module")
def reached(cp):
    """hug_open, seed 0, reaction 0: R's right palm starts 6 cm from C's left shoulder top."""
    pose_c, pose_r = _decoded(cp, "hug_open", 0, 0)
    plain, info_plain = cp.refine(pose_c, pose_r)
    touched, info = cp.refine(pose_c, pose_r, touch=[SHOULDER])
    return pose_c, pose_r, plain, info_plain, touched, info


# ------------------------------------------------------------------ the guarantees
def test_reachable_target_ends_within_1cm(cp, reached):
    pose_c, _, plain, _, touched, info = reached
    (tg,) = info["targets"]
    assert (tg["c_region"], tg["r_region"]) == SHOULDER
    assert tg["met"] and tg["reason"] == "" and info["touch_stage"] == "met"
    assert tg["distance_before_m"] > 0.03
    d = _target_distance(cp, pose_c, touched, *SHOULDER)
    assert d <= 0.01
    assert d == pytest.approx(tg["distance_after_m"], abs=1e-9)
    assert _target_distance(cp, pose_c, plain, *SHOULDER) == pytest.approx(
        tg["distance_before_m"], abs=1e-9
    )


def test_touch_keeps_exact_inter(cp, reached):
    from gnochi_core.collision.metrics.check import check_pair

    pose_c, _, _, _, touched, info = reached
    exact = check_pair(cp.body, pose_c, touched)
    assert exact["inter_cm3"] <= 1.0
    assert exact["inter_cm3"] == pytest.approx(info["refine_inter_cm3"], abs=1e-9)
    assert exact["contact"]


def test_touch_keeps_joint_limits(cp, reached):
    _, _, plain, _, touched, _ = reached
    before = limit_violation(plain.axis_angle, cp.limits)
    after = limit_violation(touched.axis_angle, cp.limits)
    # no joint further outside its box than the plain refine left it; one inside stays inside
    assert np.all(after <= before + 1e-4)
    assert np.all(after[before <= 1e-6] <= 1e-4)


def test_touch_keeps_feet_and_balance(cp, reached):
    _, _, plain, _, touched, info = reached
    reg, faces = cp.regions, cp.skin_faces
    b0 = balance(cp.body.forward(plain.axis_angle, plain.transl).vertices, faces, reg)
    b1 = balance(cp.body.forward(touched.axis_angle, touched.transl).vertices, faces, reg)
    assert np.abs(b1.sole_heights - b0.sole_heights).max() <= 0.01
    assert b1.com_outside_m <= max(0.03, b0.com_outside_m + 0.03)
    # the legs and the pelvis do not turn; the root moves horizontally only
    np.testing.assert_array_equal(
        touched.axis_angle[[0, 1, 2, 4, 5, 7, 8, 10, 11]],
        plain.axis_angle[[0, 1, 2, 4, 5, 7, 8, 10, 11]],
    )
    assert touched.transl[1] == pytest.approx(plain.transl[1], abs=1e-12)
    assert info["touch_root_move_m"] == pytest.approx(
        float(np.hypot(*(touched.transl - plain.transl)[[0, 2]])), abs=1e-9
    )


def test_touch_moves_the_arm_and_reports_it(cp, reached):
    from gnochi_core.body.skeleton import JOINT_INDEX
    from gnochi_core.collision.resolver.solver import joint_rotation_change

    _, pose_r, plain, info_plain, touched, info = reached
    assert info["touch_joint_change_rad"] == pytest.approx(
        joint_rotation_change(plain.axis_angle, touched.axis_angle), abs=1e-9
    )
    assert 0 < info["touch_joint_change_rad"] < 0.2  # a few joints turn, not the whole body
    assert info["touch_max_joint_change_rad"] < 1.5
    # the largest turn is on the right arm's chain
    rel = np.linalg.norm(touched.axis_angle - plain.axis_angle, axis=1)
    arm = [JOINT_INDEX[n] for n in ("right_collar", "right_shoulder", "right_elbow", "right_wrist")]
    assert int(np.argmax(rel)) in arm + [JOINT_INDEX["right_hand"]]
    # the plain refine's keys are there, and the plain refine ran first
    for k in ("refine_stage", "refine_steps", "refine_inter_cm3", "refine_joint_change_rad"):
        assert k in info
    assert info["refine_stage"] == info_plain["refine_stage"]


def test_prior_energy_rises_little(cp, reached):
    _, _, plain, _, touched, _ = reached
    e0, e1 = cp.prior_energy(np.stack([plain.axis_angle, touched.axis_angle]))
    assert e1 <= 1.4 * e0


# ------------------------------------------------------------------ unreachable targets
def test_far_target_is_out_of_reach_and_nothing_moves(cp):
    """C 3 m away, and the refine told not to slide R into contact: the target is out of
    reach and the touch stage moves nothing."""
    cp = Copilot(cp.body, cp.models, part_sdf=cp.part_sdf, make_contact=False)
    pose_c, pose_r = _decoded(cp, "hug_open", 0, 0)
    far = Pose(pose_c.axis_angle, pose_c.transl + np.array([3.0, 0.0, 0.0]))
    plain, _ = cp.refine(far, pose_r)
    out, info = cp.refine(far, pose_r, touch=[SHOULDER])
    (tg,) = info["targets"]
    assert not tg["met"] and tg["reason"].startswith("out of reach")
    assert info["touch_stage"] == "unmet"
    np.testing.assert_array_equal(out.axis_angle, plain.axis_angle)
    np.testing.assert_array_equal(out.transl, plain.transl)
    assert info["touch_joint_change_rad"] == 0.0 and info["touch_root_move_m"] == 0.0
    assert info["refine_inter_cm3"] <= 1.0


def _behind_case(cp):
    """C standing; R the same pose 35 cm in front of it, facing the same way: C's shoulder
    lies behind R (the plain refine slides R back until its back touches C's front)."""
    pose_c = resolve_pose("standing")
    pose_r = Pose(pose_c.axis_angle.copy(), pose_c.transl + np.array([0.0, 0.0, 0.35]))
    return Pose(pose_c.axis_angle, pose_c.transl), pose_r


def test_target_behind_r_is_not_reached_for(cp):
    """R stands in front of C facing away from it: C's shoulder lies behind R, and a reach
    backwards over R's head is refused (R not allowed to turn)."""
    from gnochi_core.collision.metrics.check import check_pair

    cp = Copilot(cp.body, cp.models, part_sdf=cp.part_sdf, touch_turn=False)
    pose_c, pose_r = _behind_case(cp)
    plain, _ = cp.refine(pose_c, pose_r)
    out, info = cp.refine(pose_c, pose_r, touch=[SHOULDER])
    (tg,) = info["targets"]
    assert not tg["met"] and tg["reason"].startswith("behind R")
    np.testing.assert_array_equal(out.axis_angle, plain.axis_angle)
    assert info["touch_max_joint_change_rad"] == 0.0
    assert check_pair(cp.body, pose_c, out)["inter_cm3"] <= 1.0


def test_generate_with_touch_is_valid_and_deterministic(cp):
    from gnochi_core.collision.metrics.check import check_pair

    pose = resolve_pose("hug_open")
    a = cp.generate(pose, n=2, seed=0, refine=True, touch="left_shoulder_top:right_palm")
    b = cp.generate(pose, n=2, seed=0, refine=True, touch=[SHOULDER])
    for ra, rb in zip(a, b):
        np.testing.assert_array_equal(ra.pose.axis_angle, rb.pose.axis_angle)
        assert ra.info["targets"] == rb.info["targets"]
        assert check_pair(cp.body, pose, ra.pose)["inter_cm3"] <= 1.0
        assert ra.info["touch_variant"] == "touch"
    with pytest.raises(ValueError, match="refine=True"):
        cp.generate(pose, n=1, seed=0, touch=[SHOULDER])


TOUCH_NUMPY_ONLY = """
import json, sys
import numpy as np
from gnochi_core.copilot.copilot import Copilot
from gnochi_core.io.examples import resolve_pose
from gnochi_core.pose import Pose
cp = Copilot.default()
c = resolve_pose("hug_open")
aa, t = cp.decode_poses(c, cp.sample_latents(4, 0))
r, info = cp.refine(c, Pose(aa[0], t[0]), touch="left_shoulder_top:right_palm")
bad = [m for m in ("torch", "scipy", "igl", "trimesh") if m in sys.modules]
assert not bad, bad
print(json.dumps({"aa": r.axis_angle.tolist(), "t": r.transl.tolist(), **info}))
"""


def test_touch_runs_numpy_only_and_matches(cp, reached):
    """The touch refine needs numpy alone (it runs inside stock Blender), and gives there the
    pose it gives here."""
    import json

    from numpy_only import run_numpy_only

    run = run_numpy_only(TOUCH_NUMPY_ONLY, timeout=300)
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout.strip().splitlines()[-1])
    _, _, _, _, touched, info = reached
    assert out["targets"] == info["targets"]
    np.testing.assert_allclose(np.array(out["aa"]), touched.axis_angle, atol=1e-9)


# ------------------------------------------------------------------ targets
def test_label_targets_come_from_archetypes_toml():
    from gnochi_core.synth.spec import default_archetypes_path

    raw = tomllib.loads(default_archetypes_path().read_text())
    contacts = [(c["a"], c["b"]) for c in raw["hand_on_shoulder"]["contacts"]]
    assert contacts == [("right_palm", "left_shoulder_top")]
    # C plays person a: C's region is a's; C plays b: the roles swap
    assert label_targets("hand_on_shoulder", "a") == [
        ContactTarget("right_palm", "left_shoulder_top")
    ]
    assert label_targets("hand_on_shoulder", "b") == [
        ContactTarget("left_shoulder_top", "right_palm")
    ]
    assert label_targets("hand_on_shoulder", "b", mirrored=True) == [
        ContactTarget("right_shoulder_top", "left_palm")
    ]
    hug = [(c["a"], c["b"]) for c in raw["hug"]["contacts"]]
    assert [(t.c_region, t.r_region) for t in label_targets("hug", "a")] == hug
    alts = touch_alternatives("hand_on_shoulder")
    assert [n for n, _ in alts] == [
        "hand_on_shoulder:a",
        "hand_on_shoulder:a mirrored",
        "hand_on_shoulder:b",
        "hand_on_shoulder:b mirrored",
    ]
    assert [n for n, _ in touch_alternatives("hug", c_role="b")] == ["hug:b"]  # symmetric
    assert Copilot.contact_targets("hand_on_shoulder", "a")[0][1] == label_targets(
        "hand_on_shoulder", "a"
    )


def test_label_contacts_follow_the_synthesizer_convention():
    """The synthesizer's meta lists [region of pair.a, region of pair.b], swapped with the
    roles: pair.a is C in the cVAE's first role, so c_role="a" reads a contact as (C: a)."""
    from gnochi_core.synth.synthesizer import _finish

    class _Prep:
        body_name = "open"

    class _Arch:
        name = "hand_on_shoulder"
        contacts = tuple(
            type("C", (), {"a": a, "b": b}) for a, b in [("right_palm", "left_shoulder_top")]
        )
        a = b = type("P", (), {"support": "feet"})

    aa, tr = np.zeros((2, 24, 3)), np.zeros((2, 3))
    plain = _finish(_Prep(), _Arch(), aa, tr, False, False, 0, 0).meta["contacts"]
    swapped = _finish(_Prep(), _Arch(), aa, tr, False, True, 0, 0).meta["contacts"]
    assert [tuple(c) for c in plain] == [
        (t.c_region, t.r_region) for t in label_targets("hand_on_shoulder", "a")
    ]
    assert [tuple(c) for c in swapped] == [
        (t.c_region, t.r_region) for t in label_targets("hand_on_shoulder", "b")
    ]


def test_explicit_targets_parse():
    t = ContactTarget("left_shoulder_top", "right_palm")
    assert parse_touch("left_shoulder_top:right_palm") == [t]
    assert parse_touch(" left_shoulder_top : right_palm ") == [t]
    assert parse_touch(("left_shoulder_top", "right_palm")) == [t]
    assert parse_touch([t, ("chest", "chest")]) == [t, ContactTarget("chest", "chest")]
    assert parse_touch("left_shoulder_top:right_palm,chest:chest")[1].spec == "chest:chest"


@pytest.mark.parametrize(
    "bad, where",
    [
        ("left_shoulder:right_palm", "C (the posed character)"),
        ("left_shoulder_top:right_hand", "R (the reaction)"),
        (("chest", "nose"), "R (the reaction)"),
    ],
)
def test_bad_region_name_lists_valid_regions(bad, where):
    with pytest.raises(ValueError) as e:
        parse_touch(bad)
    msg = str(e.value)
    assert where in msg and "valid regions:" in msg
    for name in ("left_shoulder_top", "right_palm", "upper_back", "left_sole"):
        assert name in msg


def test_bad_spec_and_label_are_clear():
    with pytest.raises(ValueError, match="C_REGION:R_REGION"):
        parse_touch("left_shoulder_top")
    with pytest.raises(ValueError, match="labels: hug"):
        touch_alternatives("huggg")
    with pytest.raises(ValueError, match="valid labels"):
        label_targets("huggg")
    with pytest.raises(ValueError, match="c_role"):
        touch_alternatives("hug", c_role="c")
    with pytest.raises(ValueError, match="empty"):
        parse_touch(" , ")


# ------------------------------------------------------------------ fast paths
def test_surface_distance_agrees_with_reference(cp):
    rng = np.random.default_rng(0)
    for _ in range(100):
        t = rng.normal(size=(int(rng.integers(1, 40)), 3, 3)) * 0.05 + rng.normal(size=3) * 0.1
        p = rng.normal(size=(int(rng.integers(1, 60)), 3)) * 0.1
        assert surface_distance(p, t) == pytest.approx(surface_distance_reference(p, t), abs=1e-12)
    # real regions, touching and apart
    pose_c, pose_r = _decoded(cp, "hug_open", 0, 0)
    reg, faces = cp.regions, cp.body.faces
    vc = cp.body.forward(pose_c.axis_angle, pose_c.transl).vertices
    vr = cp.body.forward(pose_r.axis_angle, pose_r.transl).vertices
    for c_reg, r_reg in [SHOULDER, ("chest", "chest"), ("left_upper_back", "right_palm")]:
        tri = vc[faces[region_faces(faces, reg[c_reg])]]
        pts = vr[reg[r_reg]]
        assert surface_distance(pts, tri) == pytest.approx(
            surface_distance_reference(pts, tri), abs=1e-12
        )


def test_balance_helpers():
    hull = convex_hull_2d(np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]]))
    assert len(hull) == 4
    assert outside_distance(np.array([0.5, 0.5]), hull) == 0.0
    assert outside_distance(np.array([2.0, 0.5]), hull) == pytest.approx(1.0)
    # a unit cube's solid centroid, whatever the vertex density on its faces
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    f = np.array(
        [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    )  # fmt: skip
    np.testing.assert_allclose(solid_centroid(v + 2.0, f), [2.5, 2.5, 2.5], atol=1e-12)


def test_generate_touch_flag_refines_towards_the_target(tmp_path):
    import json

    from cli_case import run_gnochi

    bad = run_gnochi(
        [
            "generate",
            "--pose",
            "hand_on_shoulder",
            "--touch",
            "nope:right_palm",
            "--out",
            tmp_path / "bad",
        ]
    )
    bad.assert_user_error(names=["nope", "left_shoulder_top"])
    assert not (tmp_path / "bad").exists()
    out = tmp_path / "ok"
    r = run_gnochi(
        [
            "generate",
            "--pose",
            "hand_on_shoulder",
            "--touch",
            "left_shoulder_top:right_palm",
            "--samples",
            "1",
            "--out",
            out,
            "--json",
        ]
    )
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout)
    assert res["refine"] is True  # --touch implies the refine
    (s,) = res["samples"]
    (t,) = s["targets"]
    assert (t["c_region"], t["r_region"]) == ("left_shoulder_top", "right_palm")
    assert isinstance(t["met"], bool) and (t["met"] or t["reason"])
    assert s["inter_cm3"] <= 1.0


def test_target_behind_r_turns_r_to_face_it(cp):
    """R in front of C facing away (`_behind_case`): C's shoulder lies behind R. With turning
    (the default) R turns about its pelvis to face C and its palm lands on the shoulder, every
    guarantee kept; without, the target is refused as behind R and nothing moves."""
    pose_c, pose_r = _behind_case(cp)
    out, info = cp.refine(pose_c, pose_r, touch=[SHOULDER])
    (tg,) = info["targets"]
    assert tg["met"] and info["touch_stage"] == "met"
    assert abs(info["touch_turn_deg"]) > 45
    assert tg["distance_before_m"] > 0.1  # measured from R as it stood, before the turn
    assert _target_distance(cp, pose_c, out, *SHOULDER) <= 0.01 + 1e-6
    assert info["refine_inter_cm3"] <= 1.0
    still = Copilot(cp.body, cp.models, part_sdf=cp.part_sdf, touch_turn=False)
    _, info2 = still.refine(pose_c, pose_r, touch=[SHOULDER])
    assert info2["targets"][0]["reason"].startswith("behind R")
    assert "touch_turn_deg" not in info2
