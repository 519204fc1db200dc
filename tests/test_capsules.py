"""Capsules: fast distance matrix vs brute force and the plain version, torch twin, posing, D_T."""

from __future__ import annotations

import numpy as np
import pytest

from gnochi_core.collision.capsules import (
    _capsule_iou_search,
    capsule_distance_matrix,
    capsule_distance_plain,
    capsule_distance_reference,
    capsule_mesh,
    capsule_tolerance,
    fit_capsules,
    fit_capsules_vertices,
    pose_capsules,
)

DTYPES = (np.float32, np.float64)


def special_cases():
    """(seg_a (N, 2, 3), rad_a, seg_b (N, 2, 3), rad_b): parallel, crossing, touching, degenerate."""
    S = np.array
    a = [
        S([[0, 0, 0], [1, 0, 0]]),  # parallel, overlapping in x
        S([[0, 0, 0], [1, 0, 0]]),  # parallel, disjoint in x (end to end)
        S([[0, 0, 0], [1, 0, 0]]),  # collinear, overlapping
        S([[0, 0, 0], [1, 0, 0]]),  # crossing (X), axes intersect: distance 0
        S([[0, 0, 0], [1, 0, 0]]),  # skew crossing, 5 cm apart
        S([[0, 0, 0], [1, 0, 0]]),  # T: end of b touches a's middle
        S([[0.3, 0.2, 0.1], [0.3, 0.2, 0.1]]),  # point vs segment
        S([[0.1, 0.1, 0.1], [0.1, 0.1, 0.1]]),  # point vs point
        S([[0, 0, 0], [0.5, 0, 0]]),  # anti-parallel
        S([[0, 0, 0], [1, 0, 0]]),  # nearly parallel
    ]
    b = [
        S([[0.2, 0.1, 0], [1.4, 0.1, 0]]),
        S([[1.3, 0.1, 0], [2.0, 0.1, 0]]),
        S([[0.5, 0, 0], [1.5, 0, 0]]),
        S([[0.5, -0.5, 0], [0.5, 0.5, 0]]),
        S([[0.5, -0.5, 0.05], [0.5, 0.5, 0.05]]),
        S([[0.4, 0.12, 0], [0.4, 0.6, 0]]),
        S([[0, 0, 0], [0, 1, 0]]),
        S([[0.1, 0.1, 0.2], [0.1, 0.1, 0.2]]),
        S([[0.6, 0.05, 0], [0.1, 0.05, 0]]),
        S([[0, 0.08, 0], [1, 0.08 + 1e-7, 1e-8]]),
    ]
    ra = np.array([0.04, 0.04, 0.02, 0.03, 0.02, 0.06, 0.05, 0.05, 0.03, 0.04])
    rb = np.array([0.06, 0.05, 0.02, 0.03, 0.03, 0.06, 0.05, 0.05, 0.02, 0.04])
    return np.stack(a).astype(float), ra, np.stack(b).astype(float), rb


def random_segments(rng, n, degenerate=0.2):
    p = rng.normal(0, 0.3, (n, 3))
    d = rng.normal(0, 0.15, (n, 3))
    d[rng.uniform(size=n) < degenerate] = 0.0
    return np.stack([p, p + d], axis=1), rng.uniform(0.01, 0.08, n)


@pytest.fixture(scope="module")
def special_reference():
    sa, ra, sb, rb = special_cases()
    return np.array(
        [
            capsule_distance_reference(
                sa[i : i + 1], ra[i : i + 1], sb[i : i + 1], rb[i : i + 1], spacing=5e-4
            )[0, 0]
            for i in range(len(sa))
        ]
    )


@pytest.mark.parametrize("dtype", DTYPES)
def test_special_cases_match_brute_force(dtype, special_reference):
    sa, ra, sb, rb = special_cases()
    D = capsule_distance_matrix(sa[None].astype(dtype), ra, sb[None].astype(dtype), rb)[0]
    assert D.dtype == dtype and np.isfinite(D).all()
    np.testing.assert_allclose(np.diag(D), special_reference, atol=1e-3)
    # hand-derived: overlapping parallel 0.1 apart, radii 0.1; crossing axes; touching T
    np.testing.assert_allclose(
        np.diag(D)[[0, 3, 5]], [0.0, -0.06, 0.0], atol=1e-7 if dtype == np.float64 else 5e-4
    )


