"""A label through augmentation: the joints that carry a declared contact get no noise, stored
pairs record whether they still make their label's contacts, and training reads the pairs that
do not as "any"."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gnochi_core.body.model import Body
from gnochi_core.body.regions import body_regions
from gnochi_core.body.registry import load_body_data
from gnochi_core.body.skeleton import joint_index
from gnochi_core.dataset.augment import Stages, augment_item, item_rng, load_noise_table
from gnochi_core.dataset.label_hold import contact_hold, label_realized, region_joints
from gnochi_core.io.dataset_folder import load_dataset, write_shard
from gnochi_core.models.features import pair_features
from gnochi_core.models.toydata import make_toy_dataset
from gnochi_core.pose import Pose
from gnochi_core.synth.synthesizer import synthesize


@pytest.fixture(scope="module")
def body():
    return Body(load_body_data(None))


@pytest.fixture(scope="module")
def shoulder_pair(body):
    """One synthesized hand-on-shoulder base pair: A's right palm on B's left shoulder."""
    return synthesize("hand_on_shoulder", n=1, seed=0, body=body)[0]


def _names(mask):
    from gnochi_core.body.skeleton import JOINT_NAMES

    return {JOINT_NAMES[j] for j in np.flatnonzero(mask)}


def test_region_joints_are_the_chain_from_the_root(body):
    palm = region_joints(body.data, body_regions(body.data)["right_palm"])
    names = _names(palm)
    for j in ("pelvis", "spine1", "spine2", "spine3", "right_collar", "right_shoulder"):
        assert j in names
    assert "right_elbow" in names and "right_wrist" in names
    assert not names & {"left_shoulder", "left_elbow", "left_hip", "right_knee", "head"}


def test_contact_hold_follows_the_pair(body, shoulder_pair):
    a, b = shoulder_pair.a, shoulder_pair.b
    hold, real = contact_hold(body, a, b, "hand_on_shoulder")
    assert real["realized"], real
    # A touches with its right palm (or the left, mirrored): that arm is held, the legs are not
    arm = "right" if hold[0, joint_index("right_elbow")] else "left"
    assert hold[0, joint_index(f"{arm}_wrist")]
    other = "left" if arm == "right" else "right"
    assert not hold[0, joint_index(f"{other}_elbow")]
    assert not hold[0, joint_index("left_knee")] and not hold[1, joint_index("right_knee")]
    # B is touched on a shoulder top: its spine and that collar are held, not its hands
    assert hold[1, joint_index("spine3")]
    assert hold[1, joint_index("left_collar")] or hold[1, joint_index("right_collar")]
    assert not hold[1, joint_index("left_wrist")] and not hold[1, joint_index("right_wrist")]


def test_held_joints_get_no_noise(body, shoulder_pair):
    a, b = shoulder_pair.a, shoulder_pair.b
    hold, _ = contact_hold(body, a, b, "hand_on_shoulder")
    stages = Stages(resolve=None, project=None)
    table = load_noise_table()
    free = augment_item(body, a, b, item_rng(0, 1, 0, 1), table, stages)
    held = augment_item(body, a, b, item_rng(0, 1, 0, 1), table, stages, hold=hold)
    assert held.a is not None and held.b is not None
    for k, (new, base) in enumerate(((held.a, a), (held.b, b))):
        assert np.array_equal(new.axis_angle[hold[k]], base.axis_angle[hold[k]])
        moved = ~hold[k] & (table.max_angle > 0)
        assert not np.allclose(new.axis_angle[moved], base.axis_angle[moved])
    # the same draw on the other joints: holding changes nothing else
    for k, (h, f) in enumerate(((held.a, free.a), (held.b, free.b))):
        if f is not None:
            assert np.array_equal(h.axis_angle[~hold[k]], f.axis_angle[~hold[k]])
    # the held pair keeps the palm on the shoulder; unheld noise moves it off
    assert label_realized(body, held.a, held.b, "hand_on_shoulder")["realized"]


def test_label_realized_fails_when_the_hand_leaves(body, shoulder_pair):
    a, b = shoulder_pair.a, shoulder_pair.b
    away = Pose(a.axis_angle, a.transl + np.array([0.0, 0.0, -0.3]), a.body)
    r = label_realized(body, away, b, "hand_on_shoulder")
    assert not r["realized"] and r["worst_m"] > 0.1


def test_unrealized_pairs_train_as_any(tmp_path):
    folder = make_toy_dataset(tmp_path / "d", groups=4, variants=2, seed=0, labelled=True)
    ds = load_dataset(folder)
    assert ds["label_realized"].dtype == bool and ds["label_realized"].all()  # the default
    # rewrite the shards with every variant 2 marked unrealized
    m = json.loads((folder / "manifest.json").read_text())
    for entry in m["shards"]:
        path = folder / entry["file"]
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
        arrays["label_realized"] = arrays["variant"] != 2
        entry.update(write_shard(path, arrays))
    (folder / "manifest.json").write_text(json.dumps(m))
    ds2 = load_dataset(folder)
    assert np.array_equal(ds2["label_realized"], ds["variant"] != 2)
    rest = Body(load_body_data(None)).rest_joints()[0]
    vocab = ("hug", "back_to_back")
    f = pair_features(ds2, rest, labels=vocab)
    assert np.all(f.label[ds2["variant"] == 2] == len(vocab))
    assert np.all(f.label[ds2["variant"] != 2] < len(vocab))


def test_write_shard_rejects_a_non_bool_label_flag(tmp_path):
    folder = make_toy_dataset(tmp_path / "d", groups=2, variants=1, seed=0)
    ds = load_dataset(folder)
    arrays = {k: ds[k] for k in ds.arrays}
    arrays["label_realized"] = np.ones(len(ds))
    with pytest.raises(ValueError, match="label_realized must be bool"):
        write_shard(tmp_path / "s.npz", arrays)
