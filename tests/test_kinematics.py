"""FK / LBS / Body: rest pose, fast paths against references, numpy against torch, bad input."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from gnochi_core.body import kinematics as K
from gnochi_core.body.model import Body, BodyOutput
from gnochi_core.body.rotations import axis_angle_to_matrix
from gnochi_core.body.skeleton import JOINT_INDEX, NUM_JOINTS, PARENTS


def random_pose(shape, seed, scale=0.6):
    rng = np.random.default_rng(seed)
    return scale * rng.normal(size=shape + (NUM_JOINTS, 3))


def reference_forward(data, axis_angle, transl=None, betas=None):
    """Body.forward spelled out with the slow references."""
    v = (
        data.v_template
        if betas is None
        else (
            data.v_template
            + np.einsum("vck,...k->...vc", data.shapedirs[..., : betas.shape[-1]], betas)
        )
    )
    rest = np.einsum("jv,...vc->...jc", data.J_regressor, v)
    rot = axis_angle_to_matrix(axis_angle)
    if data.posedirs is not None:
        feat = (rot[..., 1:, :, :] - np.eye(3)).reshape(rot.shape[:-3] + (-1,))
        v = v + np.einsum("vcp,...p->...vc", data.posedirs, feat)
    G, joints = K.forward_kinematics_reference(rot, rest, data.parents)
    A = G.copy()
    A[..., :3, 3] -= np.einsum("...jab,...jb->...ja", G[..., :3, :3], rest)
    verts = K.lbs_reference(v, data.weights, A)
    if transl is not None:
        verts, joints = verts + transl[..., None, :], joints + transl[..., None, :]
    return verts, joints


# ---------------------------------------------------------------- rest pose
def test_zero_pose_reproduces_rest_exactly(toy_body_data):
    body = Body(toy_body_data)
    out = body.forward(np.zeros((NUM_JOINTS, 3)))
    assert isinstance(out, BodyOutput)
    np.testing.assert_array_equal(out.vertices, toy_body_data.v_template)
    np.testing.assert_array_equal(out.joints, body.rest_joints())
    np.testing.assert_array_equal(
        out.transforms[..., :3, :3], np.broadcast_to(np.eye(3), (24, 3, 3))
    )
    np.testing.assert_array_equal(out.transforms[..., :3, 3], body.rest_joints())
    betas = np.array([0.5, -1.0, 2.0])
    out = body.forward(np.zeros((2, NUM_JOINTS, 3)), betas=betas)
    np.testing.assert_array_equal(
        out.vertices, np.broadcast_to(body.rest_vertices(betas), (2, body.num_vertices, 3))
    )


def test_rest_shape(toy_body_data):
    body = Body(toy_body_data)
    d = toy_body_data
    np.testing.assert_array_equal(body.rest_vertices(), d.v_template)
    np.testing.assert_allclose(body.rest_joints(), d.J_regressor @ d.v_template, atol=1e-15)
    betas = np.random.default_rng(0).normal(size=(4, 3))
    want = d.v_template + np.einsum("vck,bk->bvc", d.shapedirs, betas)
    np.testing.assert_allclose(body.rest_vertices(betas), want, atol=1e-14)
    np.testing.assert_allclose(body.rest_joints(betas), d.J_regressor @ want, atol=1e-14)
    # fewer betas than directions use the first ones; zeros give the mean shape
    np.testing.assert_allclose(
        body.rest_vertices(betas[:, :1]),
        d.v_template + d.shapedirs[..., 0] * betas[:, :1, None],
        atol=1e-14,
    )
    np.testing.assert_array_equal(body.rest_joints(np.zeros(3)), body.rest_joints())
    # the cached mean-shape joints cannot be modified through the API
    body.rest_joints()[0] += 1.0
    np.testing.assert_allclose(body.rest_joints(), d.J_regressor @ d.v_template, atol=1e-15)


def test_properties(toy_body_data):
    body = Body(toy_body_data)
    assert body.data is toy_body_data
    assert body.num_vertices == toy_body_data.v_template.shape[0]
    assert body.faces.shape[1] == 3 and body.num_betas == 3
    np.testing.assert_array_equal(body.parents, PARENTS)


# ---------------------------------------------------------------- fast vs reference
def test_tree_levels():
    levels = K.tree_levels(PARENTS)
    assert len(levels) == 8  # pelvis .. hand
    seen = {0}
    for idx, par in levels:
        assert set(par.tolist()) <= seen
        seen |= set(idx.tolist())
    assert seen == set(range(NUM_JOINTS))
    with pytest.raises(ValueError, match="tree"):
        K.tree_levels([-1, 2, 1])
    with pytest.raises(ValueError, match="root"):
        K.tree_levels([0, 0])


@pytest.mark.parametrize("dtype, tol", [(np.float64, 1e-10), (np.float32, 5e-6)])
def test_fk_and_lbs_fast_match_reference(toy_body_data, dtype, tol):
    d = toy_body_data
    rot = axis_angle_to_matrix(random_pose((2, 3), seed=1)).astype(dtype)
    rest = (d.J_regressor @ d.v_template).astype(dtype)
    G, joints = K.forward_kinematics(rot, rest, d.parents)
    G_ref, joints_ref = K.forward_kinematics_reference(rot, rest, d.parents)
    assert G.shape == (2, 3, 24, 4, 4) and joints.shape == (2, 3, 24, 3) and G.dtype == dtype
    np.testing.assert_allclose(G, G_ref, atol=tol, rtol=0)
    np.testing.assert_allclose(joints, joints_ref, atol=tol, rtol=0)
    np.testing.assert_array_equal(G[..., 3, :], np.broadcast_to([0, 0, 0, 1], (2, 3, 24, 4)))
    A = K.skinning_transforms(G, rest)
    v = d.v_template.astype(dtype)
    w = d.weights.astype(dtype)
    out = K.lbs(v, w, A)
    assert out.shape == (2, 3, d.num_vertices, 3) and out.dtype == dtype
    np.testing.assert_allclose(out, K.lbs_reference(v, w, A), atol=tol, rtol=0)


def test_body_forward_matches_reference_pipeline(toy_body_data):
    body = Body(toy_body_data)
    rng = np.random.default_rng(2)
    aa = random_pose((2, 3), seed=2)
    transl = rng.normal(size=(3, 3))  # broadcasts against the (2, 3) batch
    betas = rng.normal(size=(2, 1, 3))
    out = body.forward(aa, transl=transl, betas=betas)
    verts, joints = reference_forward(toy_body_data, aa, transl, betas)
    assert out.vertices.shape == (2, 3, body.num_vertices, 3)
    assert out.transforms.shape == (2, 3, 24, 4, 4)
    np.testing.assert_allclose(out.vertices, verts, atol=1e-10, rtol=0)
    np.testing.assert_allclose(out.joints, joints, atol=1e-10, rtol=0)
    np.testing.assert_allclose(out.transforms[..., :3, 3], out.joints, atol=0)


def test_float32_body_matches_float64(toy_body_data):
    aa = random_pose((4,), seed=3)
    out64 = Body(toy_body_data).forward(aa, transl=[0.1, 0.2, 0.3])
    out32 = Body(toy_body_data, dtype=np.float32).forward(aa, transl=[0.1, 0.2, 0.3])
    assert out32.vertices.dtype == np.float32
    np.testing.assert_allclose(out32.vertices, out64.vertices, atol=2e-6)


def test_root_rotation_and_translation_semantics(toy_body_data):
    """Global orientation turns the body about its rest pelvis; transl is added afterwards."""
    body = Body(replace(toy_body_data, posedirs=None))
    aa = np.zeros((NUM_JOINTS, 3))
    aa[0] = [0.0, np.pi / 2, 0.0]
    t = np.array([1.0, 2.0, 3.0])
    out = body.forward(aa, transl=t)
    pelvis = body.rest_joints()[0]
    Rm = axis_angle_to_matrix(aa[0])
    want = (toy_body_data.v_template - pelvis) @ Rm.T + pelvis + t
    np.testing.assert_allclose(out.vertices, want, atol=1e-12)
    np.testing.assert_allclose(out.joints[0], pelvis + t, atol=1e-15)


def test_child_joint_follows_parent_rotation(toy_body_data):
    body = Body(toy_body_data)
    rest = body.rest_joints()
    e, w = JOINT_INDEX["left_elbow"], JOINT_INDEX["left_wrist"]
    aa = np.zeros((NUM_JOINTS, 3))
    aa[e] = [0.0, -np.pi / 2, 0.0]  # swing the forearm from +X towards +Z (the front)
    out = body.forward(aa)
    want = rest[e] + axis_angle_to_matrix(aa[e]) @ (rest[w] - rest[e])
    np.testing.assert_allclose(out.joints[w], want, atol=1e-12)
    assert out.joints[w][2] > rest[w][2] + 0.2
    untouched = [j for j in range(NUM_JOINTS) if j not in (w, JOINT_INDEX["left_hand"])]
    np.testing.assert_allclose(out.joints[untouched], rest[untouched], atol=1e-15)


def test_pose_correctives(toy_body_data):
    rot = axis_angle_to_matrix(random_pose((2,), seed=4))
    off = K.pose_correctives(rot, toy_body_data.posedirs)
    feat = K.pose_features(rot)
    assert feat.shape == (2, 207)
    np.testing.assert_allclose(
        off, np.einsum("vcp,bp->bvc", toy_body_data.posedirs, feat), atol=1e-14
    )
    assert K.pose_correctives(rot, None) == 0.0
    with pytest.raises(ValueError, match="posedirs"):
        K.pose_correctives(rot[..., 1:, :, :], toy_body_data.posedirs)


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"axis_angle": np.zeros((24, 2))}, r"axis_angle: expected shape \(\.\.\., 24, 3\)"),
        ({"axis_angle": np.zeros((23, 3))}, r"axis_angle: expected shape"),
        ({"axis_angle": np.zeros(72)}, r"axis_angle: expected shape"),
        ({"axis_angle": np.full((24, 3), np.nan)}, r"axis_angle: contains NaN"),
        ({"axis_angle": np.zeros((24, 3)), "transl": np.zeros(2)}, r"transl: expected shape"),
        ({"axis_angle": np.zeros((24, 3)), "transl": [np.inf, 0, 0]}, r"transl: contains NaN"),
        ({"axis_angle": np.zeros((24, 3)), "betas": np.zeros(4)}, r"betas: got 4 shape"),
        ({"axis_angle": np.zeros((2, 24, 3)), "transl": np.zeros((3, 3))}, r"do not broadcast"),
        ({"axis_angle": [["a"] * 3] * 24}, r"axis_angle: not a numeric array"),
    ],
)
def test_bad_input_raises_clear_value_error(toy_body_data, kwargs, match):
    with pytest.raises(ValueError, match=match):
        Body(toy_body_data).forward(**kwargs)


def test_body_needs_body_data():
    with pytest.raises(TypeError, match="BodyData"):
        Body("open_body.npz")


def test_body_without_shapedirs_rejects_betas(toy_body_data):
    body = Body(replace(toy_body_data, shapedirs=None, beta_names=()))
    body.forward(np.zeros((24, 3)), betas=np.zeros(0))
    with pytest.raises(ValueError, match="betas: got 1 shape coefficients, this body has 0"):
        body.forward(np.zeros((24, 3)), betas=[1.0])


def test_model_imports_without_torch():
    code = (
        "import sys, gnochi_core.body.model, gnochi_core.body.kinematics, gnochi_core.body.rotations;"
        "sys.exit(1 if 'torch' in sys.modules else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


# ---------------------------------------------------------------- shipped open body
def test_open_body_zero_pose(open_body_data):
    body = Body(open_body_data)
    out = body.forward(np.zeros((NUM_JOINTS, 3)))
    np.testing.assert_array_equal(out.vertices, open_body_data.v_template)
    out = body.forward(random_pose((2,), seed=5, scale=0.3))
    assert np.all(np.isfinite(out.vertices))
    verts, _ = reference_forward(open_body_data, random_pose((2,), seed=5, scale=0.3))
    np.testing.assert_allclose(out.vertices, verts, atol=1e-10, rtol=0)


# ---------------------------------------------------------------- torch twin
@pytest.fixture(scope="module")
def torch():
    return pytest.importorskip("torch")


def test_torch_matches_numpy(toy_body_data, torch):
    from gnochi_core.body.model_torch import TorchBody

    rng = np.random.default_rng(6)
    aa, transl, betas = (
        random_pose((2, 3), seed=6),
        rng.normal(size=(2, 3, 3)),
        rng.normal(size=(3, 3)),
    )
    out = Body(toy_body_data).forward(aa, transl=transl, betas=betas)
    tb = TorchBody(toy_body_data, dtype=torch.float64)
    got = tb(torch.tensor(aa), torch.tensor(transl), torch.tensor(betas))
    for name in ("vertices", "joints", "transforms"):
        # the target is <= 1e-6 in float64; the two agree to rounding
        np.testing.assert_allclose(
            getattr(got, name).numpy(), getattr(out, name), atol=1e-12, rtol=0
        )
    zero = tb(torch.zeros(NUM_JOINTS, 3, dtype=torch.float64))
    np.testing.assert_array_equal(zero.vertices.numpy(), toy_body_data.v_template)
    np.testing.assert_allclose(
        tb.rest_joints(torch.tensor(betas)).numpy(),
        Body(toy_body_data).rest_joints(betas),
        atol=1e-12,
    )
    np.testing.assert_allclose(
        TorchBody(toy_body_data)(torch.tensor(aa, dtype=torch.float32)).vertices.numpy(),
        Body(toy_body_data).forward(aa).vertices,
        atol=2e-5,
    )


def test_torch_gradients_finite_at_zero_pose(toy_body_data, torch):
    from gnochi_core.body.model_torch import TorchBody

    tb = TorchBody(toy_body_data, dtype=torch.float64)
    aa = torch.zeros(2, NUM_JOINTS, 3, dtype=torch.float64, requires_grad=True)
    transl = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    betas = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    tb(aa, transl, betas).vertices.sum().backward()
    for x in (aa, transl, betas):
        assert torch.isfinite(x.grad).all()
    assert aa.grad.abs().sum() > 0
    np.testing.assert_allclose(transl.grad.numpy(), tb.num_vertices, rtol=1e-12)


def test_torch_gradcheck(toy_body_data, torch):
    from gnochi_core.body.model_torch import TorchBody

    tb = TorchBody(toy_body_data, dtype=torch.float64)
    aa = torch.tensor(random_pose((1,), seed=7, scale=0.3), requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda a: tb(a).vertices[..., ::16, :], (aa,), eps=1e-6, atol=1e-5
    )


def test_torch_bad_input(toy_body_data, torch):
    from gnochi_core.body.model_torch import TorchBody

    tb = TorchBody(toy_body_data)
    with pytest.raises(ValueError, match=r"axis_angle: expected shape \(\.\.\., 24, 3\)"):
        tb(torch.zeros(24, 2))
    with pytest.raises(ValueError, match="axis_angle: contains NaN"):
        tb(torch.full((24, 3), float("nan")))
    with pytest.raises(ValueError, match="betas: got 5"):
        tb(torch.zeros(24, 3), betas=torch.zeros(5))
