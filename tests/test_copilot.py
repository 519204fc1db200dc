"""The Copilot: determinism, interpolation, refine guarantees, batch decode, CapFix effect,
bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from numpy_only import run_numpy_only

from gnochi_core.copilot.copilot import Copilot, slerp
from gnochi_core.io.examples import resolve_pose
from gnochi_core.pose import Pose


@pytest.fixture(scope="module")
def cp():
    return Copilot.default()


def _poses(rs):
    return np.stack([r.pose.axis_angle for r in rs]), np.stack([r.pose.transl for r in rs])


def test_deterministic_across_calls_and_processes(cp):
    pose = resolve_pose("handshake")
    a = cp.generate(pose, n=3, seed=7)
    b = cp.generate(pose, n=3, seed=7)
    for x, y in zip(_poses(a), _poses(b)):
        np.testing.assert_array_equal(x, y)
    code = (
        "import json, numpy as np\n"
        "from gnochi_core.copilot.copilot import Copilot\n"
        "from gnochi_core.io.examples import resolve_pose\n"
        "rs = Copilot.default().generate(resolve_pose('handshake'), n=3, seed=7)\n"
        "print(json.dumps([r.pose.axis_angle.tolist() for r in rs]))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    np.testing.assert_allclose(np.array(json.loads(out.stdout)), _poses(a)[0], atol=1e-6)
    assert not np.allclose(_poses(cp.generate(pose, n=3, seed=8))[0], _poses(a)[0])


def test_interpolate_endpoints_and_smooth(cp):
    pose = resolve_pose("hug_open")
    za, zb = cp.sample_latents(1, 0)[0], cp.sample_latents(1, 1)[0]
    np.testing.assert_array_equal(Copilot.interpolate(za, zb, 0.0), za)
    np.testing.assert_array_equal(Copilot.interpolate(za, zb, 1.0), zb)
    norms = [np.linalg.norm(slerp(za, zb, t)) for t in np.linspace(0, 1, 9)]
    assert min(norms) >= 0.9 * min(np.linalg.norm(za), np.linalg.norm(zb))
    label = cp.interactions()[-1]  # one label along the path ("any" for unlabelled weights)
    ts = np.linspace(0.0, 1.0, 65)
    aa, tr = cp.decode_poses(pose, np.stack([slerp(za, zb, t) for t in ts]), labels=label)
    joints = np.stack([cp.body.forward(a, t).joints for a, t in zip(aa, tr)])
    step = np.linalg.norm(np.diff(joints, axis=0), axis=-1).max()
    assert step <= 0.05, f"a 1/64 step moved a joint by {step:.3f} m"
    end_a, end_b = cp.decode(pose, za, interaction=label), cp.decode(pose, zb, interaction=label)
    # same latent, float32 networks: batch vs single decode agree to float32 round-off
    np.testing.assert_allclose(aa[0], end_a.pose.axis_angle, atol=1e-4)
    np.testing.assert_allclose(aa[-1], end_b.pose.axis_angle, atol=1e-4)


def test_refine_guarantees_exact_inter_and_contact(cp):
    from gnochi_core.collision.metrics.check import check_pair

    pose = resolve_pose("hug_open")
    raw = cp.generate(pose, n=2, seed=3, fix=False)
    refined = cp.generate(pose, n=2, seed=3, fix=False, refine=True)
    for r0, r1 in zip(raw, refined):
        before = check_pair(cp.body, pose, r0.pose)
        after = check_pair(cp.body, pose, r1.pose)
        assert after["inter_cm3"] <= 1.0
        if before["contact"]:
            assert after["min_distance_m"] <= 0.01


REFINE_CHECK = """
import json, sys
import numpy as np
from gnochi_core.copilot.copilot import Copilot
from gnochi_core.io.examples import resolve_pose
from gnochi_core.io.posefile import Pose
cp = Copilot.default()
c = resolve_pose("hug_open")
r, info = cp.refine(c, Pose(c.axis_angle, c.transl + [0.05, 0.0, 0.0]), max_steps=1)
bad = [m for m in ("torch", "scipy", "igl", "trimesh") if m in sys.modules]
assert not bad, bad
print(json.dumps({"aa": r.axis_angle.tolist(), "t": r.transl.tolist(), **info}))
"""


def test_refine_backstop_clears_a_deep_start_with_a_tiny_step_limit(cp):
    """R = C's own pose 5 cm to the side (thousands of cm³ inside C), one resolver step per
    pass: the resolver cannot clear it, the rigid backstop must, in a numpy-only process, and
    leave the bodies touching. Its recorded Inter is the exact check's, to the voxel."""
    from gnochi_core.collision.metrics.check import check_pair

    c = resolve_pose("hug_open")
    assert (
        check_pair(cp.body, c, Pose(c.axis_angle, c.transl + [0.05, 0.0, 0.0]))["inter_cm3"] > 1000
    )
    run = run_numpy_only(REFINE_CHECK)
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["refine_stage"] in ("backstop", "backstop+resolver"), out["refine_stage"]
    assert out["refine_steps"] <= 3 and 0 < out["refine_backstop_m"] < 1.0
    after = check_pair(cp.body, c, Pose(np.array(out["aa"]), np.array(out["t"])))
    assert after["inter_cm3"] <= 1.0
    assert after["min_distance_m"] <= 0.01
    assert after["inter_cm3"] == pytest.approx(out["refine_inter_cm3"], abs=1e-9)


