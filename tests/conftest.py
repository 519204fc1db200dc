"""Shared fixtures: a synthetic body (always available) and the shipped open body (if baked)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gnochi_core.body.data import BodyData
from gnochi_core.body.skeleton import NUM_JOINTS, PARENTS

OPEN_BODY = Path(__file__).resolve().parents[1] / "gnochi_core" / "assets" / "open_body.npz"

# An SMPL-like T-pose (metres, Y up, faces +Z, left = +X, feet on y = 0); right = mirrored left.
_LEFT_AND_MID = {
    "pelvis": (0.0, 0.93, 0.0),
    "left_hip": (0.06, 0.84, 0.0),
    "spine1": (0.0, 1.04, -0.01),
    "left_knee": (0.10, 0.47, 0.0),
    "spine2": (0.0, 1.17, 0.0),
    "left_ankle": (0.09, 0.07, -0.03),
    "spine3": (0.0, 1.23, 0.01),
    "left_foot": (0.11, 0.02, 0.09),
    "neck": (0.0, 1.45, -0.02),
    "left_collar": (0.08, 1.36, -0.01),
    "head": (0.0, 1.52, 0.03),
    "left_shoulder": (0.19, 1.38, -0.02),
    "left_elbow": (0.45, 1.38, -0.03),
    "left_wrist": (0.71, 1.38, -0.02),
    "left_hand": (0.80, 1.38, -0.02),
}


def toy_joints() -> np.ndarray:
    """(24, 3) rest joints of the toy skeleton, SMPL order."""
    from gnochi_core.body.skeleton import JOINT_NAMES

    out = np.zeros((NUM_JOINTS, 3))
    for i, name in enumerate(JOINT_NAMES):
        if name.startswith("right_"):
            x, y, z = _LEFT_AND_MID["left_" + name[len("right_") :]]
            out[i] = (-x, y, z)
        else:
            out[i] = _LEFT_AND_MID[name]
    return out


def make_toy_body(per_joint: int = 12, seed: int = 0) -> BodyData:
    """A small valid BodyData: `per_joint` vertices in a 4 cm cloud around each joint."""
    rng = np.random.default_rng(seed)
    joints = toy_joints()
    owner = np.repeat(np.arange(NUM_JOINTS), per_joint)
    dirs = rng.normal(size=(owner.size, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    verts = joints[owner] + dirs * rng.uniform(0.01, 0.04, size=(owner.size, 1))
    nv = verts.shape[0]
    # Weights: a Gaussian of the distance to each joint, plus noise, rows normalized.
    d2 = ((verts[:, None, :] - joints[None]) ** 2).sum(-1)
    w = np.exp(-d2 / (2 * 0.05**2)) + 0.01 * rng.uniform(size=(nv, NUM_JOINTS))
    w /= w.sum(1, keepdims=True)
    # Regressor: positive weights over each joint's own cloud, rows normalized.
    reg = np.zeros((NUM_JOINTS, nv))
    reg[owner, np.arange(nv)] = rng.uniform(0.5, 1.5, size=nv)
    reg /= reg.sum(1, keepdims=True)
    # Faces: a strip of triangles inside each cloud.
    faces = [
        (j * per_joint + i, j * per_joint + i + 1, j * per_joint + i + 2)
        for j in range(NUM_JOINTS)
        for i in range(per_joint - 2)
    ]
    return BodyData(
        v_template=verts,
        faces=np.asarray(faces, dtype=np.int64),
        weights=w,
        J_regressor=reg,
        parents=PARENTS.copy(),
        shapedirs=0.01 * rng.normal(size=(nv, 3, 3)),
        posedirs=1e-3 * rng.normal(size=(nv, 3, (NUM_JOINTS - 1) * 9)),
        kind="toy",
        beta_names=("height", "weight", "width"),
        meta={"source": "tests/conftest.py"},
    )


@pytest.fixture(scope="session")
def toy_body_data() -> BodyData:
    return make_toy_body()


@pytest.fixture(scope="session")
def open_body_data() -> BodyData:
    if not OPEN_BODY.is_file():
        pytest.skip(f"{OPEN_BODY} is not baked yet")
    return BodyData.from_npz(OPEN_BODY)


@pytest.fixture(scope="session")
def open_body(open_body_data):
    """The open body (`Body`), shared by the resolver's tests."""
    from gnochi_core.body.model import Body

    return Body(open_body_data)


@pytest.fixture(scope="session")
def open_body_model(open_body):
    """The resolver's `BodyModel` of the open body."""
    from gnochi_core.collision.resolver.body import BodyModel

    return BodyModel(open_body)


try:  # the thread count torch starts with, restored after each test
    import torch as _torch

    _TORCH_THREADS = _torch.get_num_threads()
except ImportError:
    _torch = None


@pytest.fixture(autouse=True)
def _restore_torch_threads():
    """Tests that train in-process set torch's global thread count (`set_threads`); restore
    it after each test, so float32 comparisons later in the run see the default again."""
    yield
    if _torch is not None and _torch.get_num_threads() != _TORCH_THREADS:
        _torch.set_num_threads(_TORCH_THREADS)


@pytest.fixture(scope="session")
def labelled_weights(tmp_path_factory) -> dict:
    """A tiny variant e trained on the toy set's two labels (`make_toy_dataset(labelled=True)`:
    B in front of A for hug, behind A for back_to_back): {"data": the data set, "w": a weights
    folder with prior.npz, cvae_e.npz and capfix_e.npz}. The step counts decide the training;
    the time budget is set far above them, so a loaded machine trains the same weights."""
    pytest.importorskip("torch")
    import io
    from contextlib import redirect_stderr, redirect_stdout

    from gnochi_core.cli.main import main
    from gnochi_core.models.toydata import make_toy_dataset

    root = tmp_path_factory.mktemp("labelled")
    data = make_toy_dataset(root / "data", groups=12, variants=4, seed=3, labelled=True)
    w = root / "w"
    common = ["--data", str(data), "--out", str(w), "--preset", "tiny", "--json"]
    common += ["--max-minutes", "30"]
    for argv in (
        ("train", "prior", *common, "--max-steps", "30"),
        ("train", "cvae", *common, "--variant", "e", "--max-steps", "600", "--kl-weight", "0.01"),
        ("train", "capfix", *common, "--variant", "e", "--max-steps", "20"),
    ):
        out, err = io.StringIO(), io.StringIO()
        with redirect_stdout(out), redirect_stderr(err):
            rc = main(list(argv))
        assert rc == 0, err.getvalue()
    return {"data": data, "w": w}
