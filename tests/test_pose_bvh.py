"""Single-performer BVH takes as poses: the shared import (gnochi_core.io.bvh_pose), ``gnochi pose
import-bvh``, ``gnochi generate --pose TAKE.bvh --frame N / --frames A-B``, the user errors they
give, and the shipped real pose set (gnochi_core.io.real_poses, scripts/make_real_poses.py).

The CMU takes come from the shared snippets folder next to the repository (``shared/cmu_poses``);
the Mixamo and MPFB files are written here from known poses, so what they import to is known.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gnochi_core.body.model import Body
from gnochi_core.body.registry import load_body_data
from gnochi_core.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from gnochi_core.body.skeleton import JOINT_INDEX, JOINT_NAMES
from gnochi_core.cli.main import main
from gnochi_core.io.bvh_pose import (
    frame_names,
    heading_angle,
    import_bvh,
    import_bvh_poses,
    normalize_pose,
    select_frames,
)
from gnochi_core.io.bvh_write import bvh_from_pose, write_bvh
from gnochi_core.io.posefile import read_pose
from gnochi_core.io.real_poses import (
    HELD_OUT_SUBJECTS,
    REAL_POSES_DIR,
    load_real_poses,
    real_pose_manifest,
    real_pose_names,
)
from gnochi_core.pose import Pair, Pose
from gnochi_core.rig.bone_maps import PRESETS, detect_bone_map
from gnochi_core.rig.frames import gnochi_to_blender
from gnochi_core.rig.skeleton import Rig, smpl_pose_world, smpl_rig

REPO = Path(__file__).resolve().parents[1]
CMU_DIR = Path(__file__).resolve().parents[2] / "shared" / "cmu_poses"
TAKE = "05_03"  # 6 frames, a turning dance step: the root's heading changes a lot
TAKE_FRAMES = 6


# ------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def take() -> Path:
    """The shared CMU snippet 05_03.bvh (6 frames, cgspeed skeleton)."""
    path = CMU_DIR / f"{TAKE}.bvh"
    if not path.is_file():
        pytest.fail(
            f"{path} is missing: these tests need the shared CMU snippets folder "
            f"{CMU_DIR} (28 SS_TT.bvh takes and README.md) next to the repository"
        )
    return path


@pytest.fixture(scope="module")
def body() -> Body:
    return Body(load_body_data("open"))


@pytest.fixture(scope="module")
def take_poses(take, body) -> tuple[list[Pose], dict]:
    """Every frame of the take, in the take's own placement (the library import)."""
    return import_bvh_poses(take, body)


def _rotdiff(a, b) -> float:
    return float(np.abs(axis_angle_to_matrix(a) - axis_angle_to_matrix(b)).max())


