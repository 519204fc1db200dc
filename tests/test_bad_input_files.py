"""Nothing a user made is lost: outputs never replace an input, an existing file only with
--overwrite, an output folder only when it holds an earlier output of the same verb (and then
nothing stale is left); data files never choose which files get loaded; odd inputs are refused.

Each refusal runs `gnochi` as a user does (`cli_case.run_gnochi`): exit 2, one line, no
traceback, the file or flag named, and every input's sha256 unchanged.
"""

from __future__ import annotations

import io
import json
import os
import shutil
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pytest
from cli_case import run_gnochi, sha256_of

from gnochi_core.cli.main import main
from gnochi_core.io.examples import resolve_pose
from gnochi_core.io.pairs_folder import write_pairs_dir
from gnochi_core.io.posefile import pair_to_dict, read_pair, write_pair
from gnochi_core.pose import Pair, Pose


def gnochi(*argv) -> dict:
    """In-process `gnochi ARGV --json` that must succeed (to make an earlier output)."""
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        rc = main([str(a) for a in argv] + ["--json"])
    assert rc == 0, f"gnochi {' '.join(map(str, argv))} exited {rc}: {err.getvalue()[-2000:]}"
    return json.loads(out.getvalue())


def _hug_pair(gap: float = 0.35) -> Pair:
    aa = np.asarray(resolve_pose("hug_open").axis_angle)
    bb = aa.copy()
    bb[0] = [0, np.pi, 0]
    return Pair(Pose(aa), Pose(bb, [0.0, 0.0, gap]), "open")


@pytest.fixture
def pair_file(tmp_path) -> Path:
    return write_pair(tmp_path / "p.json", _hug_pair())


def _pair_json(tmp_path: Path, name: str, **changes) -> Path:
    obj = pair_to_dict(_hug_pair())
    for k, v in changes.items():
        if "." in k:
            who, key = k.split(".")
            obj[who][key] = v
        else:
            obj[k] = v
    path = tmp_path / name
    path.write_text(json.dumps(obj))
    return path


# ----------------------------------------------------------------------------- resolve
@pytest.mark.parametrize("extra", [[], ["--overwrite"]])
def test_resolve_never_writes_over_its_input(pair_file, extra):
    r = run_gnochi(
        ["resolve", "--pair", pair_file, "--out", pair_file, "--no-check", *extra],
        inputs=[pair_file],
    )
    r.assert_user_error(names=["--out", pair_file.name, "input"])


def test_resolve_refuses_a_link_to_its_input(pair_file, tmp_path):
    link = tmp_path / "link.json"
    link.symlink_to(pair_file)
    hard = tmp_path / "hard.json"
    os.link(pair_file, hard)
    for out in (link, hard):
        r = run_gnochi(
            ["resolve", "--pair", pair_file, "--out", out, "--overwrite", "--no-check"],
            inputs=[pair_file],
        )
        r.assert_user_error(names=["--out", out.name])
    assert link.is_symlink()


def test_resolve_replaces_another_file_only_with_overwrite(pair_file, tmp_path):
    other = tmp_path / "q.json"
    other.write_text("my notes\n")
    r = run_gnochi(
        ["resolve", "--pair", pair_file, "--out", other, "--no-check"], inputs=[pair_file, other]
    )
    r.assert_user_error(names=["--out", "q.json", "--overwrite"])
    before = sha256_of(pair_file)
    gnochi("resolve", "--pair", pair_file, "--out", other, "--no-check", "--overwrite")
    assert read_pair(other).body == "open" and sha256_of(pair_file) == before


_BLOCK_IGL = """
import importlib.abc, sys
class _Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] == 'igl':
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
sys.meta_path.insert(0, _Block())
"""