def test_refine_pull_in_ends_touching(cp):
    """A valid R that the resolver left apart slides back along the pelvis line until it
    touches C (the backstop's bisection, the other way)."""
    from gnochi_core.collision.metrics.check import check_pair
    from gnochi_core.copilot.refine import Refiner

    c = resolve_pose("standing")
    aa, t = c.axis_angle, c.transl + [0.6, 0.0, 0.1]
    ref = Refiner(cp.body, cp.part_sdf, cp.skin_faces, c)
    assert ref.inter(aa, t) == 0.0 and not ref.touching(aa, t, 0.0)
    d = ref.direction(aa, t)
    s = ref.pull_in(aa, t, d)
    assert s is not None and 0.0 < s < 0.6
    after = check_pair(cp.body, c, Pose(aa, t - s * d))
    assert after["inter_cm3"] <= 1.0 and after["min_distance_m"] <= 0.01


def test_refine_brings_a_partner_apart_into_contact(cp):
    """By default (make_contact) a valid R apart from C slides towards it until it touches;
    with make_contact off it is left where it was: the resolver has nothing to do."""
    c = resolve_pose("standing")
    far = Pose(c.axis_angle, c.transl + [1.0, 0.0, 0.0])
    assert cp.make_contact
    r, info = cp.refine(c, far, max_steps=1)
    assert info["refine_stage"] == "pull-in" and 0.3 < info["refine_backstop_m"] < 0.7
    assert info["refine_inter_cm3"] <= 1.0 and cp.measure(c, r)["contact"]
    np.testing.assert_allclose(r.axis_angle, far.axis_angle, atol=1e-12)  # a rigid slide
    apart = Copilot(cp.body, cp.models, part_sdf=cp.part_sdf, make_contact=False)
    r, info = apart.refine(c, far, max_steps=1)
    assert info["refine_stage"] == "resolver" and info["refine_backstop_m"] == 0.0
    assert info["refine_inter_cm3"] == 0.0
    np.testing.assert_allclose(r.transl, far.transl, atol=1e-12)


def test_main_skin_faces_is_the_exact_checks():
    """The numpy component labelling picks the same main skin as igl (`metrics`)."""
    pytest.importorskip("igl")
    from gnochi_core.body.model import Body
    from gnochi_core.body.registry import load_body_data
    from gnochi_core.collision.metrics.check import PairChecker
    from gnochi_core.copilot.refine import main_skin_faces

    body = Body(load_body_data("open"))
    faces = np.asarray(body.faces)
    np.testing.assert_array_equal(faces[main_skin_faces(faces)], PairChecker(body).faces)
    # two triangles sharing an edge, and one apart: the pair wins
    assert main_skin_faces([[0, 1, 2], [2, 1, 3], [4, 5, 6]]).tolist() == [0, 1]
    with pytest.raises(ValueError, match="faces"):
        main_skin_faces(np.zeros((0, 3)))


def test_decode_many_matches_decode(cp):
    pose = resolve_pose("handshake")
    Z = cp.sample_latents(3, 5)
    many = cp.decode_many(pose, Z)
    assert [r.index for r in many] == [0, 1, 2]
    for r, z in zip(many, Z):
        one = cp.decode(pose, z)
        np.testing.assert_array_equal(r.z, z)
        np.testing.assert_allclose(r.pose.axis_angle, one.pose.axis_angle, atol=1e-4)
        np.testing.assert_allclose(r.pose.transl, one.pose.transl, atol=1e-5)
    with pytest.raises(ValueError, match="shape"):
        cp.decode_many(pose, Z[0])
    with pytest.raises(ValueError, match="at least 1"):
        cp.decode_many(pose, Z[:0])
    with pytest.raises(ValueError, match="NaN"):
        cp.decode_many(pose, np.full_like(Z, np.nan))


def test_fix_lowers_mean_inter(cp):
    from gnochi_core.collision.metrics.check import check_pair

    inter = {True: [], False: []}
    for name in ("hug_open", "reach_forward", "dance_frame"):
        pose = resolve_pose(name)
        for fix in (True, False):
            for r in cp.generate(pose, n=3, seed=0, fix=fix):
                inter[fix].append(check_pair(cp.body, pose, r.pose)["inter_cm3"])
    assert np.mean(inter[True]) < np.mean(inter[False])


def test_estimate_tracks_exact(cp):
    from gnochi_core.collision.metrics.check import check_pair

    pose = resolve_pose("hug_open")
    for r in cp.generate(pose, n=2, seed=0, fix=False):
        exact = check_pair(cp.body, pose, r.pose)["inter_cm3"]
        assert abs(r.inter_cm3 - exact) <= 0.05 * exact + 2.0