@pytest.mark.parametrize("dtype", DTYPES)
def test_random_capsules_match_brute_force(dtype):
    rng = np.random.default_rng(0)
    sa, ra = random_segments(rng, 6)
    sb, rb = random_segments(rng, 7)
    ref = capsule_distance_reference(sa, ra, sb, rb, spacing=5e-4)
    D = capsule_distance_matrix(sa.astype(dtype), ra, sb.astype(dtype), rb)
    assert D.shape == (6, 7)
    np.testing.assert_allclose(D, ref, atol=1e-3)


@pytest.mark.parametrize("dtype", DTYPES)
def test_fast_matches_plain_batched(dtype):
    rng = np.random.default_rng(1)
    sa, ra = random_segments(rng, 2 * 3 * 24)
    sb, rb = random_segments(rng, 2 * 3 * 24)
    sa, sb = sa.reshape(2, 3, 24, 2, 3) + 1.5, sb.reshape(2, 3, 24, 2, 3) + 1.5  # off-centre
    ra, rb = ra[:24], rb[:24]
    plain = capsule_distance_plain(sa, ra, sb, rb)
    fast = capsule_distance_matrix(sa.astype(dtype), ra, sb.astype(dtype), rb, chunk=4)
    assert fast.shape == (2, 3, 24, 24)
    np.testing.assert_allclose(fast, plain, atol=1e-9 if dtype == np.float64 else 5e-5)
    # broadcasting: one body A against a batch of B
    one = capsule_distance_matrix(sa[0, 0], ra, sb, rb)
    np.testing.assert_allclose(one, capsule_distance_plain(sa[0, 0], ra, sb, rb), atol=1e-9)


def test_distance_matrix_rejects_bad_shapes():
    with pytest.raises(ValueError, match="segments"):
        capsule_distance_matrix(np.zeros((24, 3)), np.ones(24), np.zeros((24, 2, 3)), np.ones(24))
    with pytest.raises(ValueError, match="radii"):
        capsule_distance_matrix(
            np.zeros((24, 2, 3)), np.ones(23), np.zeros((24, 2, 3)), np.ones(24)
        )


# ------------------------------------------------------------------------------ torch
torch = pytest.importorskip("torch")


@pytest.mark.parametrize("tdtype", [torch.float32, torch.float64])
def test_torch_matches_numpy(tdtype):
    from gnochi_core.collision import capsules_torch as CT

    rng = np.random.default_rng(2)
    sa, ra = random_segments(rng, 24)
    sb, rb = random_segments(rng, 24)
    sa_, sb_ = np.stack([sa, sa + 0.1]), np.stack([sb, sb - 0.1])
    ref = capsule_distance_matrix(sa_, ra, sb_, rb)
    got = CT.capsule_distance_matrix(*(torch.tensor(x, dtype=tdtype) for x in (sa_, ra, sb_, rb)))
    np.testing.assert_allclose(got.numpy(), ref, atol=1e-8 if tdtype == torch.float64 else 5e-5)
    sa, ra, sb, rb = special_cases()
    got = CT.capsule_distance_matrix(*(torch.tensor(x, dtype=tdtype) for x in (sa, ra, sb, rb)))
    np.testing.assert_allclose(
        got.numpy(),
        capsule_distance_matrix(sa, ra, sb, rb),
        atol=1e-8 if tdtype == torch.float64 else 5e-5,
    )


@pytest.mark.parametrize("tdtype", [torch.float32, torch.float64])
def test_torch_gradients_finite_parallel_touching_degenerate(tdtype):
    from gnochi_core.collision import capsules_torch as CT

    sa, ra, sb, rb = special_cases()  # parallel, collinear, crossing at 0, points
    ta = torch.tensor(sa, dtype=tdtype, requires_grad=True)
    tb = torch.tensor(sb, dtype=tdtype, requires_grad=True)
    r_a = torch.tensor(ra, dtype=tdtype, requires_grad=True)
    D = CT.capsule_distance_matrix(ta, r_a, tb, torch.tensor(rb, dtype=tdtype))
    torch.minimum(D, torch.zeros(())).square().sum().backward()  # a CapFix-style loss
    for g in (ta.grad, tb.grad, r_a.grad):
        assert g is not None and bool(torch.isfinite(g).all())
    # the plain diagonal too (zero distance exactly on the crossing pair)
    ta.grad = None
    CT.capsule_distance_matrix(
        ta, r_a, tb, torch.tensor(rb, dtype=tdtype)
    ).diagonal().sum().backward()
    assert bool(torch.isfinite(ta.grad).all())


