"""The procedural interaction synthesizer: archetype table, regions, hints, and its samples.

The module fixture synthesizes 2 pairs of every archetype (one shared batched optimization)
and every test below checks them against the acceptance criteria with independent code: the
declared regions within 2 cm, Inter <= 1 cm^3 and min distance <= 1 cm by the exact volume
module, joint limits, both feet on the floor for standing people, non-zero diversity.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("scipy")

from scipy.spatial import cKDTree  # noqa: E402

from gnochi_core.body.joint_limits import limit_violation, load_joint_limits  # noqa: E402
from gnochi_core.body.model import Body  # noqa: E402
from gnochi_core.body.regions import body_regions, load_region_table, mirror_region_name  # noqa: E402
from gnochi_core.body.skeleton import JOINT_INDEX, mirror_index  # noqa: E402
from gnochi_core.collision.metrics.distance import min_surface_distance  # noqa: E402
from gnochi_core.collision.metrics.volume import intersection_volume  # noqa: E402
from gnochi_core.synth import synthesizer as synth  # noqa: E402
from gnochi_core.synth.hints import hint_pose, mirror_hint, perturb_hint  # noqa: E402
from gnochi_core.synth.spec import load_archetypes, parse_archetype  # noqa: E402

REQUIRED = (
    "hug",
    "side_hug",
    "handshake",
    "high_five",
    "hand_on_shoulder",
    "hands_on_shoulders",
    "holding_hands",
    "dance_hold",
    "back_to_back",
    "push_chest",
    "shoulder_rub",
    "pull_up",
    "arm_around_waist",
    "head_on_shoulder",
    "guiding_hand",
    "cup_face",
    "hug_from_behind",
    "shoulder_tap",
    "arm_in_arm",
    "seated_arm_around",
    "slow_dance",
    "hand_on_arm",
)
N_PER = 2


@pytest.fixture(scope="module")
def body(open_body_data):
    return Body(open_body_data)


@pytest.fixture(scope="module")
def results(open_body_data):
    return synth.run_synth_many(synth.archetype_names(), N_PER, seed=0, body=open_body_data)


# ----------------------------------------------------------------------------- the table
def test_at_least_twenty_archetypes_declared_as_data():
    table = load_archetypes()
    assert len(table) >= 20
    assert set(REQUIRED) <= set(table)
    regions = load_region_table()
    for a in table.values():
        assert a.contacts and a.doc
        for c in a.contacts:
            assert c.a in regions and c.b in regions
        lo, hi = a.placement.forward
        assert lo <= hi
        assert a.a.support in ("feet", "seated") and a.b.support in ("feet", "seated")


def test_bad_archetypes_name_the_problem():
    regions = set(load_region_table())
    good = {
        "placement": {"forward": [0.5, 0.6], "lateral": [0, 0], "yaw_deg": [180, 180]},
        "contacts": [{"a": "right_palm", "b": "left_shoulder_top"}],
        "a": {},
        "b": {},
    }
    parse_archetype("ok", good, regions)
    with pytest.raises(ValueError, match="not a region"):
        parse_archetype("x", {**good, "contacts": [{"a": "elbow_tip", "b": "chest"}]}, regions)
    with pytest.raises(ValueError, match="forward"):
        parse_archetype(
            "x", {**good, "placement": {**good["placement"], "forward": [1, 0]}}, regions
        )
    with pytest.raises(ValueError, match="unknown keys"):
        parse_archetype(
            "x", {**good, "a": {"left_leg": {"thigh": [0, -1, 0]}, "wings": 2}}, regions
        )
    with pytest.raises(ValueError, match="support"):
        parse_archetype("x", {**good, "b": {"support": "flying"}}, regions)
    with pytest.raises(ValueError, match="unknown archetype"):
        synth.get_archetype("tango_dip")
    with pytest.raises(ValueError, match="unknown keys"):
        parse_archetype("x", {**good, "random": {"wobble_deg": 3}}, regions)
    with pytest.raises(ValueError, match="stance_deg"):
        parse_archetype("x", {**good, "random": {"stance_deg": -2}}, regions)


# ----------------------------------------------------------------------------- randomization
_ARM = {"upper": [0.15, -1.0, 0.05], "fore": [0.12, -1.0, 0.25]}
_HINT = {"left_arm": dict(_ARM), "right_arm": dict(_ARM), "joints": {"neck": [0.1, 0.0, 0.0]}}


def test_random_keys_default_to_the_old_behaviour():
    regions = set(load_region_table())
    good = {
        "placement": {"forward": [0.5, 0.6], "lateral": [0, 0], "yaw_deg": [180, 180]},
        "contacts": [{"a": "right_palm", "b": "left_shoulder_top"}],
        "a": {},
        "b": {},
    }
    rnd = parse_archetype("x", {**good, "random": {"arm_deg": 7, "spine_deg": 2}}, regions).random
    assert (rnd.head, rnd.free_arm, rnd.stance_deg, rnd.facing_deg) == (2.0, 7.0, 0.0, 0.0)
    # the defaults draw exactly what the spine-and-arm jitter alone drew
    kw = dict(arm_deg=7, leg_deg=3, spine_deg=2)
    plain = perturb_hint(_HINT, np.random.default_rng(4), **kw)
    same = perturb_hint(
        _HINT, np.random.default_rng(4), **kw, head_deg=2, free_arms=("left",), free_arm_deg=7
    )
    assert plain == same


def test_head_and_free_arm_jitter_are_separate(body):
    rng = np.random.default_rng(0)
    out = perturb_hint(
        _HINT, rng, arm_deg=10, spine_deg=5, head_deg=0, free_arms=("left",), free_arm_deg=0
    )
    assert out["joints"]["neck"] == [0.1, 0.0, 0.0] and "head" not in out["joints"]
    assert out["left_arm"] == _ARM  # free arm with free_arm_deg = 0: untouched
    assert out["right_arm"] != _ARM  # the other arm keeps arm_deg
    assert out["spine"] != [0.0, 0.0, 0.0]
    wide = perturb_hint(
        _HINT, np.random.default_rng(1), head_deg=30, free_arms=("left",), free_arm_deg=40
    )
    assert np.abs(np.asarray(wide["joints"]["head"])).max() > 0.05
    assert wide["right_arm"] == _ARM and wide["left_arm"] != _ARM


def test_stance_jitter_moves_the_feet_symmetrically(body):
    rest = body.rest_joints()
    widths = []
    for seed in range(6):
        h = perturb_hint({}, np.random.default_rng(seed), stance_deg=6, rest_joints=rest)
        j = body.forward(hint_pose(h, rest)).joints
        la, ra = j[JOINT_INDEX["left_ankle"]], j[JOINT_INDEX["right_ankle"]]
        assert abs(la[0] + ra[0]) < 1e-6 and abs(la[1] - ra[1]) < 1e-6  # mirror images
        widths.append(la[0] - ra[0])
    rest_width = rest[JOINT_INDEX["left_ankle"], 0] - rest[JOINT_INDEX["right_ankle"], 0]
    d = np.asarray(widths) - rest_width
    assert (
        d.min() < -0.02
        and d.max() > 0.02
        and np.abs(d).max() < 2 * 0.8 * np.sin(np.radians(6)) + 1e-3
    )
    with pytest.raises(ValueError, match="rest_joints"):
        perturb_hint({}, np.random.default_rng(0), stance_deg=3)


def test_facing_jitter_turns_both_people(open_body_data):
    from gnochi_core.body.rotations import axis_angle_to_matrix
    from gnochi_core.synth.body_prep import prepare_body

    regions = set(load_region_table())
    raw = {
        "placement": {"forward": [0.5, 0.5], "lateral": [0, 0], "yaw_deg": [180, 180]},
        "contacts": [{"a": "right_palm", "b": "left_shoulder_top"}],
        "random": {"arm_deg": 0, "leg_deg": 0, "spine_deg": 0, "facing_deg": 20},
        "a": {},
        "b": {},
    }
    arch = parse_archetype("facing", raw, regions)
    prep = prepare_body(open_body_data)
    yaws = []
    for i in range(8):
        aa0, _, _ = synth._sample(prep, arch, synth._sample_rng(0, arch, i))
        f = axis_angle_to_matrix(aa0[:, 0]) @ np.array([0.0, 0.0, 1.0])
        yaws.append(np.degrees(np.arctan2(f[:, 0], f[:, 2])))
    ya = np.array([y[0] for y in yaws])
    yb = np.array([(y[1] % 360) - 180 for y in yaws])  # b's turn away from face to face
    for y in (ya, yb):
        assert np.abs(y).max() <= 20 + 1e-6 and np.abs(y).max() > 5


# ----------------------------------------------------------------------------- regions
def test_regions_are_nonempty_and_mirror_symmetric(open_body_data):
    regions = body_regions(open_body_data)
    v = open_body_data.v_template
    for name, idx in regions.items():
        assert len(idx) >= 8, name
        mirror = regions[mirror_region_name(name)]
        # the open body is symmetric: a region's reflection lies on its mirror region
        d, _ = cKDTree(v[mirror]).query(v[idx] * [-1, 1, 1])
        assert np.median(d) < 0.005, name
    # palms face down in the T-pose, shoulder tops up
    from gnochi_core.body.regions import rest_vertex_normals

    n = rest_vertex_normals(open_body_data)
    assert n[regions["right_palm"], 1].mean() < -0.7
    assert n[regions["left_shoulder_top"], 1].mean() > 0.7


# ----------------------------------------------------------------------------- hints
def _direction(joints, a, b):
    d = joints[JOINT_INDEX[b]] - joints[JOINT_INDEX[a]]
    return d / np.linalg.norm(d)


def test_hints_put_segments_where_asked(body):
    rest = body.rest_joints()
    hint = {
        "spine": [0.1, 0.0, 0.0],
        "left_arm": {"upper": [0.5, -0.2, 0.8], "fore": [-0.8, 0.0, 0.6], "palm": [0, 0, -1]},
        "right_arm": {
            "upper": [-0.2, -0.9, 0.2],
            "fore": [0.0, -0.3, 1.0],
            "hand": [0.0, 0.7, 0.7],
            "palm": [0.0, 0.0, 1.0],
        },
        "left_leg": {"thigh": [0.0, -0.3, 1.0], "shin": [0.0, -1.0, 0.1]},
    }
    aa = hint_pose(hint, rest)
    out = body.forward(aa)
    j = out.joints
    for (a, b), want in [
        (("left_shoulder", "left_elbow"), hint["left_arm"]["upper"]),
        (("left_elbow", "left_wrist"), hint["left_arm"]["fore"]),
        (("right_shoulder", "right_elbow"), hint["right_arm"]["upper"]),
        (("right_elbow", "right_wrist"), hint["right_arm"]["fore"]),
        (("right_wrist", "right_hand"), hint["right_arm"]["hand"]),
        (("left_hip", "left_knee"), hint["left_leg"]["thigh"]),
        (("left_knee", "left_ankle"), hint["left_leg"]["shin"]),
    ]:
        w = np.asarray(want, float) / np.linalg.norm(want)
        assert np.degrees(np.arccos(np.clip(_direction(j, a, b) @ w, -1, 1))) < 1.0, (a, b)
    # the right palm faces forward-down: perpendicular to the hand, toward +Z
    palm = out.transforms[JOINT_INDEX["right_hand"], :3, :3] @ np.array([0.0, -1.0, 0.0])
    assert palm[2] > 0.65
    # a flat foot stays level; elbows and knees come out as hinges inside the limits
    np.testing.assert_allclose(
        out.transforms[JOINT_INDEX["left_ankle"], :3, :3], np.eye(3), atol=1e-9
    )
    assert limit_violation(aa).max() < 1e-9
    # the mirrored hint is the mirrored pose
    am = hint_pose(mirror_hint(hint), rest)
    np.testing.assert_allclose(am[mirror_index()] * [1, -1, -1], aa, atol=1e-9)


# ----------------------------------------------------------------------------- samples
@pytest.mark.slow
def test_every_archetype_gives_its_pairs(results):
    assert set(REQUIRED) <= set(results)
    for name, r in results.items():
        assert len(r.pairs) == N_PER, (name, r.summary())
        assert r.attempts >= N_PER
        for p in r.pairs:
            assert p.meta["source"] == "synth" and p.meta["archetype"] == name
            assert p.meta["group"] == f"synth:{name}:0"


@pytest.mark.slow
def test_declared_contacts_hold(results, body, open_body_data):
    regions = body_regions(open_body_data)
    for name, r in results.items():
        arch = synth.get_archetype(name)
        for p in r.pairs:
            assert len(p.meta["contacts"]) == len(arch.contacts)
            va = body.forward(p.a.axis_angle, p.a.transl).vertices
            vb = body.forward(p.b.axis_angle, p.b.transl).vertices
            for ra, rb in p.meta["contacts"]:
                d = cKDTree(vb[regions[rb]]).query(va[regions[ra]])[0].min()
                assert d <= 0.02, (name, ra, rb, d)


@pytest.mark.slow
def test_no_interpenetration_and_in_contact(results, body):
    f = body.faces
    for name, r in results.items():
        for p in r.pairs:
            va = body.forward(p.a.axis_angle, p.a.transl).vertices
            vb = body.forward(p.b.axis_angle, p.b.transl).vertices
            inter = intersection_volume(va, f, vb, f) * 1e6
            assert inter <= 1.0, (name, inter)
            assert min_surface_distance(va, f, vb, f) <= 0.01, name


@pytest.mark.slow
def test_joint_limits_and_feet_on_the_floor(results, body, open_body_data):
    limits = load_joint_limits()
    regions = body_regions(open_body_data)
    for name, r in results.items():
        for p in r.pairs:
            for key, pose in (("a", p.a), ("b", p.b)):
                assert limit_violation(pose.axis_angle, limits).max() <= 1e-4, (name, key)
                v = body.forward(pose.axis_angle, pose.transl).vertices
                assert v[:, 1].min() >= -0.01, (name, key)  # nothing sinks into the floor
                if p.meta["support"][key] == "feet":
                    for sole in ("left_sole", "right_sole"):
                        assert abs(v[regions[sole], 1].min()) <= 0.01, (name, key, sole)
                else:
                    assert abs(v[regions["buttocks"], 1].min()) <= 0.03, (name, key)


@pytest.mark.slow
def test_diversity_is_reported_and_not_zero(results, body):
    for name, r in results.items():
        assert r.summary()["diversity_m"] > 0.005, name
        assert abs(synth.pair_diversity(body, r.pairs) - r.diversity_m) < 1e-9


def test_pairs_do_not_depend_on_batching(open_body_data):
    from gnochi_core.synth.optimize import OptConfig

    cfg = OptConfig(steps=30)
    loose = synth.AcceptConfig(
        max_inter_cm3=1e9,
        max_min_distance_m=1e9,
        region_distance_m=1e9,
        floor_tol_m=1e9,
        limit_tol_rad=1e9,
    )
    kw = dict(seed=3, body=open_body_data, config=cfg, accept=loose, max_attempts=2)
    alone = synth.run_synth("handshake", 2, **kw, batch=1).pairs
    mixed = synth.run_synth_many(["high_five", "handshake"], 2, **kw, batch=4)["handshake"].pairs
    for p, q in zip(alone, mixed, strict=True):
        np.testing.assert_allclose(p.a.axis_angle, q.a.axis_angle, atol=1e-4)
        np.testing.assert_allclose(p.b.transl, q.b.transl, atol=1e-4)


def test_resolver_slot_is_called_on_interpenetrating_pairs(open_body_data):
    from gnochi_core.synth.optimize import OptConfig

    calls = []

    def resolve(body, pair):
        calls.append(pair.meta["attempt"])
        return pair  # a resolver that gives up: the pair stays rejected

    # no penetration terms: the hug's contacts and floor are met, its bodies intersect
    cfg = OptConfig(steps=40, penetration=0.0, capsule=0.0)
    r = synth.run_synth(
        "hug", 1, 0, body=open_body_data, config=cfg, resolve=resolve, max_attempts=2
    )
    assert calls, "resolve was never called"
    assert r.rejected and sum(r.rejected.values()) + len(r.pairs) == r.attempts


# ----------------------------------------------------------------------------- CLI
def test_cli_synth_and_show(tmp_path, capsys):
    from gnochi_core.cli.main import main

    out = tmp_path / "pairs"
    assert (
        main(
            [
                "pairs",
                "synth",
                "--archetype",
                "handshake",
                "--n",
                "1",
                "--seed",
                "0",
                "--out",
                str(out),
                "--json",
            ]
        )
        == 0
    )
    res = json.loads(capsys.readouterr().out)
    assert res["pairs"] == 1 and res["archetypes"]["handshake"]["pairs"] == 1
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["format"] == "gnochi-pairs/1" and manifest["source"] == "synth"
    pair = json.loads((out / manifest["files"][0]).read_text())
    assert pair["format"] == "gnochi-pair/1"
    assert {"source", "archetype", "group"} <= set(pair["meta"])
    png = tmp_path / "sheet.png"
    assert main(["pairs", "show", str(out), "--png", str(png), "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shown["pairs"] == 1
    assert main(["pairs", "synth", "--archetype", "tango", "--n", "1", "--out", str(out)]) == 2
