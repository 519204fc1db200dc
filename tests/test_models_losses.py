"""Training losses: the exact-moment L_rec against dense skinning and the numpy body, the fast FK
against the library FK, the torch capsule distance against numpy, finite gradients."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from gnochi_core.body import kinematics_torch as KT  # noqa: E402
from gnochi_core.body.model import Body  # noqa: E402
from gnochi_core.body.registry import load_body_data  # noqa: E402
from gnochi_core.collision.capsules import capsule_distance_matrix, pose_capsules  # noqa: E402
from gnochi_core.models.evaluate import reaction_pose  # noqa: E402
from gnochi_core.models.losses import (  # noqa: E402
    PairPoser,
    _capsule_distance_fallback,
    collision_loss,
    forward_kinematics_loop,
    kl_divergence,
)
from gnochi_core.models.npnn import gram_schmidt_6d  # noqa: E402


@pytest.fixture(scope="module")
def body_data():
    return load_body_data("open")


def _random_rel(rng, n):
    th = gram_schmidt_6d(rng.normal(size=(n, 23, 6)) * 0.3 + np.array([1, 0, 0, 1, 0, 0.0]))
    rr = gram_schmidt_6d(rng.normal(size=(n, 6)))
    tr = rng.normal(scale=0.4, size=(n, 3))
    return th, rr, tr


def test_moments_rec_equals_dense_and_numpy_body(body_data):
    rng = np.random.default_rng(0)
    th_a, rr_a, tr_a = _random_rel(rng, 4)
    th_b, rr_b, tr_b = _random_rel(rng, 4)
    moments = PairPoser(body_data, "moments", dtype=torch.float64)
    dense = PairPoser(body_data, "dense", dtype=torch.float64)
    T = torch.as_tensor

    def A(poser, th, rr, tr):
        G, _ = poser.pose_r(T(th), T(rr), T(tr))
        return poser.skin(G)

    m = moments.rec_error(A(moments, th_a, rr_a, tr_a), A(moments, th_b, rr_b, tr_b)).numpy()
    d = dense.rec_error(A(dense, th_a, rr_a, tr_a), A(dense, th_b, rr_b, tr_b)).numpy()
    # the numpy body model (an independent path: axis-angle, Body.forward) as the reference
    body = Body(body_data)
    p0 = body.rest_joints()[0]
    va = body.forward(*reaction_pose(th_a, rr_a, tr_a, p0)).vertices
    vb = body.forward(*reaction_pose(th_b, rr_b, tr_b, p0)).vertices
    ref = ((va - vb) ** 2).mean((-2, -1))
    np.testing.assert_allclose(d, ref, rtol=1e-9)
    np.testing.assert_allclose(m, ref, rtol=1e-8)
    # float32 training precision stays close
    m32 = PairPoser(body_data, "moments")
    f = lambda x: np.asarray(x, np.float32)  # noqa: E731
    A32 = lambda th, rr, tr: m32.skin(m32.pose_r(T(f(th)), T(f(rr)), T(f(tr)))[0])  # noqa: E731
    np.testing.assert_allclose(
        m32.rec_error(A32(th_a, rr_a, tr_a), A32(th_b, rr_b, tr_b)).numpy(), ref, rtol=1e-4
    )


def test_dense_subset_is_a_subset_mean(body_data):
    rng = np.random.default_rng(1)
    sub = PairPoser(body_data, "dense", rec_vertices=500, seed=3, dtype=torch.float64)
    assert sub.vt.shape == (500, 3)
    th, rr, tr = _random_rel(rng, 2)
    G, _ = sub.pose_r(torch.as_tensor(th), torch.as_tensor(rr), torch.as_tensor(tr))
    v = sub.vertices(sub.skin(G)).numpy()
    body = Body(body_data)
    full = body.forward(*reaction_pose(th, rr, tr, body.rest_joints()[0])).vertices
    idx = np.sort(np.random.default_rng(3).choice(body_data.num_vertices, 500, replace=False))
    np.testing.assert_allclose(v, full[:, idx], atol=1e-9)


def test_fast_fk_matches_library(body_data):
    poser = PairPoser(body_data, dtype=torch.float64)
    rng = np.random.default_rng(2)
    R = torch.as_tensor(np.linalg.qr(rng.normal(size=(3, 24, 3, 3)))[0])
    Rg, p = forward_kinematics_loop(R, poser.rest, poser.bones, poser.parents)
    G, q = KT.forward_kinematics(R, poser.rest, poser.parents)
    np.testing.assert_allclose(Rg.numpy(), G[..., :3, :3].numpy(), atol=1e-12)
    np.testing.assert_allclose(p.numpy(), q.numpy(), atol=1e-12)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_torch_capsule_distance_matches_numpy(body_data, dtype):
    poser = PairPoser(body_data, dtype=dtype)
    rng = np.random.default_rng(4)
    th, _, _ = _random_rel(rng, 3)
    thr, rr, tr = _random_rel(rng, 3)
    tr[:] = (0.0, 0.0, 0.15)  # close, overlapping pairs
    rr[:] = (-1.0, 0.0, 0.0, 1.0, 0.0, 0.0)  # facing C
    T = lambda x: torch.as_tensor(x, dtype=dtype)  # noqa: E731
    G_c, _ = poser.pose_c(T(th))
    G_r, _ = poser.pose_r(T(thr), T(rr), T(tr))
    D = _capsule_distance_fallback(
        poser.capsules(G_c), poser.cap_radii, poser.capsules(G_r), poser.cap_radii
    )
    D_used = poser.capsule_distance(G_c, G_r)  # collision.capsules_torch when it exists
    caps = np.asarray(body_data.capsules)
    sa, ra = pose_capsules(caps, G_c.double().numpy())
    sb, rb = pose_capsules(caps, G_r.double().numpy())
    ref = capsule_distance_matrix(sa, ra, sb, rb)
    tol = 1e-5 if dtype == torch.float32 else 1e-9
    np.testing.assert_allclose(D.double().numpy(), ref, atol=tol)
    np.testing.assert_allclose(D_used.double().numpy(), ref, atol=tol)
    assert (ref < 0).any()


def test_gradients_finite_at_degenerate_points():
    # parallel segments, touching segments, zero-length segments
    seg = torch.tensor([[[0.0, 0, 0], [1, 0, 0]], [[0.0, 0, 0], [0, 0, 0]]], dtype=torch.float64)
    segb = torch.tensor(
        [[[0.0, 0.1, 0], [1, 0.1, 0]], [[0.0, 0, 0], [0, 0, 0]]], dtype=torch.float64
    )
    seg.requires_grad_()
    segb.requires_grad_()
    rad = torch.tensor([0.05, 0.05], dtype=torch.float64)
    D = _capsule_distance_fallback(seg[None], rad, segb[None], rad)
    loss = collision_loss(D, torch.zeros(2, 2, dtype=torch.float64)).sum()
    loss.backward()
    assert torch.isfinite(seg.grad).all() and torch.isfinite(segb.grad).all()
    # no overlap at all: the loss is 0 and its gradient finite (0)
    x = torch.ones(3, 24, 24, requires_grad=True)
    collision_loss(x, torch.zeros(24, 24)).sum().backward()
    assert torch.isfinite(x.grad).all() and float(x.grad.abs().max()) == 0.0
    mu = torch.zeros(2, 128, requires_grad=True)
    lv = torch.zeros(2, 128, requires_grad=True)
    kl = kl_divergence(mu, lv)
    np.testing.assert_allclose(kl.detach().numpy(), 0.0, atol=1e-12)


def test_collision_loss_norms():
    """l2 is ||min(D - D_T, 0)||: its pull on one overlapping pair has unit size however
    shallow the overlap. squared is ||.||²: its pull is 2x the overlap, so shallow (contact-like)
    overlaps cost little and deep ones keep a strong gradient."""
    D_T = torch.zeros(24, 24, dtype=torch.float64)
    for depth in (0.002, 0.05):
        grads = {}
        for norm in ("l2", "squared"):
            D = torch.zeros(1, 24, 24, dtype=torch.float64)
            D[0, 3, 5] = -depth
            D.requires_grad_(True)
            loss = collision_loss(D, D_T, norm)
            want = depth if norm == "l2" else depth**2
            assert float(loss.detach()) == pytest.approx(
                want, rel=1e-6, abs=2e-6
            )  # l2: safe_norm eps
            loss.sum().backward()
            grads[norm] = float(-D.grad[0, 3, 5])
        assert grads["l2"] == pytest.approx(1.0, rel=1e-4)
        assert grads["squared"] == pytest.approx(2 * depth, rel=1e-6)
    with pytest.raises(ValueError, match="collision norm"):
        collision_loss(torch.zeros(1, 24, 24), torch.zeros(24, 24), "l1")