def test_torch_gradient_is_correct():
    from gnochi_core.collision import capsules_torch as CT

    rng = np.random.default_rng(3)
    sa, ra = random_segments(rng, 3, degenerate=0.0)
    sb, rb = random_segments(rng, 4, degenerate=0.0)
    args = [torch.tensor(x, dtype=torch.float64, requires_grad=True) for x in (sa, ra, sb, rb)]
    assert torch.autograd.gradcheck(CT.capsule_distance_matrix, args, eps=1e-6, atol=1e-5)


def test_torch_pose_matches_numpy():
    from gnochi_core.collision import capsules_torch as CT

    rng = np.random.default_rng(4)
    caps = rng.normal(0, 0.1, (24, 7))
    G = np.tile(np.eye(4), (3, 24, 1, 1))
    G[..., :3, :3] = np.linalg.qr(rng.normal(size=(3, 24, 3, 3)))[0]
    G[..., :3, 3] = rng.normal(size=(3, 24, 3))
    seg, rad = pose_capsules(caps, G)
    tseg, trad = CT.pose_capsules(torch.tensor(caps), torch.tensor(G))
    np.testing.assert_allclose(tseg.numpy(), seg, atol=1e-12)
    np.testing.assert_allclose(trad.numpy(), rad)


# ------------------------------------------------------------------------------ posing
def test_pose_capsules_matches_a_loop():
    rng = np.random.default_rng(5)
    caps = rng.normal(0, 0.1, (24, 7))
    G = np.tile(np.eye(4), (2, 3, 24, 1, 1))
    G[..., :3, :3] = np.linalg.qr(rng.normal(size=(2, 3, 24, 3, 3)))[0]
    G[..., :3, 3] = rng.normal(size=(2, 3, 24, 3))
    seg, rad = pose_capsules(caps, G)
    assert seg.shape == (2, 3, 24, 2, 3)
    for idx in np.ndindex(2, 3, 24):
        for m in range(2):
            want = G[idx][:3, :3] @ caps[idx[-1], 3 * m : 3 * m + 3] + G[idx][:3, 3]
            np.testing.assert_allclose(seg[idx][m], want, atol=1e-12)
    np.testing.assert_array_equal(rad, caps[:, 6])


def test_open_body_capsules_at_rest(open_body_data):
    from gnochi_core.body.model import Body

    d = open_body_data
    caps = d.capsules
    assert caps.shape == (24, 7) and (caps[:, 6] > 0).all()
    out = Body(d).forward(np.zeros((24, 3)))
    seg, rad = pose_capsules(caps, out.transforms)
    # at rest the joint frames are world-aligned on the rest joints
    np.testing.assert_allclose(seg, caps[:, :6].reshape(24, 2, 3) + out.joints[:, None], atol=1e-12)
    # no sphere for the wrist any more, and the capsules lie mostly inside the body
    lengths = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    assert lengths[20] > 0.02 and lengths[21] > 0.02
    from gnochi_core.collision.capsules import capsule_point_distance
    from gnochi_core.collision.metrics.lattice import lattice_points
    from gnochi_core.collision.metrics.volume import interior_points

    h = 0.004

    def keys(p):
        ijk = np.rint(p / h - 0.5).astype(np.int64) + 1000
        return (ijk[:, 0] * 4096 + ijk[:, 1]) * 4096 + ijk[:, 2]

    body = keys(interior_points(out.vertices, d.faces, h))
    inside = []
    for j in range(24):
        p = lattice_points(seg[j].min(0) - rad[j], seg[j].max(0) + rad[j], h)
        p = p[capsule_point_distance(p, seg[j : j + 1], rad[j : j + 1])[:, 0] <= 0]
        inside.append(np.isin(keys(p), body).mean())
    assert np.mean(inside) > 0.75 and min(inside) > 0.25


