"""Rotation conversions: round trips, special angles, dtypes, batch shapes, torch twin."""

from __future__ import annotations

import numpy as np
import pytest

from gnochi_core.body import rotations as R

DTYPES = [np.float32, np.float64]
# Round-trip tolerance on axis-angle / quaternion / matrix entries, per dtype.
TOL = {np.float32: 2e-5, np.float64: 1e-10}
SPECIAL_ANGLES = [0.0, 1e-8, 1e-6, 1e-4, 9.9e-3, 1.01e-2, 0.5, np.pi / 2, 3.0, np.pi - 1e-6]


def random_axis_angle(shape, seed, max_angle=np.pi - 1e-3):
    """(shape..., 3) axis-angles with uniform axes and angles in [0, max_angle)."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=shape + (3,))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return axis * rng.uniform(0.0, max_angle, size=shape + (1,))


def special_axis_angle(seed=0):
    """(len(SPECIAL_ANGLES) * 4, 3): every special angle about 4 axes (3 random + one +X)."""
    rng = np.random.default_rng(seed)
    axes = np.concatenate([rng.normal(size=(3, 3)), [[1.0, 0.0, 0.0]]])
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    return (np.asarray(SPECIAL_ANGLES)[:, None, None] * axes[None]).reshape(-1, 3)


def assert_rotation(m, tol):
    eye = np.eye(3)
    np.testing.assert_allclose(np.swapaxes(m, -1, -2) @ m, np.broadcast_to(eye, m.shape), atol=tol)
    np.testing.assert_allclose(np.linalg.det(m.astype(np.float64)), 1.0, atol=tol)


def same_rotation_aa(a, b, tol):
    """Compare axis-angles as rotations (a and its antipode at angle pi are the same)."""
    np.testing.assert_allclose(R.axis_angle_to_matrix(a), R.axis_angle_to_matrix(b), atol=tol)


@pytest.mark.parametrize("dtype", DTYPES)
def test_axis_angle_matrix_round_trip(dtype):
    aa = random_axis_angle((2, 3, 24), seed=1).astype(dtype)
    m = R.axis_angle_to_matrix(aa)
    assert m.shape == (2, 3, 24, 3, 3) and m.dtype == dtype
    assert_rotation(m, 10 * TOL[dtype])
    back = R.matrix_to_axis_angle(m)
    assert back.shape == aa.shape and back.dtype == dtype
    np.testing.assert_allclose(back, aa, atol=TOL[dtype] * 10)


@pytest.mark.parametrize("dtype", DTYPES)
def test_special_angles_round_trip(dtype):
    aa = special_axis_angle().astype(dtype)
    m = R.axis_angle_to_matrix(aa)
    q = R.axis_angle_to_quat(aa)
    assert_rotation(m, 10 * TOL[dtype])
    tol = TOL[dtype]
    # Through quaternions every special angle comes back exactly (up to rounding).
    np.testing.assert_allclose(R.quat_to_axis_angle(q), aa, atol=tol, rtol=tol)
    # Through matrices too, except that float32 loses the sign of w very close to pi.
    back = R.matrix_to_axis_angle(m)
    if dtype == np.float64:
        np.testing.assert_allclose(back, aa, atol=tol, rtol=tol)
    else:
        near_pi = np.linalg.norm(aa, axis=-1) > np.pi - 1e-3
        np.testing.assert_allclose(back[~near_pi], aa[~near_pi], atol=tol, rtol=tol)
        same_rotation_aa(back[near_pi], aa[near_pi], 10 * tol)
    # Tiny angles keep their relative precision (no 0/0, no cancellation).
    n64 = np.linalg.norm(aa.astype(np.float64), axis=-1)
    tiny = (n64 > 0) & (n64 < 2e-8)
    assert tiny.sum() == 4
    np.testing.assert_allclose(back[tiny], aa[tiny], rtol=1e-6, atol=0)
    np.testing.assert_allclose(R.quat_to_matrix(q), m, atol=tol)


def test_zero_angle_is_exact_identity():
    for dtype in DTYPES:
        z = np.zeros((5, 3), dtype)
        np.testing.assert_array_equal(
            R.axis_angle_to_matrix(z), np.broadcast_to(np.eye(3), (5, 3, 3))
        )
        np.testing.assert_array_equal(R.matrix_to_axis_angle(np.eye(3, dtype=dtype)), np.zeros(3))
        np.testing.assert_array_equal(R.axis_angle_to_quat(z[0]), [0, 0, 0, 1])


@pytest.mark.parametrize("dtype", DTYPES)
def test_quaternion_round_trips(dtype):
    rng = np.random.default_rng(2)
    q = rng.normal(size=(2, 3, 24, 4)).astype(dtype)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    qc = np.where(q[..., 3:] < 0, -q, q)
    m = R.quat_to_matrix(q)
    assert m.dtype == dtype and m.shape == (2, 3, 24, 3, 3)
    assert_rotation(m, 10 * TOL[dtype])
    q2 = R.matrix_to_quat(m)
    assert q2.dtype == dtype and np.all(q2[..., 3] >= 0)
    np.testing.assert_allclose(q2, qc, atol=10 * TOL[dtype])
    aa = R.quat_to_axis_angle(q)
    assert np.all(np.linalg.norm(aa, axis=-1) <= np.pi + 1e-6)
    np.testing.assert_allclose(R.axis_angle_to_quat(aa), qc, atol=10 * TOL[dtype])


@pytest.mark.parametrize("dtype", DTYPES)
def test_rot6d_round_trip(dtype):
    m = R.axis_angle_to_matrix(random_axis_angle((2, 3, 24), seed=3).astype(dtype))
    x = R.matrix_to_rot6d(m)
    assert x.shape == (2, 3, 24, 3, 2) and x.dtype == dtype
    np.testing.assert_array_equal(x, m[..., :2])
    np.testing.assert_allclose(R.rot6d_to_matrix(x), m, atol=TOL[dtype])
    flat = R.rot6d_flatten(x)
    assert flat.shape == (2, 3, 24, 6)
    np.testing.assert_array_equal(flat[..., :2], m[..., 0, :2])  # C order: r00, r01, r10, ...
    np.testing.assert_array_equal(R.rot6d_to_matrix(flat), R.rot6d_to_matrix(x))


def test_rot6d_gram_schmidt_of_arbitrary_input():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(100, 6))
    m = R.rot6d_to_matrix(x)
    assert_rotation(m, 1e-12)
    a1 = x.reshape(100, 3, 2)[..., 0]
    np.testing.assert_allclose(m[..., 0], a1 / np.linalg.norm(a1, axis=-1, keepdims=True))
    # The second column stays in the plane of the two inputs.
    a2 = x.reshape(100, 3, 2)[..., 1]
    np.testing.assert_allclose(np.sum(m[..., 2] * a2, axis=-1), 0.0, atol=1e-12)


def test_known_rotation_convention():
    m = R.axis_angle_to_matrix([0.0, 0.0, np.pi / 2])  # +90 deg about +Z takes +X to +Y
    np.testing.assert_allclose(m @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    q = R.axis_angle_to_quat([0.0, 0.0, np.pi / 2])
    np.testing.assert_allclose(q, [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)], atol=1e-15)


@pytest.mark.parametrize("dtype", DTYPES)
def test_rotation_between_vectors(dtype):
    rng = np.random.default_rng(5)
    a = rng.normal(size=(2, 50, 3))
    b = rng.normal(size=(2, 50, 3))
    # parallel, antiparallel (axis-aligned and not), nearly antiparallel, non-unit lengths
    a[0, :4] = [[1, 0, 0], [1, 0, 0], [0.3, -0.2, 0.9], [0, 1, 0]]
    b[0, :4] = [[2, 0, 0], [-1, 0, 0], [-0.6, 0.4, -1.8], [1e-9, -1, 0]]
    a, b = a.astype(dtype), b.astype(dtype)
    m = R.rotation_between_vectors(a, b)
    assert m.shape == (2, 50, 3, 3) and m.dtype == dtype
    tol = 10 * TOL[dtype]
    assert_rotation(m, tol)
    ah = a / np.linalg.norm(a, axis=-1, keepdims=True)
    bh = b / np.linalg.norm(b, axis=-1, keepdims=True)
    np.testing.assert_allclose((m @ ah[..., None])[..., 0], bh, atol=tol)
    np.testing.assert_allclose(m[0, 0], np.eye(3), atol=tol)
    # Minimal: its angle is the angle between a and b.
    angle = np.linalg.norm(R.matrix_to_axis_angle(m.astype(np.float64)), axis=-1)
    want = np.arccos(np.clip(np.sum(ah * bh, axis=-1, dtype=np.float64), -1, 1))
    np.testing.assert_allclose(angle, want, atol=1e-3 if dtype == np.float32 else 1e-7)


def test_integer_input_becomes_float64_and_bad_shapes_raise():
    assert R.axis_angle_to_matrix([0, 0, 1]).dtype == np.float64
    with pytest.raises(ValueError, match=r"axis_angle: expected shape \(\.\.\., 3\)"):
        R.axis_angle_to_matrix(np.zeros((24, 2)))
    with pytest.raises(ValueError, match="matrix"):
        R.matrix_to_quat(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="rot6d"):
        R.rot6d_to_matrix(np.zeros((3, 3)))


# ---------------------------------------------------------------- torch twin
# torch is a training dependency: these tests skip where it is absent (numpy-only installs).
@pytest.fixture(scope="module")
def RT():
    pytest.importorskip("torch")
    from gnochi_core.body import rotations_torch

    return rotations_torch


def _torch():
    import torch

    return torch


@pytest.mark.parametrize("dtype", DTYPES)
def test_torch_matches_numpy(dtype, RT):
    torch = _torch()
    tdt = {np.float32: torch.float32, np.float64: torch.float64}[dtype]
    aa = np.concatenate([random_axis_angle((40,), seed=6), special_axis_angle()]).astype(dtype)
    t = torch.tensor(aa, dtype=tdt)
    m = R.axis_angle_to_matrix(aa)
    tol = TOL[dtype]
    pairs = [
        (RT.axis_angle_to_matrix(t), m),
        (RT.axis_angle_to_quat(t), R.axis_angle_to_quat(aa)),
        (RT.matrix_to_quat(torch.tensor(m)), R.matrix_to_quat(m)),
        (RT.matrix_to_rot6d(torch.tensor(m)), R.matrix_to_rot6d(m)),
        (RT.rot6d_to_matrix(torch.tensor(R.rot6d_flatten(R.matrix_to_rot6d(m)))), m),
        (RT.quat_to_matrix(torch.tensor(R.axis_angle_to_quat(aa))), m),
    ]
    for got, want in pairs:
        assert got.dtype == tdt
        np.testing.assert_allclose(got.numpy(), want, atol=tol)
    far_from_pi = np.linalg.norm(aa, axis=-1) < np.pi - 1e-3
    np.testing.assert_allclose(
        RT.matrix_to_axis_angle(torch.tensor(m)).numpy()[far_from_pi],
        aa[far_from_pi],
        atol=10 * tol,
    )
    a, b = np.random.default_rng(7).normal(size=(2, 20, 3)).astype(dtype)
    b[0] = -a[0]
    np.testing.assert_allclose(
        RT.rotation_between_vectors(torch.tensor(a), torch.tensor(b)).numpy(),
        R.rotation_between_vectors(a, b),
        atol=10 * tol,
    )


@pytest.mark.parametrize("fn", ["axis_angle_to_matrix", "axis_angle_to_quat"])
def test_torch_finite_gradients_at_zero_angle(fn, RT):
    torch = _torch()
    for dtype in (torch.float32, torch.float64):
        x = torch.zeros(4, 3, dtype=dtype, requires_grad=True)
        getattr(RT, fn)(x).sum().backward()
        assert torch.isfinite(x.grad).all()
        # d R / d aa at 0 is the skew generator: d(R_10 - R_01)/d aa_z = 2
        if fn == "axis_angle_to_matrix":
            y = torch.zeros(3, dtype=dtype, requires_grad=True)
            m = RT.axis_angle_to_matrix(y)
            (m[1, 0] - m[0, 1]).backward()
            np.testing.assert_allclose(y.grad.numpy(), [0, 0, 2], atol=1e-6)


def test_torch_finite_gradients_inverse_maps_at_identity(RT):
    torch = _torch()
    for dtype in (torch.float32, torch.float64):
        m = torch.eye(3, dtype=dtype).repeat(2, 1, 1).requires_grad_(True)
        RT.matrix_to_axis_angle(m).sum().backward()
        assert torch.isfinite(m.grad).all()
        q = torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=dtype, requires_grad=True)
        RT.quat_to_axis_angle(q).sum().backward()
        assert torch.isfinite(q.grad).all()
        x = torch.tensor([[1.0, 0.0, 0.0, 1.0, 0.0, 0.0]], dtype=dtype, requires_grad=True)
        RT.rot6d_to_matrix(x).sum().backward()
        assert torch.isfinite(x.grad).all()


def test_torch_gradcheck(RT):
    torch = _torch()
    aa = torch.tensor(random_axis_angle((3,), seed=8), dtype=torch.float64, requires_grad=True)
    small = torch.full((2, 3), 1e-5, dtype=torch.float64, requires_grad=True)
    for x in (aa, small):
        assert torch.autograd.gradcheck(RT.axis_angle_to_matrix, (x,))
        assert torch.autograd.gradcheck(RT.axis_angle_to_quat, (x,))
    m = RT.axis_angle_to_matrix(aa.detach()).requires_grad_(True)
    assert torch.autograd.gradcheck(RT.matrix_to_axis_angle, (m,))
    x6 = torch.tensor(np.random.default_rng(9).normal(size=(3, 6)), requires_grad=True)
    assert torch.autograd.gradcheck(RT.rot6d_to_matrix, (x6,))


def test_torch_bad_shape_raises(RT):
    torch = _torch()
    with pytest.raises(ValueError, match="axis_angle"):
        RT.axis_angle_to_matrix(torch.zeros(24, 4))
