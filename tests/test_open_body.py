"""The shipped open body: format, checksum, SMPL-like T-pose, clean skinning, a sound mesh."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from gnochi_core.body.data import BODY_FORMAT, BodyData
from gnochi_core.body.model import Body
from gnochi_core.body.registry import load_body_data
from gnochi_core.body.skeleton import JOINT_INDEX, JOINT_NAMES, PARENTS

# Content hash of the committed asset's arrays. Re-baking on purpose? Update it in the same commit.
OPEN_BODY_SHA256 = "7fe8a354c7f530f2a0562dee0f82dacc9dec073b01c5194017962b26dcfb0de5"


def content_sha256(d: BodyData) -> str:
    h = hashlib.sha256()
    for a in (d.v_template, d.faces, d.weights, d.J_regressor, d.shapedirs, d.capsules):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def data() -> BodyData:
    return load_body_data("open")


@pytest.fixture(scope="module")
def body(data) -> Body:
    return Body(data)


def test_format_version_and_checksum(data):
    with np.load(load_body_path(), allow_pickle=False) as z:
        assert str(z["format"]) == BODY_FORMAT
    assert content_sha256(data) == OPEN_BODY_SHA256
    assert data.kind == "open"
    assert "Anny" in data.meta["attribution"] and "CC0" in data.meta["attribution"]


def load_body_path():
    from gnochi_core.body.registry import open_body_path

    return open_body_path()


def test_smpl_layout(data):
    assert np.array_equal(data.parents, PARENTS)
    assert data.weights.shape == (data.num_vertices, 24)
    np.testing.assert_allclose(data.weights.sum(1), 1.0, atol=1e-9)
    assert (data.weights >= 0).all()
    # joint regressor: convex combinations of vertices, so joints follow shape changes
    np.testing.assert_allclose(data.J_regressor.sum(1), 1.0, atol=1e-9)
    assert (data.J_regressor >= 0).all()
    assert data.num_betas == len(data.beta_names) >= 3
    assert data.capsules.shape == (24, 7) and (data.capsules[:, 6] > 0).all()


def test_tpose(body):
    j = body.rest_joints()
    y = j[:, 1]
    for side in ("left", "right"):
        sh = y[JOINT_INDEX[f"{side}_shoulder"]]
        assert abs(y[JOINT_INDEX[f"{side}_wrist"]] - sh) < 0.05
    assert np.argmax(y) == JOINT_INDEX["head"]
    for i, name in enumerate(JOINT_NAMES):
        if name.startswith("left_"):
            assert j[i, 0] > 0, name
            assert j[JOINT_INDEX["right_" + name[5:]], 0] < 0, name
    v = body.rest_vertices()
    assert abs(v[:, 1].min()) < 1e-9  # feet touch y = 0
    # facing +Z: the toes are in front of the ankles, the nose in front of the neck
    assert j[JOINT_INDEX["left_foot"], 2] > j[JOINT_INDEX["left_ankle"], 2] + 0.05
    head_v = v[v[:, 1] > j[JOINT_INDEX["head"], 1]]
    assert head_v[:, 2].max() > j[JOINT_INDEX["neck"], 2] + 0.07


def test_bend_left_elbow_moves_only_the_forearm(body, data):
    aa = np.zeros((24, 3))
    aa[JOINT_INDEX["left_elbow"], 1] = -np.pi / 2
    moved = np.linalg.norm(body.forward(aa).vertices - body.rest_vertices(), axis=1)
    forearm = [JOINT_INDEX[n] for n in ("left_elbow", "left_wrist", "left_hand")]
    influenced = data.weights[:, forearm].sum(1) > 0
    assert moved[~influenced].max() < 1e-3
    assert moved.max() < 0.6
    assert moved[data.weights[:, JOINT_INDEX["left_hand"]] > 0.9].min() > 0.2


def test_mesh_watertight_volume_height(data):
    f = data.faces
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all(), (
        "every edge must be shared by exactly two faces (watertight, manifold)"
    )
    # consistently oriented: each directed edge appears once
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed)
    v = data.v_template[f]
    volume = np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0
    assert 0.045 <= volume <= 0.09  # positive: outward-oriented
    height = np.ptp(data.v_template[:, 1])
    assert 1.55 <= height <= 1.90


def test_shape_moves_joints(body):
    tall = np.zeros(body.num_betas)
    tall[list(body.data.beta_names).index("height")] = 1.0
    j0, j1 = body.rest_joints(), body.rest_joints(tall)
    assert j1[JOINT_INDEX["head"], 1] - j0[JOINT_INDEX["head"], 1] > 0.05
    assert np.ptp(body.rest_vertices(tall)[:, 1]) > np.ptp(body.rest_vertices()[:, 1]) + 0.05