def test_asset_capsules_are_the_fit(open_body_data):
    np.testing.assert_allclose(fit_capsules(open_body_data), open_body_data.capsules, atol=1e-9)


def test_fit_falls_back_to_vertices_on_open_mesh(toy_body_data):
    caps = fit_capsules(toy_body_data)  # the toy mesh is not closed
    np.testing.assert_allclose(caps, fit_capsules_vertices(toy_body_data))
    assert caps.shape == (24, 7) and (caps[:, 6] > 0).all()
    with pytest.raises(ValueError, match="method"):
        fit_capsules(toy_body_data, method="nope")


def test_iou_search_recovers_a_capsule():
    h = 0.004
    g = (np.arange(-40, 41) + 0.5) * h
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    t = np.clip(p[:, 0], -0.06, 0.06)
    inside = np.linalg.norm(p - np.stack([t, 0 * t, 0 * t], 1), axis=1) <= 0.04
    iou, t0, t1, r = _capsule_iou_search(p[inside], np.zeros(3), np.array([1.0, 0, 0]), h**3)
    assert iou > 0.9
    assert abs(r - 0.04) < 0.004 and abs(t0 + 0.06) < 0.006 and abs(t1 - 0.06) < 0.006


# ------------------------------------------------------------------------------ tolerance
def test_tolerance_is_the_fifth_percentile_clipped():
    rng = np.random.default_rng(6)
    d = rng.normal(0.0, 0.01, (2000, 24, 24)) - 0.02
    d[:, 0, 0] += 1.0  # a pair that is never close: clipped to 0
    DT = capsule_tolerance(d)
    assert DT.shape == (24, 24) and (DT <= 0).all() and DT[0, 0] == 0.0
    frac = (d < DT).mean(0)
    np.testing.assert_allclose(frac[1:, 1:], 0.05, atol=0.002)
    np.testing.assert_allclose(capsule_tolerance(d, 50.0)[1, 1], np.median(d[:, 1, 1]))


@pytest.mark.parametrize(
    "bad, msg",
    [
        (np.zeros((3, 24)), "(N, 24, 24)"),
        (np.zeros((0, 24, 24)), "at least one"),
        (np.full((2, 24, 24), np.nan), "NaN"),
    ],
)
def test_tolerance_rejects_bad_input(bad, msg):
    with pytest.raises(ValueError, match=msg.replace("(", r"\(").replace(")", r"\)")):
        capsule_tolerance(bad)


def test_capsule_mesh_is_closed_and_outward():
    from gnochi_core.collision.metrics.volume import mesh_volume

    V, F = capsule_mesh([0, 0, 0], [0.2, 0, 0], 0.05, n=48)
    exact = np.pi * 0.05**2 * 0.2 + 4 / 3 * np.pi * 0.05**3
    assert 0.97 * exact < mesh_volume(V, F) <= exact


def test_bench_capsules_smoke(open_body_data):
    from gnochi_core.bench.collision import bench_capsules

    fig = bench_capsules(repeat=1, n_pairs=64, n_baseline=16)
    assert set(fig) >= {"median", "unit", "baseline", "baseline_median", "ratio"}
    assert fig["unit"] == "pairs/s" and fig["median"] > 0 and fig["max_abs_diff_m"] < 1e-4


def test_capsule_distance_is_numpy_only():
    """CapFix runs inside Blender: posing capsules and D need numpy alone."""
    from numpy_only import run_numpy_only

    r = run_numpy_only("""
        import numpy as np
        from gnochi_core.collision.capsules import capsule_distance_matrix, pose_capsules
        G = np.tile(np.eye(4), (2, 24, 1, 1))
        caps = np.zeros((24, 7)); caps[:, 3] = 0.1; caps[:, 6] = 0.05
        seg, rad = pose_capsules(caps, G)
        D = capsule_distance_matrix(seg[0], rad, seg[1] + 0.3, rad, dtype=np.float32)
        assert D.shape == (24, 24) and np.isfinite(D).all()
        print("ok")
    """)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
