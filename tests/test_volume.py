"""Exact lattice volumes: analytic spheres, the dense-grid references, min distance, self-intersection."""

from __future__ import annotations

import numpy as np
import pytest

from gnochi_core.collision.metrics import volume as vol
from gnochi_core.collision.metrics.distance import (
    min_surface_distance,
    min_surface_distance_reference,
)
from gnochi_core.collision.metrics.lattice import column_crossings, winding_numbers

trimesh = pytest.importorskip("trimesh")
pytest.importorskip("igl")

R = 0.1


@pytest.fixture(scope="module")
def sphere():
    s = trimesh.creation.icosphere(subdivisions=5, radius=R)
    return np.asarray(s.vertices), np.asarray(s.faces, dtype=np.int64)


def lens_volume(r: float, d: float) -> float:
    return np.pi * (4 * r + d) * (2 * r - d) ** 2 / 12 if d < 2 * r else 0.0


def test_mesh_volume_of_a_sphere(sphere):
    V, F = sphere
    assert vol.mesh_volume(V, F) == pytest.approx(4 / 3 * np.pi * R**3, rel=2e-3)
    assert vol.mesh_volume(V, F[:, ::-1]) == pytest.approx(-vol.mesh_volume(V, F))


@pytest.mark.parametrize("d", [0.03, 0.08, 0.12, 0.16])
def test_two_spheres_lens_volume_and_iou(sphere, d):
    V, F = sphere
    off = np.array([d, 0.0123, -0.0071])  # off the lattice's symmetry
    dist = float(np.linalg.norm(off))
    inter = vol.intersection_volume(V, F, V + off, F)
    exact = lens_volume(R, dist)
    assert inter == pytest.approx(exact, rel=0.03)
    sv = 4 / 3 * np.pi * R**3
    got = vol.iou(inter, vol.mesh_volume(V, F), vol.mesh_volume(V + off, F))
    assert got == pytest.approx(exact / (2 * sv - exact), rel=0.03)


def test_disjoint_and_identical(sphere):
    V, F = sphere
    assert vol.intersection_volume(V, F, V + [0.25, 0, 0], F) == 0.0
    assert vol.intersection_volume(V, F, V + [0.0, 0.5, 0], F) == 0.0  # boxes apart in y only
    same = vol.intersection_volume(V, F, V, F)
    assert same == pytest.approx(vol.mesh_volume(V, F), rel=0.01)
    assert vol.iou(same, same, same) == pytest.approx(1.0)


def test_fast_equals_dense_reference_on_spheres(sphere):
    V, F = sphere
    for off in ([0.05, 0.01, 0.02], [0.1, -0.03, 0.0]):
        Vb = V + np.asarray(off)
        assert vol.intersection_volume(V, F, Vb, F) == vol.intersection_volume_reference(
            V, F, Vb, F
        )


def test_lattice_ties_are_watertight():
    """Vertices exactly on lattice columns and faces exactly at centre heights: the tie rule
    keeps every column balanced and the count right."""
    h = 0.01
    g = (np.arange(0, 11) + 0.5) * h  # an axis-aligned box whose vertices sit on centres
    box = trimesh.creation.box(extents=[g[-1] - g[0]] * 3)
    V = np.asarray(box.vertices) + (g[0] + g[-1]) / 2
    F = np.asarray(box.faces, dtype=np.int64)
    sub_v, sub_f = trimesh.remesh.subdivide(V, F)  # midpoints: more on-column vertices
    for v, f in ((V, F), (np.asarray(sub_v), np.asarray(sub_f))):
        c = column_crossings(v, f, h)
        for col in np.unique(c.col):
            assert c.sign[c.col == col].sum() == 0
        n = len(vol.interior_points(v, f, h))
        assert 9**3 <= n <= 11**3  # interior 9^3 centres, plus boundary ones by the tie rule
    # tilted (no ties): the count matches the dense reference
    rot = trimesh.transformations.rotation_matrix(0.3, [1, 2, 3])[:3, :3]
    Vt = (V - V.mean(0)) @ rot.T
    assert vol.intersection_volume(Vt, F, Vt + 0.02, F, h) == vol.intersection_volume_reference(
        Vt, F, Vt + 0.02, F, h
    )


def test_open_mesh_is_rejected(sphere):
    V, F = sphere
    with pytest.raises(ValueError, match="not closed"):
        vol.intersection_volume(V, F[:-40], V + 0.05, F)


def test_winding_numbers_match_igl(sphere):
    import igl

    V, F = sphere
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.15, 0.15, (3000, 3))
    w = winding_numbers(p, V, F)
    ref = igl.fast_winding_number(V, F, p)
    np.testing.assert_array_equal(w, np.rint(ref).astype(int))
    # two overlapping copies: winding number 2 where both cover
    V2, F2 = np.concatenate([V, V + 0.05]), np.concatenate([F, F + len(V)])
    np.testing.assert_array_equal(
        winding_numbers(p, V2, F2), np.rint(igl.fast_winding_number(V2, F2, p)).astype(int)
    )