def _same_pose(p: Pose, q: Pose, atol: float = 1e-9) -> bool:
    return (
        _rotdiff(p.axis_angle, q.axis_angle) <= atol and np.abs(p.transl - q.transl).max() <= atol
    )


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _yaw(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _cli(argv, capsys) -> tuple[int, str, str]:
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _cli_quiet(argv) -> tuple[int, str]:
    """main() from a module fixture (no capsys there): (exit code, stdout)."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
        rc = main([str(a) for a in argv])
    return rc, buf.getvalue()


def _lowest(body: Body, pose: Pose) -> float:
    return float(body.forward(pose.axis_angle, pose.transl).vertices[:, 1].min())


def _pelvis(body: Body, pose: Pose) -> np.ndarray:
    return body.forward(pose.axis_angle, pose.transl).joints[0]


# ---------------------------------------------------------- BVH files written from known poses
def _source_poses(n: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """`n` real poses, turned about the vertical and moved off the origin (a take's placement)."""
    named = load_real_poses()
    picks = [named[i][1] for i in np.linspace(0, len(named) - 1, n).astype(int)]
    aa = np.stack([p.axis_angle for p in picks]).copy()
    transl = np.stack([p.transl for p in picks]).copy()
    for k in range(n):
        R = _yaw(0.7 + 0.9 * k)
        aa[k, 0] = matrix_to_axis_angle(R @ axis_angle_to_matrix(aa[k, 0]))
        transl[k] += [0.4 - 0.3 * k, 0.02 * k, -0.6 + 0.5 * k]
    return aa, transl


def _named_bvh(body, aa, transl, names: dict[str, str], path: Path, *, unit=0.01, z_up=False):
    """A BVH of `aa`, `transl` on our skeleton with bones renamed by `names` {smpl_joint: bone},
    in units of `unit` metres, Y up (or Z up, as Blender writes)."""
    rig = smpl_rig(body)
    P = np.array(smpl_pose_world(aa, transl, body))
    if z_up:
        rest, P = gnochi_to_blender(rig.rest, unit=unit), gnochi_to_blender(P, unit=unit)
        tails = None
    else:
        rest = np.array(rig.rest)
        rest[:, :3, 3] /= unit
        P[..., :3, 3] /= unit
        tails = np.array(rig.tails) / unit
    renamed = Rig([names[n] for n in rig.names], rig.parents, rest, tails=tails)
    return write_bvh(path, bvh_from_pose(renamed, P, frame_time=1 / 30))


MIXAMO_NAMES = {j: "mixamorig:" + PRESETS["mixamo"][j][0] for j in JOINT_NAMES}
MPFB_NAMES = {j: PRESETS["mpfb"][j][0] for j in JOINT_NAMES}


# --------------------------------------------------------------------------- the library
def test_cmu_take_imports_every_frame(take, take_poses, body):
    poses, info = take_poses
    assert info["preset"] == "cmu"
    assert info["num_frames"] == TAKE_FRAMES and info["frames"] == list(range(TAKE_FRAMES))
    assert info["frame_time"] == pytest.approx(1 / 120, rel=1e-3)
    assert 0.02 < info["scale"] < 0.1  # CMU units are about 0.056 m
    assert len(poses) == TAKE_FRAMES and all(p.body == "open" for p in poses)
    # a dance step: the frames differ, and each is a person standing about on the floor
    assert min(_rotdiff(a.axis_angle, b.axis_angle) for a, b in zip(poses, poses[1:])) > 0.01
    for p in poses:
        out = body.forward(p.axis_angle, p.transl)
        assert -0.05 < out.vertices[:, 1].min() < 0.15
        height = out.vertices[:, 1].max() - out.vertices[:, 1].min()
        assert 1.0 < height < 2.2
        assert 0.4 < out.joints[0, 1] < 1.2  # the pelvis is at hip height
    # the same file through the two-person importer's function gives the same poses
    aa, transl, info2 = import_bvh(take, body)
    assert info2["preset"] == "cmu"
    for k, p in enumerate(poses):
        assert _same_pose(p, Pose(aa[k], transl[k]), 1e-12)


def test_frame_subset_equals_those_frames_of_the_full_import(take, take_poses, body):
    full, _ = take_poses
    some, info = import_bvh_poses(take, body, frames=[4, 1])
    assert info["frames"] == [4, 1] and info["num_frames"] == TAKE_FRAMES
    assert _same_pose(some[0], full[4], 1e-9) and _same_pose(some[1], full[1], 1e-9)
    one, info = import_bvh_poses(take, body, frames=3)
    assert len(one) == 1 and _same_pose(one[0], full[3], 1e-9)


def test_select_frames_checks_the_range():
    np.testing.assert_array_equal(select_frames(None, 4), [0, 1, 2, 3])
    np.testing.assert_array_equal(select_frames(2, 4), [2])
    np.testing.assert_array_equal(select_frames([3, 0], 4), [3, 0])
    for bad in (4, -1, [0, 9]):
        with pytest.raises(ValueError) as e:
            select_frames(bad, 4, "take.bvh", "--frames")
        msg = str(e.value)
        assert msg.startswith("take.bvh: --frames") and "0-3" in msg and "4 frames" in msg
    with pytest.raises(ValueError, match="valid frames are 0 "):
        select_frames(1, 1, "one.bvh")
    with pytest.raises(ValueError, match="whole frame numbers"):
        select_frames([0.5], 4)
    with pytest.raises(ValueError, match="selects no frames"):
        select_frames(np.array([], dtype=np.int64), 4)


def test_frame_names_pad_to_the_take_length():
    assert frame_names("05_03", range(6), 6) == [f"05_03_f{k}" for k in range(6)]
    assert frame_names("walk", [0, 12, 3999], 4000) == ["walk_f0000", "walk_f0012", "walk_f3999"]
    names = frame_names("t", range(120), 120)
    assert sorted(names) == names and len(set(names)) == 120
    assert frame_names("one", [0], 1) == ["one_f0"]


def test_heading_angle_reads_the_yaw():
    ts = np.linspace(-3.0, 3.0, 13)
    np.testing.assert_allclose(heading_angle(np.stack([_yaw(t) for t in ts])), ts, atol=1e-12)
    # a pitched (bending forward) or rolled pelvis keeps its heading
    pitch = axis_angle_to_matrix(np.array([0.6, 0.0, 0.0]))
    roll = axis_angle_to_matrix(np.array([0.0, 0.0, 0.4]))
    for t in ts:
        assert heading_angle(_yaw(t) @ pitch) == pytest.approx(t, abs=1e-9)
        assert heading_angle(_yaw(t) @ roll) == pytest.approx(t, abs=1e-9)


def test_normalize_pose_faces_z_at_the_origin_on_the_floor(take_poses, body):
    poses, _ = take_poses
    headings = [float(heading_angle(axis_angle_to_matrix(p.axis_angle[0]))) for p in poses]
    assert max(abs(h) for h in headings) > 1.0  # the take really is turned away from +Z
    for p, h in zip(poses, headings):
        q = normalize_pose(p, body)
        R0, R1 = axis_angle_to_matrix(p.axis_angle[0]), axis_angle_to_matrix(q.axis_angle[0])
        assert abs(heading_angle(R1)) < 1e-9
        # only a turn about the vertical was taken off the root: pitch and roll are kept
        np.testing.assert_allclose(R1 @ R0.T, _yaw(-h), atol=1e-9)
        np.testing.assert_allclose(q.axis_angle[1:], p.axis_angle[1:], atol=0)
        assert abs(_lowest(body, q)) < 1e-9
        assert np.abs(_pelvis(body, q)[[0, 2]]).max() < 1e-9
        # the body itself is unchanged: joint-to-joint distances are the same
        ja = body.forward(p.axis_angle, p.transl).joints
        jb = body.forward(q.axis_angle, q.transl).joints
        da = np.linalg.norm(ja[:, None] - ja[None], axis=-1)
        db = np.linalg.norm(jb[:, None] - jb[None], axis=-1)
        np.testing.assert_allclose(da, db, atol=1e-9)


def test_at_origin_import_is_the_normalized_take(take, take_poses, body):
    poses, _ = take_poses
    norm, _ = import_bvh_poses(take, body, at_origin=True, frames=[0, 5])
    assert _same_pose(norm[0], normalize_pose(poses[0], body), 1e-12)
    assert _same_pose(norm[1], normalize_pose(poses[5], body), 1e-12)


@pytest.mark.parametrize(
    "style, names, preset",
    [
        ("mixamo", MIXAMO_NAMES, "mixamo"),
        (
            "mixamo1",
            {j: b.replace("mixamorig:", "mixamorig1:") for j, b in MIXAMO_NAMES.items()},
            "mixamo",
        ),
        ("mpfb", MPFB_NAMES, "mpfb"),
    ],
)
def test_named_rig_bvh_imports_to_the_pose_it_was_made_from(body, tmp_path, style, names, preset):
    aa, transl = _source_poses()
    path = _named_bvh(body, aa, transl, names, tmp_path / f"{style}.bvh")
    text = path.read_text()
    assert f"ROOT {names['pelvis']}" in text and f"JOINT {names['left_elbow']}" in text
    poses, info = import_bvh_poses(path, body)
    assert info["preset"] == preset and info["num_frames"] == 3
    assert info["mapping"]["left_elbow"] == names["left_elbow"]
    for k, p in enumerate(poses):
        assert _rotdiff(p.axis_angle, aa[k]) < 1e-6
        assert np.abs(p.transl - transl[k]).max() < 1e-5  # metres, from a file in centimetres


def test_bone_map_detection_is_the_shared_one(take, body, tmp_path):
    """The import picks the preset `detect_bone_map` picks on the file's bone names (the one
    ``gnochi pairs import-bvh`` uses)."""
    from gnochi_core.io.bvh import bvh_to_rig, read_bvh

    aa, transl = _source_poses(1)
    mix = _named_bvh(body, aa, transl, MIXAMO_NAMES, tmp_path / "m.bvh")
    for path in (take, mix):
        rig, _ = bvh_to_rig(read_bvh(path))
        preset, mapping = detect_bone_map(rig.names, rig.parent_names())
        _, _, info = import_bvh(path, body, frames=[0])
        assert info["preset"] == preset
        assert {j: info["mapping"][j] for j in mapping} == mapping


# --------------------------------------------------------------------- gnochi pose import-bvh
@pytest.fixture(scope="module")
def imported_all(take, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("import_all")
    rc, stdout = _cli_quiet(["pose", "import-bvh", take, "--out", out, "--json"])
    assert rc == 0
    return out, json.loads(stdout)


def test_cli_import_bvh_writes_every_frame(imported_all, take_poses):
    out, r = imported_all
    names = [f"{TAKE}_f{k}.json" for k in range(TAKE_FRAMES)]
    assert sorted(p.name for p in out.iterdir()) == names
    assert r["files"] == names and r["frames"] == list(range(TAKE_FRAMES))
    assert r["preset"] == "cmu" and r["num_frames"] == TAKE_FRAMES and r["at_origin"] is False
    poses, _ = take_poses
    for name, p in zip(names, poses):
        obj = json.loads((out / name).read_text())
        assert obj["format"] == "gnochi-pose/1" and obj["body"] == "open"
        assert _same_pose(read_pose(out / name), p, 1e-9)


def test_cli_import_bvh_frame_range(take, take_poses, tmp_path, capsys):
    poses, _ = take_poses
    rc, out, err = _cli(["pose", "import-bvh", take, "--out", tmp_path, "--frames", "2-4"], capsys)
    assert rc == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"{TAKE}_f{k}.json" for k in (2, 3, 4)]
    assert "3 poses" in out and "frames 2-4" in out and "cmu" in out
    for k in (2, 3, 4):
        assert _same_pose(read_pose(tmp_path / f"{TAKE}_f{k}.json"), poses[k], 1e-9)
    rc, out, err = _cli(
        ["pose", "import-bvh", take, "--out", tmp_path / "one", "--frames", "5", "--json"], capsys
    )
    assert rc == 0, err
    assert json.loads(out)["files"] == [f"{TAKE}_f5.json"]
    assert [p.name for p in (tmp_path / "one").iterdir()] == [f"{TAKE}_f5.json"]


def test_cli_import_bvh_refuses_to_overwrite(take, tmp_path, capsys):
    rc, _, err = _cli(["pose", "import-bvh", take, "--out", tmp_path, "--frames", "0-2"], capsys)
    assert rc == 0, err
    (tmp_path / f"{TAKE}_f1.json").write_text('{"edited": "by hand"}\n')
    before = {p.name: _sha(p) for p in tmp_path.iterdir()}
    # frames 0-5 clash on f0-f2: nothing is written, not even the new f3-f5
    rc, out, err = _cli(["pose", "import-bvh", take, "--out", tmp_path], capsys)
    assert rc == 2 and out == ""
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert str(tmp_path) in err and f"{TAKE}_f0.json" in err and "--overwrite" in err
    assert {p.name: _sha(p) for p in tmp_path.iterdir()} == before


def test_cli_import_bvh_overwrite_replaces(take, take_poses, tmp_path, capsys):
    poses, _ = take_poses
    assert _cli(["pose", "import-bvh", take, "--out", tmp_path, "--frames", "0-1"], capsys)[0] == 0
    (tmp_path / f"{TAKE}_f1.json").write_text('{"edited": "by hand"}\n')
    keep = tmp_path / "notes.txt"
    keep.write_text("not a pose")
    rc, _, err = _cli(["pose", "import-bvh", take, "--out", tmp_path, "--overwrite"], capsys)
    assert rc == 0, err
    for k in range(TAKE_FRAMES):
        assert _same_pose(read_pose(tmp_path / f"{TAKE}_f{k}.json"), poses[k], 1e-9)
    assert keep.read_text() == "not a pose"


def test_cli_import_bvh_at_origin(take, body, tmp_path, capsys):
    rc, out, err = _cli(
        ["pose", "import-bvh", take, "--out", tmp_path, "--at-origin", "--json"], capsys
    )
    assert rc == 0, err
    assert json.loads(out)["at_origin"] is True
    for k in range(TAKE_FRAMES):
        p = read_pose(tmp_path / f"{TAKE}_f{k}.json")
        assert abs(float(heading_angle(axis_angle_to_matrix(p.axis_angle[0])))) < 1e-6
        assert abs(_lowest(body, p)) < 1e-6
        assert np.abs(_pelvis(body, p)[[0, 2]]).max() < 1e-6


def test_cli_import_bvh_mixamo_scale_up_and_body(body, tmp_path, capsys):
    aa, transl = _source_poses(2)
    mix = _named_bvh(body, aa, transl, MIXAMO_NAMES, tmp_path / "mix.bvh")
    rc, out, err = _cli(["pose", "import-bvh", mix, "--out", tmp_path / "a", "--json"], capsys)
    assert rc == 0, err
    r = json.loads(out)
    assert r["preset"] == "mixamo" and r["files"] == ["mix_f0.json", "mix_f1.json"]
    for k in range(2):
        p = read_pose(tmp_path / "a" / f"mix_f{k}.json")
        assert _rotdiff(p.axis_angle, aa[k]) < 1e-6 and np.abs(p.transl - transl[k]).max() < 1e-5
    # the file's true unit, and the body given as a file, give the same poses
    open_npz = REPO / "gnochi_core" / "assets" / "open_body.npz"
    argv = ["pose", "import-bvh", mix, "--out", tmp_path / "b", "--scale", "0.01"]
    assert _cli(argv + ["--body", open_npz], capsys)[0] == 0
    for k in range(2):
        q = read_pose(tmp_path / "b" / f"mix_f{k}.json")
        assert q.body == "open"
        assert _same_pose(q, read_pose(tmp_path / "a" / f"mix_f{k}.json"), 1e-6)
    # a Z-up file (as Blender writes) reads right with --up z
    zup = _named_bvh(body, aa, transl, MIXAMO_NAMES, tmp_path / "zup.bvh", z_up=True)
    assert _cli(["pose", "import-bvh", zup, "--out", tmp_path / "z", "--up", "z"], capsys)[0] == 0
    for k in range(2):
        pz = read_pose(tmp_path / "z" / f"zup_f{k}.json")
        assert _rotdiff(pz.axis_angle, aa[k]) < 1e-6 and np.abs(pz.transl - transl[k]).max() < 1e-5


def _zup_refusal(body, tmp_path, capsys) -> tuple[Path, int, str, str]:
    aa, transl = _source_poses(1)
    zup = _named_bvh(body, aa, transl, MIXAMO_NAMES, tmp_path / "zup.bvh", z_up=True)
    out = tmp_path / "out"
    return (zup, *_cli(["pose", "import-bvh", zup, "--out", out], capsys))


def test_cli_import_bvh_z_up_file_without_up_z_is_refused(body, tmp_path, capsys):
    _, rc, out, err = _zup_refusal(body, tmp_path, capsys)
    assert rc == 2 and out == "" and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and "not upright" in err and "up" in err
    assert not (tmp_path / "out").exists()


def test_cli_import_bvh_z_up_refusal_names_the_file_and_flag(body, tmp_path, capsys):
    zup, rc, _, err = _zup_refusal(body, tmp_path, capsys)
    assert rc == 2 and str(zup) in err and "--up z" in err


# ------------------------------------------------------------ gnochi generate --pose TAKE.bvh
@pytest.fixture(scope="module")
def generated_frame(take, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("gen_frame") / "out"
    rc, _ = _cli_quiet(
        ["generate", "--pose", take, "--frame", 3, "--samples", 2, "--seed", 0, "--out", out]
    )
    assert rc == 0
    return out


def test_generate_bvh_frame_layout(generated_frame, imported_all, body):
    out = generated_frame
    assert sorted(p.name for p in out.iterdir()) == ["frame_0003", "summary.json"]
    d = out / "frame_0003"
    assert sorted(p.name for p in d.iterdir()) == sorted(
        ["conditioning.json", "summary.json", "sheet.png"]
        + [f"sample_{i:03d}{e}" for i in range(2) for e in (".json", ".glb")]
    )
    top = json.loads((out / "summary.json").read_text())
    assert [f["frame"] for f in top["frames"]] == [3]
    assert top["bvh"]["preset"] == "cmu" and top["bvh"]["num_frames"] == TAKE_FRAMES
    assert top["frames"][0]["out"] == str(d)
    assert json.loads((d / "summary.json").read_text())["frame"] == 3
    # the conditioning pose is what `gnochi pose import-bvh` writes for that frame
    cond = read_pose(d / "conditioning.json")
    assert _same_pose(cond, read_pose(imported_all[0] / f"{TAKE}_f3.json"), 1e-9)
    samples = top["frames"][0]["samples"]
    assert len(samples) == 2
    for i, s in enumerate(samples):
        r = read_pose(d / f"sample_{i:03d}.json")
        pair = Pair(cond, r, "open")  # a reaction and its conditioning make a pair on one body
        assert not _same_pose(pair.a, pair.b, 1e-3)
        # the reaction stands next to the conditioning pose, where the take put it
        assert np.linalg.norm(_pelvis(body, r) - _pelvis(body, cond)) < 2.0
        assert s["min_distance_m"] < 0.5 and np.isfinite(s["inter_cm3"]) and s["inter_cm3"] >= 0
        assert (d / f"sample_{i:03d}.glb").read_bytes()[:4] == b"glTF"
    assert (d / "sheet.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_generate_bvh_refuses_to_overwrite(take, generated_frame, capsys):
    before = {p: _sha(p) for p in generated_frame.rglob("*") if p.is_file()}
    argv = ["generate", "--pose", take, "--frame", 3, "--samples", 2, "--out", generated_frame]
    rc, _, err = _cli(argv, capsys)
    assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "--overwrite" in err and str(generated_frame) in err
    assert {p: _sha(p) for p in generated_frame.rglob("*") if p.is_file()} == before


def test_generate_bvh_frames_range(take, imported_all, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["generate", "--pose", take, "--frames", "1-2", "--samples", 2, "--out", out, "--json"]
    rc, stdout, err = _cli(argv, capsys)
    assert rc == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["frame_0001", "frame_0002", "summary.json"]
    r = json.loads(stdout)
    assert [f["frame"] for f in r["frames"]] == [1, 2]
    assert json.loads((out / "summary.json").read_text())["frames"] == r["frames"]
    conds = []
    for k in (1, 2):
        d = out / f"frame_{k:04d}"
        conds.append(read_pose(d / "conditioning.json"))
        assert _same_pose(conds[-1], read_pose(imported_all[0] / f"{TAKE}_f{k}.json"), 1e-9)
        for i in range(2):
            assert read_pose(d / f"sample_{i:03d}.json").body == "open"
    assert not _same_pose(conds[0], conds[1], 1e-3)
    # one seed for every frame: the same latents
    z1 = [s["z"] for s in r["frames"][0]["samples"]]
    z2 = [s["z"] for s in r["frames"][1]["samples"]]
    np.testing.assert_array_equal(z1, z2)


def test_generate_multi_frame_take_needs_a_frame(take, tmp_path, capsys):
    out = tmp_path / "out"
    rc, _, err = _cli(["generate", "--pose", take, "--samples", 2, "--out", out], capsys)
    assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert str(take) in err and "--frame" in err and "0-5" in err
    assert not out.exists()


def test_generate_one_frame_take_uses_frame_0(take, take_poses, tmp_path, capsys):
    lines = take.read_text().splitlines()
    at = next(i for i, s in enumerate(lines) if s.startswith("Frames:"))
    one = tmp_path / "single.bvh"
    one.write_text("\n".join(lines[:at] + ["Frames: 1", lines[at + 1], lines[at + 2]]) + "\n")
    out = tmp_path / "out"
    rc, _, err = _cli(["generate", "--pose", one, "--samples", 2, "--out", out], capsys)
    assert rc == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["frame_0000", "summary.json"]
    top = json.loads((out / "summary.json").read_text())
    assert [f["frame"] for f in top["frames"]] == [0] and top["bvh"]["num_frames"] == 1
    cond = read_pose(out / "frame_0000" / "conditioning.json")
    assert _same_pose(cond, take_poses[0][0], 1e-9)


def test_generate_named_pose_keeps_the_flat_layout(tmp_path, capsys):
    out = tmp_path / "out"
    rc, stdout, err = _cli(
        ["generate", "--pose", "hug_open", "--samples", 2, "--out", out, "--json"], capsys
    )
    assert rc == 0, err
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(
        ["summary.json", "sheet.png"]
        + [f"sample_{i:03d}{e}" for i in range(2) for e in (".json", ".glb")]
    )
    r = json.loads(stdout)
    assert "frames" not in r and len(r["samples"]) == 2
    assert read_pose(out / "sample_001.json").body == "open"
    rc, _, err = _cli(
        ["generate", "--pose", "hug_open", "--frame", 1, "--out", tmp_path / "x"], capsys
    )
    assert rc == 2 and "--frame" in err and "hug_open" in err and "Traceback" not in err


# ------------------------------------------------------------------------------ bad input
def _bad_files(take: Path, tmp: Path) -> dict[str, tuple[Path, list[str]]]:
    """{case: (file, words its error message must hold)}."""
    text = take.read_text()
    lines = text.splitlines()
    at = next(i for i, s in enumerate(lines) if s.startswith("Frames:"))
    cases = {}
    p = tmp / "odd_skeleton.bvh"  # no Hips and no LeftUpLeg: no preset fits
    p.write_text(text.replace("Hips", "Pelvis").replace("LeftUpLeg", "Lthigh"))
    cases["no_skeleton"] = (
        p,
        ["no recognisable human skeleton", "'Hips'", "'LeftUpLeg'", "mixamo"],
    )
    p = tmp / "cut_hierarchy.bvh"
    p.write_text("\n".join(lines[: at // 2]) + "\n")  # stops inside the hierarchy
    cases["truncated_hierarchy"] = (p, ["ends early", "truncated"])
    p = tmp / "cut_motion.bvh"  # 'Frames: 6' but only 3 frame lines, the last one cut short
    p.write_text("\n".join(lines[: at + 4] + [lines[at + 5][:60]]) + "\n")
    cases["truncated_motion"] = (p, ["truncated"])
    p = tmp / "no_frames.bvh"
    p.write_text("\n".join(lines[:at] + ["Frames: 0", lines[at + 1]]) + "\n")
    cases["zero_frames"] = (p, ["no motion frames", "Frames: 0"])
    cases["missing"] = (tmp / "missing.bvh", ["not found"])
    p = tmp / "pose.json"
    p.write_text('{"format": "gnochi-pose/1"}\n')
    cases["not_bvh_name"] = (p, ["expected a .bvh file"])
    p = tmp / "notes.bvh"
    p.write_text("just some notes\n")
    cases["not_bvh_text"] = (p, ["line 1", "HIERARCHY"])
    return cases


BAD_CASES = [
    "no_skeleton",
    "truncated_hierarchy",
    "truncated_motion",
    "zero_frames",
    "missing",
    "not_bvh_name",
    "not_bvh_text",
]


def _assert_user_error(rc, out, err, words):
    assert rc == 2
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for w in words:
        assert w in lines[0], (w, lines[0])


@pytest.mark.parametrize("case", BAD_CASES)
@pytest.mark.parametrize("verb", ["import-bvh", "generate"])
def test_bad_bvh_exits_2_with_one_line(take, tmp_path, capsys, verb, case):
    path, words = _bad_files(take, tmp_path)[case]
    out = tmp_path / "out"
    if verb == "import-bvh":
        argv = ["pose", "import-bvh", path, "--out", out]
    else:
        argv = ["generate", "--pose", path, "--frame", 0, "--samples", 2, "--out", out]
        if case == "missing":
            words = ["--pose", *words]
        if case == "not_bvh_name":  # for generate, a file not named .bvh is a pose file
            words = ["--pose", "not a .bvh file", "--frame"]
    rc, stdout, err = _cli(argv, capsys)
    _assert_user_error(rc, stdout, err, [str(path), *words])
    assert not out.exists()


@pytest.mark.parametrize(
    "argv, words",
    [
        (["pose", "import-bvh", "{take}", "--frames", "3-9"], ["--frames 6", "0-5", "{take}"]),
        (["pose", "import-bvh", "{take}", "--frames", "5-3"], ["--frames 5-3", "A <= B"]),
        (["pose", "import-bvh", "{take}", "--frames", "x"], ["--frames", "'x'"]),
        (["pose", "import-bvh", "{take}", "--scale", "-1"], ["--scale", "'-1'"]),
        (["generate", "--pose", "{take}", "--frame", "6", "--samples", "2"], ["--frame 6", "0-5"]),
        (
            ["generate", "--pose", "{take}", "--frame", "-1", "--samples", "2"],
            ["--frame -1", "0-5"],
        ),
        (
            ["generate", "--pose", "{take}", "--frames", "4-7", "--samples", "2"],
            ["--frames 6", "0-5"],
        ),
    ],
)
def test_bad_frames_and_flags_exit_2(take, tmp_path, capsys, argv, words):
    out = tmp_path / "out"
    argv = [a.format(take=take) for a in argv] + ["--out", str(out)]
    rc, stdout, err = _cli(argv, capsys)
    _assert_user_error(rc, stdout, err, [w.format(take=take) for w in words])
    assert not out.exists()


def test_console_entry_point_error_has_no_traceback(tmp_path):
    missing = tmp_path / "gone.bvh"
    proc = subprocess.run(
        [sys.executable, "-m", "gnochi_core.cli.main", "pose", "import-bvh", str(missing)]
        + ["--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert proc.stderr.strip().splitlines() == [
        f"gnochi pose: error: {missing}: BVH file not found"
    ]


# -------------------------------------------------------------------- the shipped real set
@pytest.fixture(scope="module")
def real_poses():
    return load_real_poses()


def test_real_pose_set_matches_its_manifest(real_poses):
    names = [n for n, _ in real_poses]
    assert len(real_poses) == 168 and names == real_pose_names()
    m = real_pose_manifest()
    assert m["count"] == 168 and m["body"] == "open"
    assert [e["name"] for e in m["poses"]] == names
    assert sorted(p.stem for p in REAL_POSES_DIR.glob("*.json") if p.stem != "manifest") == sorted(
        names
    )
    for e in m["poses"]:
        subject, take_no, frame = e["name"].replace("_f", "_").split("_")
        assert e["subject"] == int(subject) and e["take"] == f"{subject}_{take_no}"
        assert e["frame"] == int(frame) and 0 <= e["frame"] < 6
        assert e["description"].strip()
        assert e["subject"] not in HELD_OUT_SUBJECTS and not 18 <= e["subject"] <= 23
    takes = {e["take"] for e in m["poses"]}
    assert len(takes) == 28 and len({e["subject"] for e in m["poses"]}) == 12
    for t in takes:
        assert sorted(e["frame"] for e in m["poses"] if e["take"] == t) == list(range(6))
    assert "mocap.cs.cmu.edu" in m["source"]["acknowledgment"]
    assert "NSF EIA-0196217" in m["source"]["acknowledgment"]
    assert "CMU" in m["source"]["database"]
    # every take is one of the shared snippets it was made from
    assert takes <= {p.stem for p in CMU_DIR.glob("*.bvh")}


def test_real_poses_stand_at_the_origin_facing_z(real_poses, body):
    hip_yaw = []
    for name, p in real_poses:
        assert p.body == "open", name
        out = body.forward(p.axis_angle, p.transl)
        assert abs(float(out.vertices[:, 1].min())) < 0.01, name  # on the floor
        assert np.abs(out.joints[0, [0, 2]]).max() < 0.01, name  # pelvis above the origin
        assert 0.2 < out.joints[0, 1] < 1.2, name
        R0 = axis_angle_to_matrix(p.axis_angle[0])
        assert abs(float(heading_angle(R0))) < 1e-3, name  # facing +Z
        # the same seen from the body: the right-to-left hip axis points along +X
        d = out.joints[JOINT_INDEX["left_hip"]] - out.joints[JOINT_INDEX["right_hip"]]
        hip_yaw.append(np.degrees(np.arctan2(-d[2], d[0])))
    assert np.abs(hip_yaw).max() < 25.0 and np.median(np.abs(hip_yaw)) < 5.0


def test_real_poses_are_the_import_of_the_shared_takes(real_poses, body):
    shipped = dict(real_poses)
    for t in (TAKE, "144_27"):
        path = CMU_DIR / f"{t}.bvh"
        assert path.is_file(), f"{path} is missing from the shared CMU snippets"
        poses, info = import_bvh_poses(path, body, at_origin=True)
        assert info["preset"] == "cmu"
        for k, p in enumerate(poses):
            q = shipped[f"{t}_f{k}"]
            assert _rotdiff(p.axis_angle, q.axis_angle) < 1e-5
            assert np.abs(p.transl - q.transl).max() < 1e-5


def _make_real_poses():
    spec = importlib.util.spec_from_file_location(
        "make_real_poses", REPO / "scripts" / "make_real_poses.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_make_real_poses_reproduces_the_shipped_files(take, tmp_path, capsys):
    src, out = tmp_path / "src", tmp_path / "out"
    src.mkdir()
    shutil.copy(take, src / take.name)
    shutil.copy(CMU_DIR / "README.md", src / "README.md")
    assert _make_real_poses().main(["--src", str(src), "--out", str(out)]) == 0
    assert "wrote 6 poses" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [f"{TAKE}_f{k}.json" for k in range(6)] + ["manifest.json"]
    )
    for k in range(6):
        name = f"{TAKE}_f{k}.json"
        assert (out / name).read_bytes() == (REAL_POSES_DIR / name).read_bytes(), name
    mine, shipped = json.loads((out / "manifest.json").read_text()), real_pose_manifest()
    assert mine["source"] == shipped["source"] and mine["count"] == 6
    assert mine["poses"] == [e for e in shipped["poses"] if e["take"] == TAKE]


def test_make_real_poses_refuses_subjects_18_to_23(take, tmp_path):
    src, out = tmp_path / "src", tmp_path / "out"
    src.mkdir()
    shutil.copy(take, src / take.name)
    shutil.copy(take, src / "20_01.bvh")
    with pytest.raises(SystemExit) as e:
        _make_real_poses().main(["--src", str(src), "--out", str(out)])
    assert "18-23" in str(e.value) and "20_01.bvh" in str(e.value)
    assert not out.exists()


def test_load_real_poses_refuses_held_out_subjects(tmp_path):
    for p in list(REAL_POSES_DIR.glob("05_03_f*.json")):
        shutil.copy(p, tmp_path / p.name)
    assert [n for n, _ in load_real_poses(tmp_path)] == [f"05_03_f{k}" for k in range(6)]
    shutil.copy(REAL_POSES_DIR / "05_03_f0.json", tmp_path / "19_02_f0.json")
    with pytest.raises(ValueError, match="18-23"):
        load_real_poses(tmp_path)
    with pytest.raises(ValueError, match="no real poses"):
        load_real_poses(tmp_path / "empty")
