"""The shipped real training poses (gnochi_core/assets/poses_train/): they load, stand on the floor
facing +Z, share no CMU subject with the benchmark (poses_real/) and hold none of 18-23, and
``scripts/make_real_poses.py --set train`` rebuilds them byte for byte from data_sources/cmu_train.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from gnochi_core.body.rotations import axis_angle_to_matrix
from gnochi_core.io.bvh_pose import heading_angle
from gnochi_core.io.real_poses import (
    BENCHMARK_SUBJECTS,
    HELD_OUT_SUBJECTS,
    REAL_POSES_DIR,
    TRAIN_POSES_DIR,
    load_real_poses,
    pose_set_dir,
    pose_subject,
    real_pose_manifest,
    real_pose_names,
)

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "data_sources" / "cmu_train"


def _make_real_poses():
    spec = importlib.util.spec_from_file_location(
        "make_real_poses", REPO / "scripts" / "make_real_poses.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def train_poses():
    return load_real_poses(which="train")


def test_train_set_loads_and_matches_its_manifest(train_poses):
    names = [n for n, _ in train_poses]
    assert pose_set_dir("train") == TRAIN_POSES_DIR
    assert names == real_pose_names(which="train") and len(names) >= 100
    m = real_pose_manifest(which="train")
    assert m["format"] == "gnochi-real-poses/1" and m["set"] == "train" and m["body"] == "open"
    assert m["count"] == len(names) and [e["name"] for e in m["poses"]] == names
    assert sorted(p.stem for p in TRAIN_POSES_DIR.glob("*.json") if p.stem != "manifest") == sorted(
        names
    )
    for e in m["poses"]:
        assert e["name"] == f"{e['take']}_f{e['frame']}" and e["description"].strip()
        assert e["subject"] == pose_subject(e["name"]) == int(e["take"].split("_")[0])
    assert len({e["subject"] for e in m["poses"]}) >= 20
    assert "mocap.cs.cmu.edu" in m["source"]["acknowledgment"]
    assert "NSF EIA-0196217" in m["source"]["acknowledgment"]
    with pytest.raises(ValueError, match="unknown real pose set"):
        load_real_poses(which="test")


def test_train_set_is_disjoint_by_subject_from_the_benchmark(train_poses):
    train = {pose_subject(n) for n, _ in train_poses}
    bench = {e["subject"] for e in real_pose_manifest(which="benchmark")["poses"]}
    assert bench == set(BENCHMARK_SUBJECTS)
    assert not train & bench
    assert not train & set(HELD_OUT_SUBJECTS) and not any(18 <= s <= 23 for s in train)
    # the snippets themselves hold no refused subject either
    snippets = {int(p.stem.split("_")[0]) for p in SRC.glob("*.bvh")}
    assert snippets == train and not snippets & (bench | set(range(18, 24)))


def test_train_poses_stand_on_the_floor_facing_z(train_poses, open_body):
    for name, p in train_poses:
        assert p.body == "open", name
        out = open_body.forward(p.axis_angle, p.transl)
        assert abs(float(out.vertices[:, 1].min())) < 0.01, name
        assert np.abs(out.joints[0, [0, 2]]).max() < 0.01, name
        assert 0.4 < out.joints[0, 1] < 1.2, name
        assert abs(float(heading_angle(axis_angle_to_matrix(p.axis_angle[0])))) < 1e-3, name


def test_takes_json_records_every_snippet_and_the_dropped_frames():
    index = json.loads((SRC / "takes.json").read_text(encoding="utf-8"))
    assert index["source"]["commit"] == "1eb6cbdd0db2ae3f8ae76c8f39c9282b90ebe635"
    takes = {t["take"]: t for t in index["takes"]}
    assert set(takes) == {p.stem for p in SRC.glob("*.bvh")}
    shipped = {(e["take"], e["frame"]) for e in real_pose_manifest(which="train")["poses"]}
    for take, t in takes.items():
        assert t["subject"] == int(take.split("_")[0]) and t["description"].strip()
        assert t["source"].endswith(f"/{t['subject']:02d}/{take}.bvh")
        lines = (SRC / f"{take}.bvh").read_text().split("MOTION\n", 1)[1].splitlines()
        assert lines[0] == f"Frames: {t['frames']}" and lines[1] == "Frame Time: .0083333"
        frames = lines[2:]
        assert len(frames) == t["frames"] and all(len(f.split()) == 96 for f in frames)
        kept = {(take, k) for k in range(t["frames"]) if str(k) not in t["dropped"]}
        assert kept == {x for x in shipped if x[0] == take}


def test_rebuild_reproduces_the_shipped_files(tmp_path, capsys):
    out = tmp_path / "out"
    assert _make_real_poses().main(["--set", "train", "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    shipped = sorted(p.name for p in TRAIN_POSES_DIR.glob("*.json"))
    assert sorted(p.name for p in out.iterdir()) == shipped
    for name in shipped:
        assert (out / name).read_bytes() == (TRAIN_POSES_DIR / name).read_bytes(), name


def _src_with(tmp_path, *extra: str) -> Path:
    src = tmp_path / "src"
    src.mkdir()
    take = next(SRC.glob("*.bvh"))
    shutil.copy(take, src / take.name)
    for name in extra:
        shutil.copy(take, src / name)
    return src


@pytest.mark.parametrize(("name", "why"), [("21_01.bvh", "18-23"), ("137_21.bvh", "benchmark")])
def test_train_build_refuses_held_out_and_benchmark_subjects(tmp_path, name, why):
    src, out = _src_with(tmp_path, name), tmp_path / "out"
    with pytest.raises(SystemExit) as e:
        _make_real_poses().main(["--set", "train", "--src", str(src), "--out", str(out)])
    assert why in str(e.value) and name in str(e.value)
    assert not out.exists()


def test_load_train_refuses_a_benchmark_subject(tmp_path):
    for p in sorted(TRAIN_POSES_DIR.glob("*_f0.json"))[:2]:
        shutil.copy(p, tmp_path / p.name)
    assert len(load_real_poses(tmp_path, which="train")) == 2
    shutil.copy(REAL_POSES_DIR / "05_03_f0.json", tmp_path / "05_03_f0.json")
    with pytest.raises(ValueError, match="benchmark subjects"):
        load_real_poses(tmp_path, which="train")
    assert len(load_real_poses(tmp_path)) == 3  # the benchmark check is for the train set only