def test_min_distance_spheres(sphere):
    V, F = sphere
    for gap in (0.003, 0.05, 0.6):
        d = min_surface_distance(V, F, V + [2 * R + gap, 0, 0], F)
        assert d == pytest.approx(gap, abs=1e-3)
    # overlapping by 3 cm: the deepest vertex is 3 cm inside the other sphere
    d = min_surface_distance(V, F, V + [2 * R - 0.03, 0, 0], F)
    assert d == pytest.approx(-0.03, abs=1e-3)


# ------------------------------------------------------------------------- the body
@pytest.fixture(scope="module")
def body_bits(open_body_data):
    from gnochi_core.body.model import Body
    from gnochi_core.collision.metrics.check import PairChecker

    return PairChecker(Body(open_body_data))


def hug(body, dz):
    from gnochi_core.io.examples import resolve_pose

    aa = np.asarray(resolve_pose("hug_open").axis_angle)
    aa2 = np.stack([aa, aa])
    aa2[1, 0] = [0, np.pi, 0]
    return body.forward(aa2, np.array([[0, 0, 0], [0.0, 0, dz]])).vertices


def test_body_pair_fast_equals_dense_reference(body_bits):
    f = body_bits.faces
    va, vb = hug(body_bits.body, 0.35)
    fast = vol.intersection_volume(va, f, vb, f, 0.01)
    assert fast > 0
    assert fast == vol.intersection_volume_reference(va, f, vb, f, 0.01)
    assert vol.intersection_volume(va, f, vb, f) > 0  # the 5 mm default


def test_body_min_distance_equals_reference(body_bits):
    f = body_bits.faces
    got = []
    for dz in (0.35, 1.5):  # intersecting, then apart
        va, vb = hug(body_bits.body, dz)
        got.append(min_surface_distance(va, f, vb, f))
        assert got[-1] == pytest.approx(min_surface_distance_reference(va, f, vb, f), abs=1e-9)
    assert got[0] < 0 < got[1]


def test_self_intersection_rest_is_zero_and_fast_equals_reference(body_bits):
    from gnochi_core.io.examples import resolve_pose

    pc = body_bits
    rest = pc.body.forward(np.zeros((24, 3))).vertices
    assert len(vol.interior_points(rest, pc.faces, 0.005, min_winding=2)) == 0
    assert pc.self_intersection_m3(rest) == 0.0
    p = resolve_pose("arms_crossed_back")  # a hand sunk into the back
    v = pc.body.forward(p.axis_angle, p.transl).vertices
    fast = vol.self_intersection_volume(v, pc.faces, pc.face_group, pc.adjacency, 0.01)
    assert fast > 10e-6
    assert fast == vol.self_intersection_volume_reference(
        v, pc.faces, pc.face_group, pc.adjacency, 0.01
    )
    # arms down: the armpits fold (w = 2) but torso and upper arm are adjacent, so nothing counts
    s = resolve_pose("standing")
    vs = pc.body.forward(s.axis_angle, s.transl).vertices
    assert len(vol.interior_points(vs, pc.faces, 0.005, min_winding=2)) > 0
    assert pc.self_intersection_m3(vs) == 0.0


def test_check_pair_keys(body_bits):
    from gnochi_core.collision.metrics.check import CHECK_KEYS, check_pair
    from gnochi_core.io.examples import resolve_pose
    from gnochi_core.pose import Pose

    a = resolve_pose("hug_open")
    aa = np.asarray(a.axis_angle).copy()
    aa[0] = [0, np.pi, 0]
    r = body_bits(a, Pose(aa, [0, 0, 0.35]))
    assert set(CHECK_KEYS) <= set(r)
    assert r["inter_cm3"] > 0 and 0 < r["iou"] < 0.1 and r["min_distance_m"] < 0 and r["contact"]
    assert r["capsule_min_d_m"] < 0 and r["self_inter_cm3"] == 0.0
    far = check_pair(body_bits.body, a, Pose(aa, [0, 0, 2.0]))
    assert far["inter_cm3"] == 0.0 and far["iou"] == 0.0 and not far["contact"]
    assert far["min_distance_m"] > 0.5


def test_bench_inter_exact_smoke(open_body_data):
    from gnochi_core.bench.collision import bench_inter_exact

    fig = bench_inter_exact(repeat=1, n_pairs=1, slice_points=20_000)
    assert fig["unit"] == "s/pair" and 0 < fig["median"] < fig["baseline_median"]
    assert fig["inter_cm3_median"] > 0
