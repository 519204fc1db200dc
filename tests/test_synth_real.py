"""Real-pose mode of the synthesizer (`synth.real_base`) and its dataset groups.

One shared run makes a handshake (A's right arm is needed) and a back-to-back pair (no arm of
A is needed) with A a captured CMU frame; the checks below are independent of the
synthesizer's own acceptance code where they can be.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from gnochi_core.body.skeleton import JOINT_NAMES
from gnochi_core.io.real_poses import REAL_POSES_DIR, load_real_poses
from gnochi_core.pose import Pose
from gnochi_core.synth.body_prep import prepare_body
from gnochi_core.synth.real_base import (
    RealConfig,
    a_moved_deg,
    check_real_pair,
    free_joints,
    run_synth_real,
)
from gnochi_core.synth.synthesizer import get_archetype, mirror_pose_pair


@pytest.fixture(scope="module")
def real_pairs():
    poses = load_real_poses(REAL_POSES_DIR)[::12]  # 14 frames, every take but a few
    # every frame mirrored: with the pair's own mirror flip, A is then either mirror
    real = RealConfig(mirror=1.0)
    res = run_synth_real(["handshake", "back_to_back"], 1, seed=3, poses=poses, real=real)
    return {a: r.pairs for a, r in res.items()}, dict(poses)


def _frame(prep, pair, frames) -> Pose:
    rp = pair.meta["real_pose"]
    p = frames[rp["name"]]
    if rp["mirrored"]:
        return Pose(*mirror_pose_pair(prep, p.axis_angle, p.transl))
    return p


def test_free_joints_are_the_needed_arms():
    prep = prepare_body(None)
    names = lambda a: {JOINT_NAMES[j] for j in np.flatnonzero(free_joints(prep, get_archetype(a)))}  # noqa: E731
    arm = {"collar", "shoulder", "elbow", "wrist", "hand"}
    assert names("handshake") == {f"right_{k}" for k in arm}
    assert names("hug") == {f"{s}_{k}" for s in ("left", "right") for k in arm}
    assert names("back_to_back") == set()


def test_real_pair_keeps_a_captured(real_pairs):
    pairs, frames = real_pairs
    prep = prepare_body(None)
    for arch, prs in pairs.items():
        assert len(prs) == 1, arch
        pr = prs[0]
        m = pr.meta
        for k in ("real_pose", "a_moved_deg", "a_free_joints", "archetype", "contacts", "check"):
            assert k in m, (arch, k)
        assert m["archetype"] == arch and m["source"] == "synth" and not m["swapped"]
        assert set(m["real_pose"]) == {"name", "mirrored"} and m["real_pose"]["name"] in frames
        ref = _frame(prep, pr, frames)
        held = [j for j, n in enumerate(JOINT_NAMES) if n not in m["a_free_joints"]]
        assert 0 in held
        np.testing.assert_array_equal(pr.a.axis_angle[held], ref.axis_angle[held])
        np.testing.assert_array_equal(pr.a.transl, ref.transl)
        moved = a_moved_deg(pr.a.axis_angle, ref.axis_angle)
        assert m["a_moved_deg"] == pytest.approx(moved, abs=1e-4)
    # no arm of A is needed back to back: A is the frame itself
    assert pairs["back_to_back"][0].meta["a_free_joints"] == []
    assert pairs["back_to_back"][0].meta["a_moved_deg"] == 0.0
    assert pairs["handshake"][0].meta["a_free_joints"][0].startswith(("left_", "right_"))


def test_real_pair_passes_the_checks(real_pairs):
    from gnochi_core.body.joint_limits import within_limits
    from gnochi_core.collision.metrics.check import check_pair

    pairs, frames = real_pairs
    prep = prepare_body(None)
    for arch, (pr,) in pairs.items():
        assert check_real_pair(prep.body, pr, _frame(prep, pr, frames))["ok"], arch
        c = check_pair(prep.body, pr.a, pr.b)  # the exact check, independent code
        assert c["inter_cm3"] <= 1.0 and c["min_distance_m"] <= 0.01, (arch, c)
        assert within_limits(pr.b.axis_angle, prep.limits, 1e-4)
        vb = prep.body.forward(pr.b.axis_angle, pr.b.transl).vertices
        for sole in ("left_sole", "right_sole"):  # B stands
            assert abs(vb[prep.regions[sole], 1].min()) <= 0.01, (arch, sole)
        va = prep.body.forward(pr.a.axis_angle, pr.a.transl).vertices
        for (ra, rb), d in zip(pr.meta["contacts"], pr.meta["check"]["contact_distances_m"]):
            got = np.linalg.norm(
                va[prep.regions[ra]][:, None] - vb[prep.regions[rb]][None], axis=-1
            )
            assert got.min() == pytest.approx(d, abs=1e-6) and d <= 0.02, (arch, ra, rb)


def test_source_groups_and_the_benchmark_is_refused(tmp_path):
    from gnochi_core.dataset.presets import get_preset
    from gnochi_core.dataset.sources import SynthSource

    assert get_preset("default").synth["real_fraction"] >= 0.3
    assert get_preset("tiny").synth["real_fraction"] > 0
    folder = tmp_path / "poses"
    folder.mkdir()
    for p in sorted(REAL_POSES_DIR.glob("*_f0.json"))[:3]:
        shutil.copy(p, folder / p.name)
    opts = {"archetypes": ["hug", "handshake"], "pairs_per_group": 4, "total_groups": 20}
    groups = SynthSource().groups({**opts, "real_fraction": 0.35, "real_poses": folder}, 0)
    real = [g for g in groups if g["params"].get("real")]
    assert len(groups) == 20 and len(real) == 7
    assert {g["archetype"] for g in real} == {"hug", "handshake"}
    assert all("/real-" in g["name"] and g["params"]["poses_sha"] for g in real)
    with pytest.raises(ValueError, match="benchmark"):
        SynthSource().groups({**opts, "real_fraction": 0.5, "real_poses": REAL_POSES_DIR}, 0)


def test_tiny_build_with_real_groups(tmp_path):
    """The tiny preset, cut to one archetype and one base pair per group, in this process."""
    from gnochi_core.dataset.build import build_dataset
    from gnochi_core.dataset.presets import get_preset
    from gnochi_core.io.dataset_folder import load_dataset

    folder = tmp_path / "poses"
    folder.mkdir()
    for p in sorted(REAL_POSES_DIR.glob("*_f3.json"))[:4]:
        shutil.copy(p, folder / p.name)
    tiny = get_preset("tiny")
    synth = {**tiny.synth, "archetypes": ["back_to_back"], "pairs_per_group": 1}
    cfg = tiny.replace(synth={**synth, "real_poses": str(folder)}, variants=1)
    summary = build_dataset(tmp_path / "D", cfg, workers=0, progress=False)
    pa = summary["per_source"]["synth"]["per_archetype"]["back_to_back"]
    assert pa["groups"] == 2 and pa["real_base_pairs"] == 1
    assert pa["a_moved_deg"] == 0.0  # back to back needs no arm of A
    ds = load_dataset(tmp_path / "D")
    assert len(ds) >= 1
    # each stored pair's label flag is the label check of its stored poses
    from gnochi_core.dataset.label_hold import label_realized
    from gnochi_core.dataset.shard import worker_body

    body = worker_body("open")
    flags = [
        label_realized(
            body,
            Pose(ds["a_axis_angle"][i], ds["a_transl"][i]),
            Pose(ds["b_axis_angle"][i], ds["b_transl"][i]),
            "back_to_back",
        )["realized"]
        for i in range(len(ds))
    ]
    assert ds["label_realized"].tolist() == flags
    base = ds["variant"] == 0
    assert pa["label_realized"]["base"] == pytest.approx(np.mean(np.array(flags)[base]))
