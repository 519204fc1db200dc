"""Fast paths of the copilot's exact refine, each against its slow, obvious twin: the cached
lattice crossings of C, the culled contact test, the resolver's reused fixed body, the
coordinate-major posed mesh and the per-vertex pseudonormals of the fast part SDF."""

from __future__ import annotations

import numpy as np
import pytest

from gnochi_core.copilot.copilot import Copilot
from gnochi_core.copilot.refine import Refiner
from gnochi_core.io.examples import resolve_pose
from gnochi_core.pose import Pose


@pytest.fixture(scope="module")
def cp():
    return Copilot.default()


def _cases(cp, names=("hug_open", "handshake", "dance_frame"), n=3):
    """(C, [R poses]) per example: decoded reactions, and each moved 0-40 cm sideways."""
    out = []
    for name in names:
        pose = resolve_pose(name)
        aa, t = cp.decode_poses(pose, cp.sample_latents(n, 0))
        rs = []
        for i in range(n):
            for dx in (0.0, 0.012, 0.03, 0.12, 0.4):
                rs.append((aa[i], t[i] + np.array([dx, 0.0, dx])))
        out.append((pose, rs))
    return out


def test_inter_with_cached_crossings_matches_intersection_volume(cp):
    from gnochi_core.collision.metrics.volume import intersection_volume

    seen = set()
    for pose, rs in _cases(cp):
        ref = Refiner(cp.body, cp.part_sdf, cp.skin_faces, pose)
        vc = ref.out_c.vertices
        for aa, t in rs:
            vr = cp.body.forward(aa, t).vertices
            slow = intersection_volume(vc, ref.faces, vr, ref.faces, ref.voxel) * 1e6
            assert ref.inter(aa, t) == pytest.approx(slow, abs=1e-9)
            seen.add(slow > 1.0)
    assert seen == {True, False}  # overlapping and clear pairs both checked


def test_touching_matches_the_full_estimate(cp):
    seen = set()
    for pose, rs in _cases(cp):
        ref = Refiner(cp.body, cp.part_sdf, cp.skin_faces, pose)
        for aa, t in rs:
            for inter in (0.0, 2.0):
                fast = ref.touching(aa, t, inter)
                assert fast == ref.touching_reference(aa, t, inter)
                seen.add(fast)
        # a reaction far away: both say no contact
        aa, t = rs[0]
        assert not ref.touching(aa, t + 3.0, 0.0)
        assert not ref.touching_reference(aa, t + 3.0, 0.0)
    assert seen == {True, False}


def test_resolver_reuses_the_fixed_body_bit_for_bit(cp):
    from gnochi_core.collision.resolver.config import ResolverConfig
    from gnochi_core.collision.resolver.sdf import FastSdf
    from gnochi_core.collision.resolver.solver import Resolver

    pose = resolve_pose("hug_open")
    aa, t = cp.decode_poses(pose, cp.sample_latents(3, 0))
    cfg = ResolverConfig(sdf="fast")
    shared = Resolver(cp.body, cfg, backend=FastSdf(cp.part_sdf, cp.body.weights))
    for i in range(3):
        a = shared.resolve(pose.axis_angle, pose.transl, aa[i], t[i], fixed=("a",))
        fresh = Resolver(cp.body, cfg, backend=FastSdf(cp.part_sdf, cp.body.weights))
        b = fresh.resolve(pose.axis_angle, pose.transl, aa[i], t[i], fixed=("a",))
        np.testing.assert_array_equal(a.axis_angle_b, b.axis_angle_b)
        np.testing.assert_array_equal(a.transl_b, b.transl_b)
        assert a.steps == b.steps and a.history == b.history
    assert len(shared._fixed_posed) == 1
    # another C is posed anew
    other = Pose(pose.axis_angle, pose.transl + np.array([0.0, 0.0, 0.01]))
    shared.resolve(other.axis_angle, other.transl, aa[0], t[0], fixed=("a",))
    assert shared._fixed_posed[0][0][1] == other.transl.tobytes()


def test_posed_mesh_matches_per_face_lbs(cp):
    from gnochi_core.collision.sdf.kernels import cross

    pose = resolve_pose("dance_frame")
    out = cp.body.forward(pose.axis_angle, pose.transl)
    pp = cp.part_sdf.pose(out.transforms)
    frame, fn = pp._posed_mesh()
    o, M = pp._o, pp._M
    V, F = o._rest_v, o._F
    Vp = np.stack([M[:, 4 * r : 4 * r + 3] @ np.eye(3) for r in range(3)], 1)  # (V, 3, 3)
    Vp = np.einsum("vrk,vk->vr", Vp, V) + M[:, [3, 7, 11]]
    a, b, c = Vp[F[:, 0]], Vp[F[:, 1]], Vp[F[:, 2]]
    ab, ac = b - a, c - a
    np.testing.assert_allclose(frame[:, 0:3], a, atol=1e-6)
    np.testing.assert_allclose(frame[:, 3:6], ab, atol=1e-6)
    np.testing.assert_allclose(frame[:, 6:9], ac, atol=1e-6)
    np.testing.assert_allclose(frame[:, 9], (ab * ab).sum(1), atol=1e-6)
    np.testing.assert_allclose(frame[:, 10], (ab * ac).sum(1), atol=1e-6)
    np.testing.assert_allclose(frame[:, 11], (ac * ac).sum(1), atol=1e-6)
    # unit normals of the frame's own edges (the float32 edges of tiny faces differ from
    # float64 ones by more than their normals can bear)
    e1, e2 = frame[:, 3:6].astype(np.float64), frame[:, 6:9].astype(np.float64)
    n = cross(e1, e2)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    np.testing.assert_allclose(fn, n, atol=1e-5)
    # the posed mesh is the body's own LBS
    np.testing.assert_allclose(Vp, out.vertices, atol=1e-5)


def test_vertex_pseudonormals_match_the_all_faces_sum(cp):
    pose = resolve_pose("hug_open")
    out = cp.body.forward(pose.axis_angle, pose.transl)
    pp = cp.part_sdf.pose(out.transforms)
    ref = pp.vertex_normals_reference()
    vid = np.arange(len(ref))
    np.testing.assert_allclose(pp._vertex_normals(vid), ref, atol=1e-5)
    some = np.array([5, 17, 4000, 13000, 5])
    np.testing.assert_allclose(pp._vertex_normals(some), ref[some], atol=1e-5)
