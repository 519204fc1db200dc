"""The resolver's fast paths against slow, obvious twins: bit for bit where the fast path
promises the same arithmetic (posing, row helpers, the batched rigid SDF), to float64
rounding where it reorders it (capsule distances)."""

from __future__ import annotations

import numpy as np
import pytest

from gnochi_core.body import kinematics as K
from gnochi_core.body.rotations import axis_angle_to_matrix
from gnochi_core.util.arrays import cross3, put_rows, sum3


@pytest.fixture(scope="module")
def part_sdf():
    from gnochi_core.collision.sdf.asset import load_part_sdf

    return load_part_sdf()


def _posed(model, seed, sigma=0.4):
    rng = np.random.default_rng(seed)
    rot = axis_angle_to_matrix(rng.normal(0.0, sigma, (24, 3)))
    return rot, rng.normal(0.0, 0.3, 3)


# ------------------------------------------------------------------------- row helpers
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_row_helpers_are_numpy_bit_for_bit(dtype):
    rng = np.random.default_rng(0)
    x = (rng.normal(size=(5000, 3)) * 10.0 ** rng.uniform(-6, 3, (5000, 1))).astype(dtype)
    np.testing.assert_array_equal(sum3(x * x), (x * x).sum(1))
    a = rng.normal(size=(300, 24, 3)).astype(dtype)
    b = rng.normal(size=(300, 1, 3)).astype(dtype)
    np.testing.assert_array_equal(cross3(a, b), np.cross(a, b))
    out = np.empty((300, 24, 3), dtype=dtype)
    assert cross3(a, b, out=out) is out
    y = np.zeros((800, 3), dtype=dtype)
    z = y.copy()
    idx = rng.choice(800, 300, replace=False)
    put_rows(y, idx, x[:300])
    z[idx] = x[:300]
    np.testing.assert_array_equal(y, z)


def test_cg_norm_is_linalg_norm():
    from gnochi_core.collision.resolver.cg import _norm

    rng = np.random.default_rng(1)
    for _ in range(2000):
        x = rng.normal(size=150) * 10.0 ** rng.uniform(-8, 3)
        assert _norm(x) == float(np.linalg.norm(x))


# ------------------------------------------------------------------------------ posing
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pose_is_lbs_bit_for_bit(open_body_model, seed):
    model = open_body_model
    """`BodyModel.pose` (coordinate-major skinning) against `kinematics.lbs` + transl."""
    rot, transl = _posed(model, seed)
    verts, G, A = model.pose(rot, transl)
    G0, _ = K.forward_kinematics(rot, model.rest_joints, model.parents)
    A0 = K.skinning_transforms(G0, model.rest_joints)
    v = model.rest_vertices
    if model.posedirs is not None:
        v = v + K.pose_correctives(rot, model.posedirs)
    np.testing.assert_array_equal(verts, K.lbs(v, model.weights, A0) + transl)
    assert verts.flags.c_contiguous


# --------------------------------------------------------------------- capsule distances
def _capsule_distance_reference(model, points, G, which):
    """One point, one capsule at a time: clamp the projection onto the segment."""
    seg = model._segments(G)
    out = np.empty((len(points), len(which)))
    for i, p in enumerate(points):
        for c, k in enumerate(which):
            a, b = seg[k]
            ab = b - a
            t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0)
            out[i, c] = np.linalg.norm(p - (a + t * ab)) - model.capsules[k, 6]
    return out


def test_capsule_distances_match_reference(open_body_model):
    model = open_body_model
    rot, transl = _posed(model, 4)
    verts, G, _ = model.pose(rot, transl)
    rng = np.random.default_rng(4)
    pts = verts[rng.choice(len(verts), 200, replace=False)] + rng.normal(0, 0.05, (200, 3))
    which = np.array([0, 3, 7, 12, 15, 16, 20, 23])
    d = model._capsule_distances(pts, G, which)
    assert d.shape == (200, len(which))
    np.testing.assert_allclose(d, _capsule_distance_reference(model, pts, G, which), atol=1e-12)
    np.testing.assert_array_equal(model._capsule_distances_t(pts, G, which), d.T)
    full = model._capsule_distances(pts, G)
    np.testing.assert_array_equal(model.nearest_part(pts, G), full.argmin(1))


# ------------------------------------------------------------------- batched rigid SDF
def _rigid_reference(sdf, posed, P, mask):
    """The rigid (blend=False) query as a plain per-part loop: a later part replaces an
    earlier answer only when strictly smaller; gradients turned to the world and normalized."""
    from gnochi_core.collision.sdf.kernels import trilinear

    n = len(P)
    val = np.full(n, sdf.far, dtype=np.float32)
    gout = np.zeros((n, 3), dtype=np.float32)
    for j, part in enumerate(sdf._parts):
        d2 = ((P - posed._centre[j]) ** 2).sum(1)
        inside = d2 <= posed._r2[j]
        if mask is not None:
            inside &= mask[:, j]
        idx = np.flatnonzero(inside)
        if idx.size == 0:
            continue
        q = P[idx] @ posed._R[j] + posed._qoff[j]
        lo, hi = part.box
        keep = np.all((q >= lo) & (q <= hi), axis=1)
        idx, q = idx[keep], q[keep]
        if idx.size == 0:
            continue
        v, g = trilinear(sdf, part, q, grad=True)
        for i, vi, gi in zip(idx, v, g):
            if not np.isnan(vi) and vi < val[i]:
                val[i] = vi
                gout[i] = gi[None] @ posed._RT[j]
    nrm = np.sqrt(np.einsum("ni,ni->n", gout, gout))
    return val, gout / np.maximum(nrm, 1e-12)[:, None]


@pytest.mark.parametrize("with_mask", [False, True])
def test_rigid_batch_matches_part_loop(open_body, part_sdf, with_mask):
    body = open_body
    rng = np.random.default_rng(5)
    out = body.forward(rng.normal(0.0, 0.3, (24, 3)))
    pts = out.vertices[rng.choice(len(out.vertices), 1500, replace=False)]
    pts = np.concatenate([pts + rng.normal(0.0, 0.02, pts.shape), rng.normal(0, 1.0, (50, 3))])
    P = pts.astype(np.float32)
    mask = rng.random((len(P), 24)) < 0.6 if with_mask else None
    posed = part_sdf.pose(out.transforms, blend=False)
    d, g = posed.sdf_and_grad(P, parts=mask)
    d0, g0 = _rigid_reference(part_sdf, posed, P, mask)
    np.testing.assert_array_equal(d, d0)
    np.testing.assert_allclose(g, g0, rtol=0, atol=2e-6)
    assert (d == part_sdf.far).any() and (d < part_sdf.far).mean() > 0.5


def test_blend_vertex_transforms_are_lazy(open_body, part_sdf):
    body = open_body
    out = body.forward(np.zeros((24, 3)))
    posed = part_sdf.pose(out.transforms, blend=False)
    posed.sdf(out.vertices[:100])
    assert posed._Mv is None  # rigid queries never blend per-vertex transforms
    np.testing.assert_array_equal(posed._M, part_sdf._W @ posed._A)