def test_bad_input(cp):
    pose = resolve_pose("standing")
    with pytest.raises(ValueError, match="at least 1"):
        cp.generate(pose, n=0)
    with pytest.raises(ValueError, match="at most 1000"):
        cp.generate(pose, n=1001)
    with pytest.raises(ValueError, match="Pose"):
        cp.generate({"axis_angle": np.zeros((24, 3))}, n=1)
    with pytest.raises(ValueError, match="seed"):
        cp.generate(pose, n=1, seed=-1)
    z = np.zeros(cp.latent)
    z[3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        cp.decode(pose, z)
    with pytest.raises(ValueError, match="shape"):
        cp.decode(pose, np.zeros(7))
    with pytest.raises(ValueError, match="NaN"):
        Pose(np.full((24, 3), np.nan), np.zeros(3))


def test_inference_imports_no_torch():
    r = run_numpy_only(
        """
        import sys
        from gnochi_core.copilot.copilot import Copilot
        from gnochi_core.io.examples import resolve_pose
        cp = Copilot.default()
        rs = cp.generate(resolve_pose("hug_open"), n=2, seed=0)
        rs[0].diagnostics()
        cp.decode(resolve_pose("hug_open"), Copilot.interpolate(rs[0].z, rs[1].z, 0.5))
        bad = [m for m in ("torch", "scipy", "igl", "trimesh", "bpy") if m in sys.modules]
        assert not bad, bad
        """
    )
    assert r.returncode == 0, r.stderr


def test_decode_matches_the_relative_placement(cp):
    """The slider's fused 6D -> axis-angle path places R exactly as `from_relative` does
    from the networks' raw outputs (a C with a turned, lifted root)."""
    from gnochi_core.body.relative import from_relative
    from gnochi_core.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
    from gnochi_core.models.npnn import rot6d_to_matrix

    base = resolve_pose("hug_open")
    aa_c = base.axis_angle.copy()
    aa_c[0] = [0.3, 2.1, -0.2]
    pose = Pose(aa_c, base.transl + [0.4, 0.05, -1.2])
    z = cp.sample_latents(4, 7)
    got_aa, got_t = cp.decode_poses(pose, z)
    theta_c = axis_angle_to_matrix(aa_c[1:])[..., :2].reshape(23, 6)
    theta, rot, transl = cp.models.react(theta_c, z, fix=True)
    rel = np.concatenate(
        [
            matrix_to_axis_angle(rot6d_to_matrix(np.asarray(rot, np.float64)))[:, None],
            matrix_to_axis_angle(rot6d_to_matrix(np.asarray(theta, np.float64).reshape(4, 23, 6))),
        ],
        axis=1,
    )
    want_aa, want_t = from_relative(
        rel, np.asarray(transl, np.float64), aa_c, pose.transl, cp.body.rest_joints()[0]
    )
    np.testing.assert_allclose(got_t, want_t, atol=1e-9)
    np.testing.assert_allclose(
        axis_angle_to_matrix(got_aa), axis_angle_to_matrix(want_aa), atol=1e-9
    )
    # lazy prior energy: the batch's, computed once, the same value as the direct call
    rs = cp.generate(pose, 3, seed=2)
    e = cp.prior_energy(np.stack([r.pose.axis_angle for r in rs]))
    assert [r.prior_energy for r in rs] == pytest.approx(list(e), rel=1e-6)


def test_refine_does_not_keep_a_contorted_resolver_result(cp):
    """A resolver result whose prior energy rises more than REFINE_ENERGY_RISE over R as given
    is not kept: the rigid stages move R as given, its joints untouched."""
    from gnochi_core.copilot.refine import REFINE_ENERGY_RISE, Refiner

    c = resolve_pose("standing")
    aa0, t0 = c.axis_angle.copy(), c.transl + np.array([0.0, 0.0, 0.2])  # deep overlap

    def energy(aa):  # any change of the joints reads as contorted
        return np.where(np.abs(aa - aa0).max(axis=(1, 2)) < 1e-12, 100.0, 1000.0)

    ref = Refiner(cp.body, cp.part_sdf, cp.skin_faces, c, 5, energy)
    aa, t, info = ref.run(aa0, t0, True)
    assert info["refine_stage"] in ("backstop", "pull-in")
    np.testing.assert_array_equal(aa, aa0)
    assert info["refine_inter_cm3"] <= 1.0 and ref.touching(aa, t, info["refine_inter_cm3"])
    # without the energy test the same refine keeps the resolver's changed joints
    free = Refiner(cp.body, cp.part_sdf, cp.skin_faces, c, 5)
    aa_f, _, info_f = free.run(aa0, t0, True)
    assert not np.array_equal(aa_f, aa0) and info_f["refine_stage"] != "backstop"
    assert 0 < REFINE_ENERGY_RISE < 1
