"""Bad input a user can give: each case exits 2 with one line naming the file or flag, shows no
traceback and leaves every input as it was (`cli_case.run_gnochi`); limits refuse before they
allocate; the numpy-only install says which extra a verb needs, or estimates (`check`)."""

from __future__ import annotations

import io
import json
import os
import pickle
import time
from pathlib import Path

import numpy as np
import pytest
from cli_case import REPO, run_gnochi
from numpy_only import run_numpy_only

WEIGHTS = REPO / "gnochi_core" / "assets" / "weights"
BIG = "9" * 400  # a 400-digit integer

# A valid three-joint take; FRAMES is replaced by each case.
BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Chest
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 10 0
    }
  }
}
MOTION
Frames: FRAMES
Frame Time: 0.0333333
0 90 0 0 0 0 0 0 0
0 90 0 0 10 0 0 5 0
"""


def _pair_obj():
    from gnochi_core.io.examples import resolve_pose

    aa = np.asarray(resolve_pose("hug_open").axis_angle)
    bb = aa.copy()
    bb[0] = [0, np.pi, 0]
    return {
        "format": "gnochi-pair/1",
        "body": "open",
        "a": {"axis_angle": aa.tolist(), "transl": [0, 0, 0]},
        "b": {"axis_angle": bb.tolist(), "transl": [0, 0, 0.35]},
    }


@pytest.fixture
def pair(tmp_path) -> Path:
    p = tmp_path / "pair.json"
    p.write_text(json.dumps(_pair_obj()))
    return p


def _truncate(src: Path, dst: Path, keep: float = 0.5) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * keep)])
    return dst


def _one_line(r) -> str:
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    return lines[0]


# ------------------------------------------------------------------- not a regular file
def test_fifo_pair_is_not_a_regular_file(tmp_path):
    fifo = tmp_path / "pair.json"
    os.mkfifo(fifo)
    r = run_gnochi(["check", "--pair", fifo], inputs=[fifo], timeout=60)
    r.assert_user_error(names=[fifo, "FIFO"])
    assert "not found" not in r.stderr and "not a regular file" in _one_line(r)


@pytest.mark.parametrize("kind", ["dev_zero", "fifo", "folder"])
def test_bvh_input_that_is_no_file(tmp_path, kind):
    if kind == "dev_zero":
        path = Path("/dev/zero")
    elif kind == "fifo":
        path = tmp_path / "take.bvh"
        os.mkfifo(path)
    else:
        path = tmp_path / "take.bvh"
        path.mkdir()
    out = tmp_path / "poses"
    r = run_gnochi(["pose", "import-bvh", path, "--out", out], inputs=[path], timeout=60)
    word = {"dev_zero": "device", "fifo": "FIFO", "folder": "folder"}[kind]
    r.assert_user_error(names=[path, word])
    assert "not found" not in r.stderr and not out.exists()


def test_smpl_path_that_is_a_folder(tmp_path, pair):
    folder = tmp_path / "smpl_models"
    folder.mkdir()
    r = run_gnochi(
        ["check", "--pair", pair, "--body", "smpl"],
        inputs=[pair],
        env={"GNOCHI_SMPL_PATH": str(folder)},
    )
    r.assert_user_error(names=[folder, "GNOCHI_SMPL_PATH", "folder"])
    assert "does not exist" not in r.stderr


# ------------------------------------------------------------------ flags name themselves
@pytest.mark.parametrize(
    "args, flag",
    [
        (["pose", "import-bvh", "{bvh}", "--out", "{out}", "--scale", "abc"], "--scale"),
        (["pose", "import-bvh", "{bvh}", "--out", "{out}", "--scale", "-2"], "--scale"),
        (["pose", "import-bvh", "{bvh}", "--out", "{out}", "--frames", f"0-{BIG}"], "--frames"),
        (["check", "--pair", "{pair}", "--voxel", "abc"], "--voxel"),
        (["check", "--pair", "{pair}", "--voxel", "1e999"], "--voxel"),
        (["dataset", "build", "--out", "{out}", "--workers", BIG], "--workers"),
        (["dataset", "show", "{out}", "--index", BIG, "--png", "{out}/x.png"], "--index"),
    ],
)
def test_bad_flag_values_name_the_flag(tmp_path, pair, args, flag):
    bvh = tmp_path / "take.bvh"
    bvh.write_text(BVH.replace("FRAMES", "2"))
    out = tmp_path / "out"
    subst = {"{bvh}": str(bvh), "{out}": str(out), "{pair}": str(pair)}
    argv = [subst.get(a, a.replace("{out}", str(out))) for a in args]
    r = run_gnochi(argv, inputs=[bvh, pair], timeout=60)
    r.assert_user_error(names=[flag])
    assert BIG not in r.stderr and not out.exists()


# ------------------------------------------------------------------ damaged archives
def test_truncated_weights_name_the_file(tmp_path):
    w = tmp_path / "W"
    w.mkdir()
    cvae = _truncate(WEIGHTS / "cvae.npz", w / "cvae.npz")
    out = tmp_path / "out"
    r = run_gnochi(
        ["generate", "--pose", "hug_open", "--samples", "1", "--weights", w, "--out", out],
        inputs=[cvae],
    )
    r.assert_user_error(names=[cvae, "re-create"])
    assert "truncated or damaged" in _one_line(r)


def test_truncated_dataset_shard_names_the_file(tmp_path):
    from gnochi_core.io.dataset_folder import write_manifest, write_shard

    d = tmp_path / "data"
    d.mkdir()
    n = 2
    arrays = {
        "a_axis_angle": np.zeros((n, 24, 3)),
        "a_transl": np.zeros((n, 3)),
        "b_axis_angle": np.zeros((n, 24, 3)),
        "b_transl": np.zeros((n, 3)),
        "group": np.zeros(n, np.int32),
        "variant": np.zeros(n, np.int32),
        "inter_cm3": np.zeros(n),
        "min_distance_m": np.zeros(n),
    }
    entry = write_shard(d / "shard-00000.npz", arrays)
    write_manifest(d, {"groups": {"g": {"split": "train"}}, "shards": [entry], "body": "open"})
    shard = _truncate(d / "shard-00000.npz", d / "shard-00000.npz", 0.6)
    r = run_gnochi(["dataset", "show", d, "--index", "0", "--png", tmp_path / "x.png"], inputs=[d])
    r.assert_user_error(names=[shard, "dataset build", "re-create"])
    assert not (tmp_path / "x.png").exists()


def test_dataset_show_never_writes_over_a_shard_or_an_existing_file(tmp_path):
    from gnochi_core.io.dataset_folder import write_manifest, write_shard

    d = tmp_path / "D"
    d.mkdir()
    n = 1
    arrays = {
        "a_axis_angle": np.zeros((n, 24, 3)),
        "a_transl": np.zeros((n, 3)),
        "b_axis_angle": np.zeros((n, 24, 3)),
        "b_transl": np.array([[0.0, 0.0, 0.6]]),
        "group": np.zeros(n, np.int32),
        "variant": np.zeros(n, np.int32),
        "inter_cm3": np.zeros(n),
        "min_distance_m": np.zeros(n),
    }
    entry = write_shard(d / "shard-00000.npz", arrays)
    write_manifest(d, {"groups": {"g": {"split": "train"}}, "shards": [entry], "body": "open"})
    old = tmp_path / "old.png"
    old.write_bytes(b"an earlier picture")
    r = run_gnochi(["dataset", "show", d, "--index", "0", "--png", old], inputs=[d, old])
    r.assert_user_error(names=[old, "--overwrite"])
    shard = d / "shard-00000.npz"
    for extra in ([], ["--overwrite"]):
        r = run_gnochi(
            ["dataset", "show", d, "--index", "0", "--png", tmp_path / "p.png", "--glb", shard]
            + extra,
            inputs=[d],
        )
        r.assert_user_error(names=[shard])
    assert not (tmp_path / "p.png").exists()
    r = run_gnochi(["dataset", "show", d, "--index", "0", "--png", old, "--overwrite"], inputs=[d])
    assert r.returncode == 0, r.stderr
    assert old.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("content", ["truncated", "text"])
def test_damaged_body_npz_names_the_file(tmp_path, pair, content):
    body = tmp_path / "body.npz"
    if content == "truncated":
        _truncate(REPO / "gnochi_core" / "assets" / "open_body.npz", body)
    else:
        body.write_text("not an archive")
    r = run_gnochi(["check", "--pair", pair, "--body", body], inputs=[pair, body])
    r.assert_user_error(names=[body, "re-create"])


def test_truncated_pair_npz_names_the_file(tmp_path, pair):
    from gnochi_core.io.posefile import read_pair, write_pair

    npz = write_pair(tmp_path / "pair.npz", read_pair(pair))
    _truncate(npz, npz, 0.7)
    r = run_gnochi(["check", "--pair", npz], inputs=[npz])
    r.assert_user_error(names=[npz, "re-create"])


def test_truncated_smpl_pickle_names_the_file(tmp_path, pair):
    pkl = tmp_path / "SMPL_NEUTRAL.pkl"
    pkl.write_bytes(pickle.dumps({"v_template": np.zeros((10, 3))}, protocol=2)[:40])
    r = run_gnochi(
        ["check", "--pair", pair, "--body", "smpl"],
        inputs=[pair, pkl],
        env={"GNOCHI_SMPL_PATH": str(pkl)},
    )
    r.assert_user_error(names=[pkl, "truncated"])


def test_truncated_part_sdf_names_the_file(tmp_path):
    from gnochi_core.collision.sdf.asset import load_part_sdf, part_sdf_path

    bad = _truncate(part_sdf_path(), tmp_path / "sdf.npz", 0.9)
    with pytest.raises(ValueError, match="re-create") as e:
        load_part_sdf(bad)
    assert str(bad) in str(e.value) and "truncated or damaged" in str(e.value)


# ------------------------------------------------------------------ nested too deeply
def test_bvh_hierarchy_5000_deep(tmp_path):
    deep = 5000
    head = "".join(f"JOINT j{i}\n{{\nOFFSET 0 1 0\n" for i in range(1, deep))
    text = (
        "HIERARCHY\nROOT j0\n{\nOFFSET 0 0 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
        + head
        + "}\n" * deep
        + "MOTION\nFrames: 1\nFrame Time: 0.03\n0 0 0\n"
    )
    bvh = tmp_path / "deep.bvh"
    bvh.write_text(text)
    r = run_gnochi(["pose", "import-bvh", bvh, "--out", tmp_path / "o"], inputs=[bvh])
    r.assert_user_error(names=[bvh, "deep"])
    assert "Recursion" not in r.stderr


def test_json_pair_200k_deep(tmp_path):
    p = tmp_path / "deep.json"
    p.write_text("[" * 200_000 + "]" * 200_000)
    r = run_gnochi(["check", "--pair", p], inputs=[p])
    r.assert_user_error(names=[p, "nested too deeply"])


def test_json_tables_nested_too_deeply(tmp_path):
    from gnochi_core.dataset.augment import load_noise_table
    from gnochi_core.rig.bone_maps import read_bone_map

    p = tmp_path / "deep.json"
    p.write_text("{" + '"a":{' * 100_000 + "}" * 100_001)
    for load in (read_bone_map, load_noise_table):
        with pytest.raises(ValueError, match="nested too deeply") as e:
            load(p)
        assert str(p) in str(e.value)


# ------------------------------------------------------------------ BVH frame counts
@pytest.mark.parametrize(
    "frames, words",
    [
        ("999999999999", ["1,000,000 frames"]),
        (BIG, ["1,000,000 frames"]),
        ("1000", ["declares 1000 frames, found 2 motion lines"]),
    ],
)
def test_bvh_frame_count_is_bounded(tmp_path, frames, words):
    bvh = tmp_path / "take.bvh"
    bvh.write_text(BVH.replace("FRAMES", frames))
    t0 = time.perf_counter()
    r = run_gnochi(["pose", "import-bvh", bvh, "--out", tmp_path / "o"], inputs=[bvh])
    r.assert_user_error(names=[bvh, *words])
    assert BIG not in r.stderr and time.perf_counter() - t0 < 30


def test_bvh_header_checked_before_allocating(monkeypatch):
    from gnochi_core.io import bvh as B

    def no_alloc(*a, **k):
        raise AssertionError("allocated the motion array")

    monkeypatch.setattr(B.np, "zeros", no_alloc)
    with pytest.raises(ValueError, match="declares 999 frames, found 2"):
        B.parse_bvh(BVH.replace("FRAMES", "999"), "take.bvh")


# ------------------------------------------------------------------ bounded memory
def test_check_voxel_1e4_refused_with_estimate_and_smallest_voxel(pair):
    t0 = time.perf_counter()
    r = run_gnochi(["check", "--pair", pair, "--voxel", "1e-4"], inputs=[pair], timeout=120)
    r.assert_user_error(names=["--voxel", "GB", "smallest voxel"])
    assert time.perf_counter() - t0 < 60  # refused before the lattice is built


def test_lattice_limit_suggests_a_voxel_that_fits(monkeypatch, open_body_data):
    from gnochi_core.collision.metrics import lattice as L

    v, f = np.asarray(open_body_data.v_template), np.asarray(open_body_data.faces)
    monkeypatch.setenv(L.LATTICE_GB_ENV, "0.05")
    with pytest.raises(L.LatticeTooLarge) as e:
        L.column_crossings(v, f, 0.001)
    err = e.value
    assert err.needed > err.limit == 0.05e9 and err.min_voxel > 0.001
    assert "GB" in str(err) and f"{err.min_voxel * 1000:.3g} mm" in str(err)
    L.column_crossings(v, f, err.min_voxel)  # the suggested voxel fits
    with pytest.raises(L.LatticeTooLarge):
        L.column_crossings(v, f, err.min_voxel * 0.9)  # and it is about the smallest
    monkeypatch.setenv(L.LATTICE_GB_ENV, "lots")
    with pytest.raises(ValueError, match=L.LATTICE_GB_ENV):
        L.column_crossings(v, f, 0.005)


# ------------------------------------------------------------------ blender batch (no bpy)
def test_blend_that_is_text_or_empty(tmp_path):
    out = tmp_path / "out.blend"
    for name, data in (("text.blend", b"this is not a blend file\n"), ("empty.blend", b"")):
        blend = tmp_path / name
        blend.write_bytes(data)
        args = ["blender", "batch", "--blend", blend, "--conditioning", "A"]
        r = run_gnochi([*args, "--frames", "1-2", "--out", out], inputs=[blend], timeout=60)
        r.assert_user_error(names=[blend, "not a .blend file"])
        assert not out.exists()


@pytest.mark.parametrize(
    "flag, value", [("--frames", "1-99999999999"), ("--frames", f"0-{BIG}"), ("--samples", BIG)]
)
def test_blender_batch_limits(tmp_path, flag, value):
    blend = tmp_path / "shot.blend"
    blend.write_bytes(b"BLENDER-v500" + bytes(64))  # the header only: refused before loading
    args = {"--frames": "1-2", "--samples": "1", flag: value}
    argv = ["blender", "batch", "--blend", blend, "--conditioning", "A", "--out", tmp_path / "o"]
    r = run_gnochi(argv + [x for kv in args.items() for x in kv], inputs=[blend], timeout=60)
    r.assert_user_error(names=[flag])
    assert BIG not in r.stderr


def test_parse_frames_bounds():
    from gnochi_core.cli.blender import MAX_FRAME, parse_frames

    assert parse_frames(f"0-{MAX_FRAME}") == (0, MAX_FRAME)
    for bad in (f"0-{MAX_FRAME + 1}", f"0-{BIG}", "9" * 5000):
        with pytest.raises(ValueError, match="--frames") as e:
            parse_frames(bad)
        assert len(str(e.value)) < 300


# ------------------------------------------------------------------ progress
def test_progress_lines_every_few_seconds_with_eta():
    from gnochi_core.util.progress import Progress

    now = [0.0]
    buf = io.StringIO()
    bar = Progress(100, "batch: decoded", "frames", every_s=5, stream=buf, clock=lambda: now[0])
    for _ in range(100):
        now[0] += 0.25  # 4 per second: 25 s in all
        bar.update()
    bar.close()
    lines = buf.getvalue().splitlines()
    assert len(lines) == 5  # at 5, 10, 15, 20, 25 s; the last is the final state, not repeated
    assert lines[0] == "batch: decoded 20/100 frames (20.0%), 4.0/s, 5s elapsed, ETA 20s"
    assert lines[-1] == "batch: decoded 100/100 frames (100.0%), 4.0/s, 25s elapsed"
    quiet = io.StringIO()
    with Progress(10, "short", stream=quiet, every_s=5, clock=lambda: 1.0) as b:
        for _ in range(10):
            b.update()
    assert quiet.getvalue() == ""  # a run shorter than the interval says nothing


def test_progress_helper_is_stdlib_only():
    r = run_numpy_only(
        """
        import sys
        sys.modules["numpy"] = None  # not importable either
        import io
        from gnochi_core.util.progress import Progress, format_duration
        assert format_duration(8280) == "2h18m" and format_duration(100) == "1m40s"
        b = Progress(3, "x", stream=io.StringIO(), every_s=0)
        b.update(3)
        print("ok")
        """
    )
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


# ------------------------------------------------------------------ the numpy-only install
_MAIN = """
import sys
from gnochi_core.cli.main import main
sys.exit(main({argv!r}))
"""


def test_numpy_only_check_reports_the_estimate(pair):
    r = run_numpy_only(_MAIN.format(argv=["check", "--pair", str(pair), "--json"]))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["metrics"] == "estimate" and out["self_inter_cm3"] is None
    assert out["contact"] is True and out["inter_cm3"] > 100  # the hug pair overlaps
    assert "estimate" in r.stderr and "gnochi[train]" in r.stderr
    text = run_numpy_only(_MAIN.format(argv=["check", "--pair", str(pair)]))
    assert text.returncode == 0 and "metrics: estimate" in text.stdout.splitlines()[0]
    exact = run_numpy_only(_MAIN.format(argv=["check", "--pair", str(pair), "--metrics", "exact"]))
    assert exact.returncode == 2 and "Traceback" not in exact.stderr
    assert "libigl" in exact.stderr and "pip install 'gnochi[train]'" in exact.stderr


def test_estimate_matches_the_exact_check(pair):
    pytest.importorskip("igl")
    r = run_gnochi(["check", "--pair", pair, "--json", "--metrics", "estimate"], inputs=[pair])
    x = run_gnochi(["check", "--pair", pair, "--json", "--metrics", "exact"], inputs=[pair])
    assert r.returncode == x.returncode == 0, r.stderr + x.stderr
    est, exact = json.loads(r.stdout), json.loads(x.stdout)
    assert (est["metrics"], exact["metrics"]) == ("estimate", "exact")
    assert est["inter_cm3"] == pytest.approx(exact["inter_cm3"], rel=0.05)
    assert est["min_distance_m"] == pytest.approx(exact["min_distance_m"], abs=0.005)
    assert est["capsule_min_d_m"] == pytest.approx(exact["capsule_min_d_m"])


def test_numpy_only_dataset_build_names_the_extra(tmp_path):
    out = tmp_path / "data"
    argv = ["dataset", "build", "--preset", "micro", "--out", str(out), "--workers", "0"]
    r = run_numpy_only(_MAIN.format(argv=argv))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    line = r.stderr.strip().splitlines()[-1]
    assert len(r.stderr.strip().splitlines()) == 1
    assert "torch" in line and "libigl" in line and "pip install 'gnochi[train]'" in line
    assert not out.exists()


def test_missing_extra_module_is_one_line(tmp_path):
    """A verb that imports an optional module the install lacks gets one line naming the extra
    (here torch, blocked in the numpy-only runtime), not a ModuleNotFoundError traceback."""
    code = """
    import sys
    import gnochi_core.cli.bench as bench
    def run(args):
        import torch  # noqa: F401
    bench.run = run
    from gnochi_core.cli.main import main
    sys.exit(main(["bench", "train"]))
    """
    r = run_numpy_only(code)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "needs torch" in r.stderr and "gnochi[train]" in r.stderr


def test_unknown_missing_module_keeps_its_traceback():
    code = """
    import sys
    import gnochi_core.cli.bench as bench
    def run(args):
        import gnochi_core.no_such_module  # noqa: F401
    bench.run = run
    from gnochi_core.cli.main import main
    sys.exit(main(["bench", "train"]))
    """
    r = run_numpy_only(code)
    assert r.returncode == 1 and "Traceback" in r.stderr  # a bug, not the user's install


def test_input_file_checks_unit(tmp_path):
    from gnochi_core.util.files import check_input_file, read_npz

    fifo = tmp_path / "f.npz"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match="FIFO"):
        read_npz(fifo, "weights file", "re-create it")
    with pytest.raises(ValueError, match="device"):
        check_input_file("/dev/zero", "pose file")
    with pytest.raises(FileNotFoundError, match="pose file not found"):
        check_input_file(tmp_path / "nope.json", "pose file")
    good = tmp_path / "g.npz"
    np.savez(good, a=np.arange(3))
    assert check_input_file(good) == good and list(read_npz(good, "x", "y")) == ["a"]


def test_build_extension_with_old_setuptools_is_one_line(monkeypatch, tmp_path):
    """The numpy-only venv of a stock Python 3.11 has setuptools 65: the extension build says
    which setuptools it needs instead of failing inside pip."""
    import importlib.metadata

    from gnochi_core.cli import blender_build

    monkeypatch.setattr(importlib.metadata, "version", lambda name: "65.5.0")
    with pytest.raises(ValueError, match=r"needs setuptools>=77 .*found 65\.5\.0.*pip install"):
        blender_build.build_wheel(tmp_path / "wheel")
    assert not (tmp_path / "wheel").exists()