def test_resolve_without_libigl_names_the_extra_and_writes_nothing(pair_file, tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(_BLOCK_IGL)
    env = {"PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "resolved.json"
    r = run_gnochi(["resolve", "--pair", pair_file, "--out", out], inputs=[pair_file], env=env)
    r.assert_user_error(names=["libigl", "pip install 'gnochi[train]'", "--no-check"])
    assert not out.exists()
    # the same file as --out: refused for being the input, before anything else
    r = run_gnochi(
        ["resolve", "--pair", pair_file, "--out", pair_file], inputs=[pair_file], env=env
    )
    r.assert_user_error(names=["--out", "input"])


# ------------------------------------------------------------- a file chooses no files
@pytest.mark.parametrize("body", ["../../etc/passwd", "model.pkl", "/tmp/body.npz", "Open"])
@pytest.mark.parametrize("verb", ["check", "resolve"])
def test_a_pair_file_names_only_registered_bodies(tmp_path, verb, body):
    bad = _pair_json(tmp_path, "bad.json", body=body)
    args = [verb, "--pair", bad] + (["--out", tmp_path / "o.json"] if verb == "resolve" else [])
    r = run_gnochi(args + ["--body", "open"], inputs=[bad])
    r.assert_user_error(names=["bad.json", repr(body), "registered", "--body"])
    assert not (tmp_path / "o.json").exists()


def test_inner_pose_body_and_npz_body_are_checked(tmp_path):
    bad = _pair_json(tmp_path, "inner.json", **{"b.body": "x.pkl"})
    r = run_gnochi(["check", "--pair", bad], inputs=[bad])
    r.assert_user_error(names=["inner.json", "b.body", "'x.pkl'"])
    npz = write_pair(tmp_path / "p.npz", _hug_pair())
    z = dict(np.load(npz))
    z["body"] = np.array("../secret.pkl")
    np.savez(npz, **z)
    r = run_gnochi(["check", "--pair", npz], inputs=[npz])
    r.assert_user_error(names=["p.npz", "'../secret.pkl'", "registered"])


def test_pose_file_body_path_is_refused(tmp_path):
    pose = {
        "format": "gnochi-pose/1",
        "body": "/etc/passwd",
        "axis_angle": {},
        "transl": [0, 0, 0],
    }
    p = tmp_path / "pose.json"
    p.write_text(json.dumps(pose))
    r = run_gnochi(["body", "--pose", p, "--png", tmp_path / "x.png"], inputs=[p])
    r.assert_user_error(names=["pose.json", "'/etc/passwd'", "--body"])
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("where", ["a.transl", "b.transl"])
def test_coordinates_beyond_a_kilometre_are_refused(tmp_path, where):
    bad = _pair_json(tmp_path, "far.json", **{where: [0.0, 0.0, 5000.0]})
    r = run_gnochi(["check", "--pair", bad], inputs=[bad])
    r.assert_user_error(names=["far.json", "1 km", "5000"])


def test_far_npz_pose_is_refused(tmp_path):
    from gnochi_core.io.posefile import read_pose, write_pose

    p = write_pose(tmp_path / "far.npz", Pose(np.zeros((24, 3)), [-2e4, 0.0, 0.0]))
    with pytest.raises(ValueError, match="1 km"):
        read_pose(p)
    near = write_pose(tmp_path / "near.json", Pose(np.zeros((24, 3)), [999.0, 0.0, 0.0]))
    assert read_pose(near).transl[0] == 999.0


# -------------------------------------------------------------------------- body, show
def test_body_outputs_need_overwrite(tmp_path):
    glb = tmp_path / "x.glb"
    glb.write_bytes(b"mine")
    r = run_gnochi(["body", "--pose", "standing", "--out", glb], inputs=[glb])
    r.assert_user_error(names=["--out", "x.glb", "--overwrite"])
    gnochi("body", "--pose", "standing", "--out", glb, "--overwrite")
    assert glb.read_bytes()[:4] == b"glTF"


def test_pairs_show_png_needs_overwrite(tmp_path):
    d = tmp_path / "pairs"
    write_pairs_dir(d, [_hug_pair()], {"source": "test"})
    png = tmp_path / "sheet.png"
    png.write_bytes(b"mine")
    r = run_gnochi(["pairs", "show", d, "--png", png], inputs=[png, d])
    r.assert_user_error(names=["--png", "sheet.png", "--overwrite"])
    r = run_gnochi(["pairs", "show", d, "--png", d / "pair-00000.json"], inputs=[d])
    r.assert_user_error(names=["--png", "pair-00000.json", "input"])


# ------------------------------------------------------------------------ pairs folders
@pytest.fixture(scope="module")
def takes(tmp_path_factory, open_body_data):
    """Two performers of one 4-frame take, facing each other 0.35 m apart, and a 2-frame B."""
    from gnochi_core.body.model import Body
    from gnochi_core.io.bvh_write import bvh_from_pose, write_bvh
    from gnochi_core.rig.skeleton import smpl_pose_world, smpl_rig

    body = Body(open_body_data)
    root = tmp_path_factory.mktemp("takes")
    rig = smpl_rig(body)
    aa = np.zeros((4, 24, 3))
    bb = np.zeros((4, 24, 3))
    bb[:, 0] = [0.0, np.pi, 0.0]
    ta = np.zeros((4, 3))
    tb = np.tile([0.0, 0.0, 0.35], (4, 1))
    paths = {}
    for name, (a, t) in {"a": (aa, ta), "b": (bb, tb), "b_short": (bb[:2], tb[:2])}.items():
        paths[name] = root / f"{name}.bvh"
        write_bvh(paths[name], bvh_from_pose(rig, smpl_pose_world(a, t, body), frame_time=0.1))
    lines = paths["a"].read_text().splitlines()
    at = next(i for i, s in enumerate(lines) if s.startswith("Frames:"))
    paths["empty"] = root / "empty.bvh"
    paths["empty"].write_text("\n".join(lines[:at] + ["Frames: 0", lines[at + 1]]) + "\n")
    return paths


def _import(takes, out, *extra, a="a", b="b"):
    return ["pairs", "import-bvh", takes[a], takes[b], "--out", out, "--subsample", "1", *extra]


@pytest.fixture(scope="module")
def earlier_pairs(takes, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("earlier") / "pairs"
    assert gnochi(*_import(takes, out))["pairs"] == 4
    return out


def test_import_bvh_never_writes_into_a_dataset_folder(takes, tmp_path):
    from gnochi_core.models.toydata import make_toy_dataset

    data = make_toy_dataset(tmp_path / "data", groups=2, variants=1)
    for extra in ([], ["--overwrite"]):
        r = run_gnochi(_import(takes, data, *extra), inputs=[data, takes["a"], takes["b"]])
        r.assert_user_error(names=[str(data), "dataset folder"])
        r = run_gnochi(
            ["pairs", "synth", "--archetype", "hug", "--n", "1", "--out", data, *extra],
            inputs=[data],
        )
        r.assert_user_error(names=[str(data), "dataset folder"])


def test_import_bvh_keeps_an_earlier_pairs_folder(takes, earlier_pairs):
    r = run_gnochi(_import(takes, earlier_pairs), inputs=[earlier_pairs, takes["a"]])
    r.assert_user_error(names=[str(earlier_pairs), "--overwrite"])
    r = run_gnochi(
        ["pairs", "synth", "--archetype", "hug", "--n", "1", "--out", earlier_pairs],
        inputs=[earlier_pairs],
    )
    r.assert_user_error(names=[str(earlier_pairs), "--overwrite"])


def test_import_bvh_refuses_a_folder_holding_other_files(takes, earlier_pairs, tmp_path):
    d = tmp_path / "mixed"
    shutil.copytree(earlier_pairs, d)
    (d / "notes.txt").write_text("keep me\n")
    r = run_gnochi(_import(takes, d, "--overwrite"), inputs=[d])
    r.assert_user_error(names=[str(d), "notes.txt"])


def test_import_bvh_overwrite_replaces_its_own_folder_and_leaves_nothing_stale(
    takes, earlier_pairs, tmp_path
):
    d = tmp_path / "again"
    shutil.copytree(earlier_pairs, d)
    r = gnochi(*_import(takes, d, "--overwrite", "--max-pairs", "1"))
    assert r["pairs"] == 1
    assert sorted(p.name for p in d.iterdir()) == ["manifest.json", "pair-00000.json"]
    assert json.loads((d / "manifest.json").read_text())["files"] == ["pair-00000.json"]


def test_import_bvh_odd_takes(takes, tmp_path):
    out = tmp_path / "out"
    r = run_gnochi(_import(takes, out, a="a", b="a"), inputs=[takes["a"]])
    r.assert_user_error(names=["a.bvh", "same take"])
    r = run_gnochi(_import(takes, out, "--max-pairs", "0"), inputs=[takes["a"], takes["b"]])
    r.assert_user_error(names=["--max-pairs", "0"])
    r = run_gnochi(_import(takes, out, b="empty"), inputs=[takes["empty"]])
    r.assert_user_error(names=["empty.bvh", "Frames: 0"])
    assert not out.exists()
    # different frame counts: a warning naming both files and the frames used
    r = run_gnochi(_import(takes, out, "--json", b="b_short"))
    assert r.returncode == 0, r.stderr
    assert "a.bvh has 4 frames and b_short.bvh has 2" in r.stderr
    assert "frames 0-1" in r.stderr
    assert json.loads(r.stdout)["manifest"]["frames_used"] == {"a": [0, 1], "b": [0, 1]}


def test_library_max_pairs_zero_means_none(takes, open_body_data):
    from gnochi_core.body.model import Body
    from gnochi_core.dataset.bvh_pairs import import_bvh_pair

    body = Body(open_body_data)
    kw = dict(contact_threshold=None, subsample=1)
    assert import_bvh_pair(takes["a"], takes["b"], body, max_pairs=0, **kw) == []
    assert len(import_bvh_pair(takes["a"], takes["b"], body, max_pairs=1, **kw)) == 1


# ------------------------------------------------------------------- generate, interpolate
@pytest.fixture(scope="module")
def generated(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("gen") / "out"
    gnochi(
        "generate", "--pose", "hug_open", "--samples", "3", "--out", out, "--metrics", "estimate"
    )
    return out


def test_generate_refuses_an_earlier_output_and_other_folders(generated, tmp_path):
    r = run_gnochi(["generate", "--pose", "hug_open", "--out", generated], inputs=[generated])
    r.assert_user_error(names=[str(generated), "--overwrite"])
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "holiday.jpg").write_bytes(b"jpeg")
    (mine / "sample_000.json").write_text("{}")
    for extra in ([], ["--overwrite"]):
        r = run_gnochi(["generate", "--pose", "hug_open", "--out", mine, *extra], inputs=[mine])
        r.assert_user_error(names=[str(mine), "holiday.jpg"])


def test_generate_never_replaces_its_input(generated, tmp_path):
    d = tmp_path / "out"
    shutil.copytree(generated, d)
    pose = d / "sample_001.json"
    r = run_gnochi(
        ["generate", "--pose", pose, "--samples", "2", "--out", d, "--overwrite"], inputs=[d]
    )
    r.assert_user_error(names=["sample_001.json", "input"])


def test_generate_overwrite_leaves_nothing_stale(generated, tmp_path):
    d = tmp_path / "out"
    shutil.copytree(generated, d)
    (d / "frame_0002").mkdir()  # an earlier BVH run's frame folder
    (d / "frame_0002" / "conditioning.json").write_text("{}")
    r = gnochi(
        "generate", "--pose", "hug_open", "--samples", "1", "--out", d, "--overwrite",
        "--no-png", "--metrics", "estimate",
    )  # fmt: skip
    assert len(r["samples"]) == 1
    assert sorted(p.name for p in d.iterdir()) == [
        "sample_000.glb",
        "sample_000.json",
        "summary.json",
    ]


def test_generate_samples_bound_names_the_flag(tmp_path):
    from gnochi_core.cli.generate import MAX_SAMPLES
    from gnochi_core.copilot.copilot import MAX_SAMPLES as COPILOT_MAX

    assert MAX_SAMPLES == COPILOT_MAX
    out = tmp_path / "out"
    for n in (0, MAX_SAMPLES + 1):
        r = run_gnochi(["generate", "--pose", "hug_open", "--samples", n, "--out", out])
        r.assert_user_error(names=["--samples", str(n), str(MAX_SAMPLES)])
    assert not out.exists()


def test_interpolate_overwrite_removes_stale_steps(tmp_path):
    out = tmp_path / "interp"
    gnochi("interpolate", "--pose", "hug_open", "--seed-a", 0, "--seed-b", 1, "--steps", 3,
           "--out", out)  # fmt: skip
    args = ["interpolate", "--pose", "hug_open", "--seed-a", 0, "--seed-b", 1, "--steps", 2]
    r = run_gnochi(args + ["--out", out], inputs=[out])
    r.assert_user_error(names=[str(out), "--overwrite"])
    gnochi(*args, "--out", out, "--overwrite")
    assert sorted(p.name for p in out.iterdir()) == [
        "filmstrip.png",
        "step_00.json",
        "step_01.json",
    ]


# ------------------------------------------------------------------------------ training
@pytest.fixture(scope="module")
def trained_prior(tmp_path_factory):
    pytest.importorskip("torch")
    from gnochi_core.models.toydata import make_toy_dataset

    root = tmp_path_factory.mktemp("train")
    data = make_toy_dataset(root / "data", groups=4, variants=2, seed=1)
    w = root / "w"
    common = ["--data", data, "--out", w, "--preset", "tiny", "--max-steps", "5"]
    gnochi("train", "prior", *common)
    return data, w


def _train(stage, data, w, *extra, steps="5"):
    return ["train", stage, "--data", data, "--out", w, "--preset", "tiny", "--max-steps", steps,
            *extra]  # fmt: skip


def test_train_refuses_to_replace_earlier_weights(trained_prior):
    data, w = trained_prior
    r = run_gnochi(_train("prior", data, w), inputs=[w, data])
    r.assert_user_error(names=[str(w), "prior.npz", "--resume", "--overwrite"])


def test_train_capfix_never_writes_over_its_input(trained_prior, tmp_path):
    data, w0 = trained_prior
    w = tmp_path / "w"
    shutil.copytree(w0, w)
    shutil.copy(w / "prior.npz", w / "capfix.npz")  # named as CapFix's own output
    r = run_gnochi(
        _train("capfix", data, w, "--prior", w / "capfix.npz", "--overwrite"), inputs=[w]
    )
    r.assert_user_error(names=["capfix.npz", "input"])


def test_train_resume_and_overwrite_still_work(trained_prior, tmp_path):
    from gnochi_core.models.weights_io import load_weights

    data, w0 = trained_prior
    w = tmp_path / "w"
    shutil.copytree(w0, w)
    assert gnochi(*_train("prior", data, w, "--resume", steps="8"))["steps"] == 8
    assert load_weights(w / "prior.npz", "prior").meta["steps"] == 8
    (w / "prior.ckpt.pt").unlink()  # no checkpoint: --resume would start a new run over it
    r = run_gnochi(_train("prior", data, w, "--resume"), inputs=[w])
    r.assert_user_error(names=["prior.npz", "--overwrite"])
    assert gnochi(*_train("prior", data, w, "--overwrite", steps="3"))["steps"] == 3
    assert load_weights(w / "prior.npz", "prior").meta["steps"] == 3


# ------------------------------------------------------------------------- the helper
def test_plan_output_folder_rules(tmp_path):
    import re

    from gnochi_core.util.outputs import plan_output_folder

    own = re.compile(r"^(?:out_\d+\.txt|sub/|sub/out_\d+\.txt)$")

    def plan(overwrite=True, inputs=()):
        return plan_output_folder(
            d, flag="--out", verb="test", overwrite=overwrite, owns=lambda r: bool(own.match(r)),
            inputs=inputs,
        )  # fmt: skip

    d = tmp_path / "d"
    assert plan(False).earlier == [] and not d.exists()  # a new folder: nothing is made yet
    (d / "sub").mkdir(parents=True)
    for rel in ("out_0.txt", "out_1.txt", "sub/out_0.txt", ".out_2.txt.ab12cd.tmp"):
        (d / rel).write_text(rel)
    with pytest.raises(FileExistsError, match="--overwrite"):
        plan(False)
    with pytest.raises(ValueError, match="input"):
        plan(inputs=[d / "sub" / "out_0.txt"])
    removed = plan().prepare(["out_0.txt"])
    assert sorted(removed) == [".out_2.txt.ab12cd.tmp", "out_1.txt", "sub/out_0.txt"]
    assert sorted(p.name for p in d.iterdir()) == ["out_0.txt"]  # the emptied sub/ is gone
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "out_5.txt").write_text("not ours")
    (d / "sub").symlink_to(outside, target_is_directory=True)  # a link is not our folder
    with pytest.raises(ValueError, match="holds sub,"):
        plan()
    (d / "sub").unlink()
    (d / "mine.doc").write_text("x")
    with pytest.raises(ValueError, match="mine.doc"):
        plan()
    assert sorted(p.name for p in d.iterdir()) == ["mine.doc", "out_0.txt"]
    assert (outside / "out_5.txt").read_text() == "not ours"
