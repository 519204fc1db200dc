"""Pair coordinates relative to C: round trips and mesh consistency."""

import numpy as np
import pytest

from gnochi_core.body.model import Body
from gnochi_core.body.registry import load_body_data
from gnochi_core.body.relative import (
    features_to_pose,
    from_relative,
    pose_features,
    relative_poses,
    to_relative,
)
from gnochi_core.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle


@pytest.fixture(scope="module")
def body():
    return Body(load_body_data("open"))


def random_world(rng, n):
    aa = rng.normal(scale=0.3, size=(n, 24, 3))
    aa[:, 0] = rng.normal(scale=1.0, size=(n, 3))
    return aa, rng.normal(scale=0.5, size=(n, 3))


def test_relative_mesh_is_rigid_image_of_world(body):
    rng = np.random.default_rng(0)
    aa_c, tc = random_world(rng, 3)
    aa_r, tr = random_world(rng, 3)
    p0 = body.rest_joints()[0]
    rel = to_relative(aa_c, tc, aa_r, tr, p0)
    ac, tcr, ar, trr = relative_poses(rel, p0)
    for i in range(3):
        Rc = axis_angle_to_matrix(aa_c[i, 0])
        oc = p0 + tc[i]
        for aw, tw, arel, trel in (
            (aa_c[i], tc[i], ac[i], tcr[i]),
            (aa_r[i], tr[i], ar[i], trr[i]),
        ):
            vw = body.forward(aw, tw).vertices
            vr = body.forward(arel, trel).vertices
            np.testing.assert_allclose((vw - oc) @ Rc, vr, atol=1e-9)
        np.testing.assert_allclose(body.forward(ac[i], tcr[i]).joints[0], 0.0, atol=1e-12)


def test_from_relative_restores_world(body):
    rng = np.random.default_rng(1)
    aa_c, tc = random_world(rng, 4)
    aa_r, tr = random_world(rng, 4)
    p0 = body.rest_joints()[0]
    rel = to_relative(aa_c, tc, aa_r, tr, p0)
    rel_aa = np.concatenate([matrix_to_axis_angle(rel.r_r)[:, None], rel.theta_r], axis=1)
    aa_w, t_w = from_relative(rel_aa, rel.t_r, aa_c, tc, p0)
    np.testing.assert_allclose(axis_angle_to_matrix(aa_w), axis_angle_to_matrix(aa_r), atol=1e-9)
    np.testing.assert_allclose(t_w, tr, atol=1e-12)


def test_6d_features_round_trip():
    rng = np.random.default_rng(2)
    theta = rng.normal(scale=0.8, size=(5, 23, 3))
    f = pose_features(theta)
    assert f.shape == (5, 138)
    back = features_to_pose(f, 23)
    np.testing.assert_allclose(axis_angle_to_matrix(back), axis_angle_to_matrix(theta), atol=1e-10)


def test_bad_input():
    with pytest.raises(ValueError, match="aa_c"):
        to_relative(np.zeros((23, 3)), np.zeros(3), np.zeros((24, 3)), np.zeros(3), np.zeros(3))
    bad = np.zeros((24, 3))
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        to_relative(np.zeros((24, 3)), np.zeros(3), bad, np.zeros(3), np.zeros(3))
