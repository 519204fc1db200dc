"""Joint limits: the shipped table, swing-twist components, projection, torch twins."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gnochi_core.body import joint_limits as JL
from gnochi_core.body.rotations import axis_angle_to_matrix
from gnochi_core.body.skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, mirror_index


@pytest.fixture(scope="module")
def limits():
    return JL.load_joint_limits()


def _random_aa(n, scale=0.9, seed=0):
    return np.random.default_rng(seed).normal(size=(n, NUM_JOINTS, 3)) * scale


def test_table_covers_every_joint_and_rest_is_inside(limits):
    assert limits.lo.shape == limits.hi.shape == (NUM_JOINTS, 3)
    assert not limits.limited[0], "the pelvis carries the global orientation: unlimited"
    assert limits.limited[1:].all()
    assert limits.contains_rest()
    assert JL.within_limits(np.zeros((NUM_JOINTS, 3)), limits)


def test_right_side_mirrors_left(limits):
    mi = mirror_index()
    for j, name in enumerate(JOINT_NAMES):
        if not name.startswith("right_"):
            continue
        k = mi[j]
        assert limits.twist_axis[j] == limits.twist_axis[k]
        np.testing.assert_allclose(limits.lo[j, 0], limits.lo[k, 0])
        np.testing.assert_allclose(limits.hi[j, 0], limits.hi[k, 0])
        np.testing.assert_allclose(limits.lo[j, 1:], -limits.hi[k, 1:])
        np.testing.assert_allclose(limits.hi[j, 1:], -limits.lo[k, 1:])


def test_knee_and_elbow_are_hinges(limits):
    knee, elbow = JOINT_INDEX["left_knee"], JOINT_INDEX["left_elbow"]
    assert limits.hi[knee, 0] > np.radians(120) and limits.lo[knee, 0] > np.radians(-10)
    assert limits.lo[elbow, 1] < np.radians(-120) and limits.hi[elbow, 1] < np.radians(10)
    # bending a knee backwards (hyperextension) is outside; bending it forward is inside
    aa = np.zeros((NUM_JOINTS, 3))
    aa[knee] = [np.radians(90), 0, 0]
    assert JL.within_limits(aa, limits)
    aa[knee] = [np.radians(-40), 0, 0]
    assert not JL.within_limits(aa, limits)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_components_round_trip(limits, dtype):
    aa = _random_aa(200).astype(dtype)
    c = JL.limit_components(aa, limits.twist_axis)
    back = JL.from_limit_components(c, limits.twist_axis)
    tol = 1e-5 if dtype == np.float32 else 1e-12
    np.testing.assert_allclose(
        axis_angle_to_matrix(back), axis_angle_to_matrix(aa.astype(np.float64)), atol=tol
    )
    # the swing part has no component on the twist axis: c[axis] is the twist angle alone
    assert np.all(np.abs(c) <= np.pi + 1e-6)


def test_components_reference_swing_times_twist(limits):
    """Slow, obvious reference: build R = R_swing @ R_twist from known parts and read them back."""
    rng = np.random.default_rng(3)
    for j in range(1, NUM_JOINTS):
        k = int(limits.twist_axis[j])
        e = np.eye(3)[k]
        twist = rng.uniform(-2.5, 2.5)
        sw = rng.normal(size=3)
        sw -= (sw @ e) * e
        sw *= rng.uniform(0.0, 2.0) / np.linalg.norm(sw)
        R = axis_angle_to_matrix(sw) @ axis_angle_to_matrix(twist * e)
        from gnochi_core.body.rotations import matrix_to_axis_angle

        aa = np.zeros((NUM_JOINTS, 3))
        aa[j] = matrix_to_axis_angle(R)
        c = JL.limit_components(aa, limits.twist_axis)[j]
        np.testing.assert_allclose(c[k], twist, atol=1e-9)
        np.testing.assert_allclose(np.delete(c, k), np.delete(sw, k), atol=1e-9)


def test_projection_is_inside_idempotent_and_keeps_valid_joints(limits):
    aa = _random_aa(300, 1.2)
    p = JL.project_to_limits(aa, limits)
    assert np.all(JL.limit_violation(p, limits) < 1e-9)
    np.testing.assert_allclose(JL.project_to_limits(p, limits), p, atol=1e-9)
    np.testing.assert_array_equal(p[:, 0], aa[:, 0])  # the pelvis is never touched
    inside = JL.limit_violation(aa, limits) == 0
    np.testing.assert_array_equal(p[inside], aa[inside])  # bit for bit
    assert np.any(~inside)


def test_projection_moves_to_the_nearest_bound_for_one_axis(limits):
    knee = JOINT_INDEX["right_knee"]
    aa = np.zeros((NUM_JOINTS, 3))
    aa[knee, 0] = -0.5
    p = JL.project_to_limits(aa, limits)
    np.testing.assert_allclose(p[knee], [limits.lo[knee, 0], 0, 0], atol=1e-12)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_torch_twins_agree_with_numpy(limits, dtype):
    torch = pytest.importorskip("torch")
    dt = getattr(torch, dtype)
    aa = _random_aa(64, 1.0, seed=5)
    t = torch.tensor(aa, dtype=dt)
    c_np = JL.limit_components(aa, limits.twist_axis)
    c_t = JL.limit_components_torch(t, limits).double().numpy()
    tol = 1e-4 if dtype == "float32" else 1e-10
    np.testing.assert_allclose(c_t, c_np, atol=tol)
    p_np = JL.project_to_limits(aa, limits)
    p_t = JL.project_to_limits_torch(t, limits).double().numpy()
    np.testing.assert_allclose(axis_angle_to_matrix(p_t), axis_angle_to_matrix(p_np), atol=tol)
    over = np.maximum(c_np - limits.hi, 0) + np.maximum(limits.lo - c_np, 0)
    over[:, ~limits.limited] = 0
    pen = JL.limit_penalty_torch(t, limits).double().numpy()
    np.testing.assert_allclose(
        pen, (over**2).sum((-1, -2)), rtol=1e-3 if dtype == "float32" else 1e-9, atol=1e-6
    )


def test_penalty_gradients_are_finite_and_zero_inside(limits):
    torch = pytest.importorskip("torch")
    for dt in (torch.float32, torch.float64):
        z = torch.zeros(3, NUM_JOINTS, 3, dtype=dt, requires_grad=True)
        JL.limit_penalty_torch(z, limits).sum().backward()
        assert torch.isfinite(z.grad).all() and float(z.grad.abs().max()) == 0.0
        x = torch.tensor(_random_aa(8, 1.5, seed=9), dtype=dt, requires_grad=True)
        pen = JL.limit_penalty_torch(x, limits)
        pen.sum().backward()
        assert torch.isfinite(x.grad).all() and float(pen.detach().sum()) > 0
        with torch.no_grad():  # a small step down the gradient lowers the penalty
            y = x - 1e-3 * x.grad
        assert float(JL.limit_penalty_torch(y, limits).sum()) < float(pen.detach().sum())


def test_bad_tables_are_rejected(tmp_path):
    p = tmp_path / "limits.json"
    table = json.loads(JL.default_limits_path().read_text())
    bad = dict(table, format="nope/1")
    p.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="format"):
        JL.load_joint_limits(p)
    bad = json.loads(json.dumps(table))
    del bad["joints"]["left_knee"]
    p.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="left_knee"):
        JL.load_joint_limits(p)
    bad = json.loads(json.dumps(table))
    bad["joints"]["left_knee"]["x"] = [10, -10]
    p.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="left_knee"):
        JL.load_joint_limits(p)
    with pytest.raises(FileNotFoundError):
        JL.load_joint_limits(tmp_path / "missing.json")
