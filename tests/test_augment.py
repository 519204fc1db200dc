"""Per-joint augmentation noise (paper 3.1), its composition, projection and the item pipeline."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from gnochi_core.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from gnochi_core.body.skeleton import JOINT_INDEX, NUM_JOINTS
from gnochi_core.dataset.augment import (
    NOISE_TABLE_PATH,
    FilterConfig,
    NoiseTable,
    Stages,
    apply_noise,
    augment_item,
    item_rng,
    load_noise_table,
    noise_axis_angle,
    project_limits,
    sample_noise,
)
from gnochi_core.pose import Pose

KNEES = [JOINT_INDEX["left_knee"], JOINT_INDEX["right_knee"]]
ELBOWS = [JOINT_INDEX["left_elbow"], JOINT_INDEX["right_elbow"]]


@pytest.fixture(scope="module")
def table() -> NoiseTable:
    return load_noise_table()


def test_shipped_table_shape_and_semantics(table):
    raw = json.loads(NOISE_TABLE_PATH.read_text())
    assert raw["format"] == "gnochi-augment-noise/1"
    assert table.weights.shape == (24, 3) and table.max_angle.shape == (24,)
    for j in KNEES:  # knees: one hinge axis, X
        np.testing.assert_array_equal(table.weights[j] > 0, [True, False, False])
    for j in ELBOWS:  # elbows in the T-pose: hinge Y
        np.testing.assert_array_equal(table.weights[j] > 0, [False, True, False])
    for name in ("left_hip", "right_hip", "left_shoulder", "right_shoulder"):
        assert np.all(table.weights[JOINT_INDEX[name]] > 0), name  # all three axes
    assert table.max_angle[0] == 0  # the global orientation stays the base pair's
    with pytest.raises(ValueError, match="unknown joints"):
        NoiseTable.from_dict(
            {"format": "gnochi-augment-noise/1", "joints": {"knee": {"w": [1, 0, 0], "max_deg": 5}}}
        )


def test_knee_noise_is_hinge_only(table):
    rng = np.random.default_rng(0)
    axes, angles = sample_noise(rng, table, (5000,))
    for j in KNEES:
        assert np.all(axes[:, j, 1:] == 0)
        np.testing.assert_allclose(np.abs(axes[:, j, 0]), 1.0)
        assert np.any(angles[:, j] != 0)
    for j in ELBOWS:
        assert np.all(axes[:, j, [0, 2]] == 0)
    # composed with a bent knee, the change relative to the joint is still about X only
    pose = np.zeros((5000, 24, 3))
    pose[:, KNEES, 0] = rng.uniform(0.0, 2.0, size=(5000, 2))
    out = apply_noise(pose, axes * angles[..., None])
    rel = matrix_to_axis_angle(
        np.swapaxes(axis_angle_to_matrix(pose), -1, -2) @ axis_angle_to_matrix(out)
    )
    np.testing.assert_allclose(rel[:, KNEES, 1:], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(rel[:, KNEES, 0]), np.abs(angles[:, KNEES]), atol=1e-12)


def test_zero_weights_give_zero_noise(table):
    rng = np.random.default_rng(1)
    zero_w = NoiseTable(np.zeros((24, 3)), table.max_angle)
    zero_a = NoiseTable(table.weights, np.zeros(24))
    pose = rng.normal(scale=0.5, size=(10, 24, 3))
    for t in (zero_w, zero_a):
        n = noise_axis_angle(rng, t, (10,))
        assert np.all(n == 0)
        np.testing.assert_array_equal(apply_noise(pose, n), pose)  # bit for bit
    # the shipped table leaves the pelvis (all-zero weights) exactly alone
    n = noise_axis_angle(rng, table, (10,))
    assert np.all(n[:, 0] == 0)
    np.testing.assert_array_equal(apply_noise(pose, n)[:, 0], pose[:, 0])


def test_angle_distribution_matches_uniform(table):
    """alpha = alpha_M * U[-1, 1]: a KS test on each kind of joint, signed and via the rotation."""
    rng = np.random.default_rng(2)
    axes, angles = sample_noise(rng, table, (20000,))
    for name in ("left_knee", "left_hip", "neck", "right_elbow"):
        j = JOINT_INDEX[name]
        a_m = table.max_angle[j]
        assert stats.kstest(angles[:, j] / a_m, stats.uniform(loc=-1, scale=2).cdf).pvalue > 1e-3
        # the noise rotation's angle is |alpha| ~ U[0, alpha_M]
        mag = np.linalg.norm(axes[:, j] * angles[:, j, None], axis=-1)
        assert stats.kstest(mag / a_m, stats.uniform(loc=0, scale=1).cdf).pvalue > 1e-3
    # a wrong law is rejected by the same test (the test has power)
    j = JOINT_INDEX["left_hip"]
    skewed = np.sign(angles[:, j]) * np.sqrt(np.abs(angles[:, j] / table.max_angle[j]))
    assert stats.kstest(skewed, stats.uniform(loc=-1, scale=2).cdf).pvalue < 1e-6
    unit = np.linalg.norm(axes, axis=-1)
    np.testing.assert_allclose(unit[:, table.weights.sum(1) > 0], 1.0)


def test_axis_follows_weights():
    """v = (w_x r_x, w_y r_y, w_z r_z) / |.|: heavier weights dominate the axis."""
    w = np.zeros((24, 3))
    w[1] = (1.0, 0.1, 0.0)
    t = NoiseTable(w, np.full(24, 0.3))
    axes, _ = sample_noise(np.random.default_rng(3), t, (4000,))
    assert np.all(axes[:, 1, 2] == 0)
    assert np.mean(np.abs(axes[:, 1, 0])) > 0.9 > np.mean(np.abs(axes[:, 1, 1]))


def test_composition_order_is_joint_then_noise():
    rng = np.random.default_rng(4)
    pose = rng.normal(scale=0.7, size=(24, 3))
    noise = rng.normal(scale=0.3, size=(24, 3))
    got = apply_noise(pose, noise)
    want = matrix_to_axis_angle(axis_angle_to_matrix(pose) @ axis_angle_to_matrix(noise))
    np.testing.assert_allclose(got, want, atol=1e-12)
    other = matrix_to_axis_angle(axis_angle_to_matrix(noise) @ axis_angle_to_matrix(pose))
    assert not np.allclose(got, other, atol=1e-3)


def test_elbow_hinge_bends_forward_on_the_body(open_body_data):
    """With the arms along +-X in the T-pose, the elbow hinge is Y: it moves the wrist along Z."""
    from gnochi_core.body.model import Body

    body = Body(open_body_data)
    rest = body.forward(np.zeros((24, 3)))
    for side, sign in (("left", -1.0), ("right", 1.0)):
        aa = np.zeros((24, 3))
        aa[JOINT_INDEX[f"{side}_elbow"], 1] = sign * np.radians(60)
        out = body.forward(aa)
        w = JOINT_INDEX[f"{side}_wrist"]
        d = out.joints[w] - rest.joints[w]
        assert d[2] > 0.15 and abs(d[1]) < 0.02, (side, d)  # forward, not up or down
        aa = np.zeros((24, 3))
        aa[JOINT_INDEX[f"{side}_knee"], 0] = np.radians(60)  # knee hinge X: the shin goes back
        ank = JOINT_INDEX[f"{side}_ankle"]
        d = body.forward(aa).joints[ank] - rest.joints[ank]
        assert d[2] < -0.2 and abs(d[0]) < 0.02, (side, d)


def test_item_rng_is_per_item():
    a = item_rng(7, 3, 11, 2).uniform(size=5)
    np.testing.assert_array_equal(a, item_rng(7, 3, 11, 2).uniform(size=5))
    for other in ((7, 3, 11, 3), (7, 3, 12, 2), (7, 4, 11, 2), (8, 3, 11, 2)):
        assert not np.array_equal(a, item_rng(*other).uniform(size=5))


def test_limits_projection_clamps_backward_knees():
    aa = np.zeros((24, 3))
    aa[JOINT_INDEX["left_knee"], 0] = -0.6  # bent backwards
    aa[0] = (0.1, 0.2, 0.3)
    out = project_limits(aa)
    assert out[JOINT_INDEX["left_knee"], 0] > -0.06
    np.testing.assert_array_equal(out[0], aa[0])


# ------------------------------------------------------------------ the item pipeline
def _fake_check(body, a, b):
    """Inter = 10 cm3 per metre of A-B root gap below 0.5 m (a stand-in geometry)."""
    gap = float(np.linalg.norm(a.transl - b.transl))
    return {"inter_cm3": max(0.0, (0.5 - gap) * 10.0), "min_distance_m": gap - 0.5}


def _fake_resolve(body, a, b):
    d = (b.transl - a.transl) / max(np.linalg.norm(b.transl - a.transl), 1e-9)
    return a, Pose(b.axis_angle, a.transl + 0.502 * d), {"steps": 1}


def _failing_resolve(body, a, b):
    raise RuntimeError("did not converge")


def _pair(gap):
    return Pose.rest(), Pose.rest(transl=(0.0, 0.0, gap))


def test_augment_item_stages(table):
    st = Stages(check=_fake_check, resolve=_fake_resolve, project=project_limits, screen=None)
    a, b = _pair(0.3)  # intersecting: resolved, then kept
    r = augment_item(None, a, b, np.random.default_rng(0), table, st)
    assert r.kept and r.resolved and r.inter_before == pytest.approx(2.0) and r.inter_after == 0
    np.testing.assert_array_equal(r.a.axis_angle[0], a.axis_angle[0])  # root untouched
    assert np.any(r.a.axis_angle[1:] != 0)  # noise on the body joints
    a, b = _pair(0.505)  # in contact, no intersection: the resolver is skipped
    r = augment_item(None, a, b, None, table, st)
    assert r.kept and not r.resolved and r.a == a
    a, b = _pair(0.6)  # 10 cm apart: no contact
    r = augment_item(None, a, b, None, table, st)
    assert r.reason == "no_contact" and r.a is None
    r = augment_item(None, *_pair(0.3), None, table, Stages(_fake_check, None, None, None))
    assert r.reason == "intersecting"
    r = augment_item(
        None, *_pair(0.3), None, table, Stages(_fake_check, _failing_resolve, None, None)
    )
    assert r.reason == "resolve_failed"
    assert set(r.seconds) == {"perturb", "check", "resolve"}


def test_filter_thresholds():
    f = FilterConfig()
    assert f.reason({"inter_cm3": 0.0, "min_distance_m": 0.01}) is None
    assert f.reason({"inter_cm3": 0.0, "min_distance_m": 0.0101}) == "no_contact"
    assert f.reason({"inter_cm3": 1.0, "min_distance_m": -0.002}) is None
    assert f.reason({"inter_cm3": 1.01, "min_distance_m": -0.002}) == "intersecting"
    assert f.reason({"inter_cm3": float("nan"), "min_distance_m": 0.0}) == "intersecting"
    g = FilterConfig(max_self_inter_cm3=2.0)
    assert (
        g.reason({"inter_cm3": 0.0, "min_distance_m": 0.0, "self_inter_cm3": 3.0})
        == "self_intersecting"
    )


def test_noise_table_round_trip(table, tmp_path):
    p = tmp_path / "noise.json"
    p.write_text(json.dumps(table.to_dict()))
    t2 = load_noise_table(p)
    np.testing.assert_array_equal(t2.weights, table.weights)
    np.testing.assert_allclose(t2.max_angle, table.max_angle, rtol=1e-12)
    np.testing.assert_allclose(table.scaled(0.5).max_angle, 0.5 * table.max_angle)
    assert NUM_JOINTS == 24


def test_gap_lower_bound_is_sound(open_body_data):
    """The screen never calls a pair 'apart' that the exact check finds within 1 cm."""
    from gnochi_core.body.model import Body
    from gnochi_core.collision.metrics.distance import min_surface_distance
    from gnochi_core.dataset.augment import surface_gap_lower_bound

    body = Body(open_body_data)
    rng = np.random.default_rng(5)
    va = body.forward(np.zeros((24, 3))).vertices
    for gap in (0.004, 0.009, 0.012, 0.03, 0.08, 0.3):
        aa = np.zeros((24, 3))
        aa[0] = (0.0, np.pi + rng.uniform(-0.3, 0.3), 0.0)
        aa[16:22] = rng.normal(scale=0.3, size=(6, 3))
        vb0 = body.forward(aa).vertices
        # slide B along +Z until its nearest vertex is `gap` from A
        shift = va[:, 2].max() - vb0[:, 2].min() + gap
        vb = vb0 + (0.0, 0.0, shift)
        lb = surface_gap_lower_bound(va, vb, body.faces, 0.01)
        true = min_surface_distance(va, body.faces, vb, body.faces)
        assert lb <= max(true, 0.0) + 1e-9, (gap, lb, true)
        if lb > 0.01:
            assert true > 0.01


def test_limits_projection_keeps_a_captured_joint_outside_the_table():
    """A base pose (a real capture) with an elbow beyond the table's box: its noisy copy is
    clamped no further in than the capture, and without a base to the table's box."""
    from gnochi_core.body.joint_limits import limit_components, load_joint_limits

    lim = load_joint_limits()
    elbow = 18  # left_elbow
    base = np.zeros((24, 3))
    c = np.zeros((1, 24, 3))
    c[0, elbow] = lim.hi[elbow] + 0.4  # every component past the box
    from gnochi_core.body.joint_limits import from_limit_components

    base[elbow] = from_limit_components(c, lim.twist_axis)[0, elbow]
    noisy = base.copy()
    assert np.allclose(project_limits(noisy, base), base, atol=1e-9)  # the capture stays
    inside = project_limits(noisy)
    got = limit_components(inside, lim.twist_axis)[elbow]
    assert np.all(got <= lim.hi[elbow] + 1e-9)  # no base: clamped into the table
    further = base.copy()
    cf = c.copy()
    cf[0, elbow] += 0.3
    further[elbow] = from_limit_components(cf, lim.twist_axis)[0, elbow]
    out = limit_components(project_limits(further, base), lim.twist_axis)[elbow]
    want = limit_components(base, lim.twist_axis)[elbow]
    assert np.allclose(out, want, atol=1e-6)  # further out: back to the capture's edge
