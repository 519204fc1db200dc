"""`gnochi eval`: nothing a user made is lost, a long run says how far along it is, and a data
set manifest never chooses which body file gets loaded.

- --markdown / --per-sample follow the output rules (`util.outputs`): an existing file only
  with --overwrite, never an input (weights, the data set, pose files; through links too),
  all checked before the evaluation starts, written atomically.
- Progress (exact checks done, rate, ETA) goes to stderr, never into --json's stdout;
  --quiet drops it; the results are the same with and without it, in the same order.
- A manifest's ``body`` names "open" or "smpl"; a path there is refused with one line naming
  the manifest, the value and the fix (--body FILE on the command line).

Refusals run `gnochi` as a user does (`cli_case.run_gnochi`): exit 2, one line, no traceback,
the file or flag named, every input's sha256 unchanged. Runs that must succeed use the
shipped weights in this process with a stand-in for the exact check (seconds, not minutes).
"""

from __future__ import annotations

import io
import json
import os
import shutil
from concurrent.futures import ThreadPoolExecutor
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pytest
from cli_case import run_gnochi, sha256_of

import gnochi_core
from gnochi_core.cli.main import main
from gnochi_core.io.dataset_folder import load_dataset, read_manifest, write_manifest, write_shard
from gnochi_core.io.real_poses import load_real_poses
from gnochi_core.models import evaluate as E

ASSETS = Path(gnochi_core.__file__).resolve().parent / "assets"
FAST = ["--no-id", "--variants", "b", "--ood-poses", "2", "--samples", "2"]


def fake_check(body, a, b) -> dict:
    """A deterministic stand-in for the exact check: a function of both poses."""
    x = float(np.abs(np.asarray(b.axis_angle) - np.asarray(a.axis_angle)).sum())
    y = float(np.asarray(b.transl).sum())
    return {"inter_cm3": 37.0 * x % 150.0, "iou": abs(y) % 1.0, "contact": bool(int(x * 10) % 2)}


@pytest.fixture
def fake_exact(monkeypatch):
    monkeypatch.setattr(E, "exact_check_fn", lambda: fake_check)


def gnochi(*argv) -> tuple[int, str, str]:
    """In-process `gnochi ARGV`: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        rc = main([str(a) for a in argv])
    return rc, out.getvalue(), err.getvalue()


def make_dataset(folder: Path, body="open", n: int = 4) -> Path:
    """A data set of `n` test pairs (real poses facing each other), manifest body `body`."""
    folder.mkdir(parents=True)
    real = load_real_poses()
    a = np.stack([real[i][1].axis_angle for i in range(n)])
    b = np.stack([real[i + n][1].axis_angle for i in range(n)])
    b[:, 0] = [0.0, np.pi, 0.0]
    arrays = {
        "a_axis_angle": a,
        "a_transl": np.zeros((n, 3)),
        "b_axis_angle": b,
        "b_transl": np.tile([0.0, 0.0, 0.5], (n, 1)),
        "group": np.zeros(n, np.int32),
        "variant": np.zeros(n, np.int32),
        "inter_cm3": np.zeros(n),
        "min_distance_m": np.zeros(n),
    }
    entry = write_shard(folder / "shard-00000.npz", arrays)
    manifest = {"groups": {"g": {"split": "test", "source": "bvh"}}, "shards": [entry]}
    if body is not None:
        manifest["body"] = body
    write_manifest(folder, manifest)
    return folder


@pytest.fixture
def weights(tmp_path) -> Path:
    """A copy of the shipped weights (variants b and d), so a test may aim outputs at it."""
    w = tmp_path / "W"
    shutil.copytree(ASSETS / "weights", w)
    return w


# ----------------------------------------------------------------------------- output rules
def test_existing_outputs_need_overwrite(tmp_path):
    md, per = tmp_path / "table.md", tmp_path / "samples.json"
    md.write_text("an earlier table\n")
    r = run_gnochi(["eval", *FAST, "--markdown", md, "--per-sample", per], inputs=[md])
    r.assert_user_error(names=["--markdown", md, "--overwrite"])
    assert not per.exists()  # checked together, before anything is written
    md.unlink()
    per.write_text("{}")
    r = run_gnochi(["eval", *FAST, "--markdown", md, "--per-sample", per], inputs=[per])
    r.assert_user_error(names=["--per-sample", per, "--overwrite"])
    assert not md.exists()


@pytest.mark.parametrize("extra", [[], ["--overwrite"]])
def test_outputs_never_replace_an_input(tmp_path, weights, extra):
    data = make_dataset(tmp_path / "D")
    pose = tmp_path / "pose.json"
    shutil.copy(ASSETS / "poses" / "standing.json", pose)
    link = tmp_path / "link.npz"
    link.symlink_to(weights / "cvae.npz")
    hard = tmp_path / "hard.json"
    os.link(data / "manifest.json", hard)
    base = ["eval", "--weights", weights, "--data", data, "--ood", pose, "--variants", "b"]
    inputs = [weights, data, pose]
    cases = [
        ("--markdown", weights / "cvae.npz", weights / "cvae.npz"),
        ("--per-sample", data / "manifest.json", data / "manifest.json"),
        ("--per-sample", data / "shard-00000.npz", data / "shard-00000.npz"),
        ("--markdown", pose, pose),
        ("--markdown", link, weights / "cvae.npz"),
        ("--per-sample", hard, data / "manifest.json"),
    ]
    for flag, out, named in cases:
        r = run_gnochi([*base, flag, out, *extra], inputs=inputs)
        r.assert_user_error(names=[flag, out, named, "input"])


def test_both_outputs_naming_one_file_are_refused(tmp_path):
    out = tmp_path / "x.json"
    r = run_gnochi(["eval", *FAST, "--markdown", out, "--per-sample", out])
    r.assert_user_error(names=["--markdown", "--per-sample", out])
    assert not out.exists()


def test_an_output_below_a_file_is_refused_before_the_run(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    out = blocker / "table.md"
    r = run_gnochi(["eval", *FAST, "--markdown", out], inputs=[blocker])
    r.assert_user_error(names=["--markdown", blocker, "not a folder"])


def test_outputs_are_checked_before_the_evaluation(tmp_path, monkeypatch):
    def no_eval(*a, **k):
        raise AssertionError("the evaluation ran before the outputs were checked")

    monkeypatch.setattr(E, "evaluate", no_eval)
    monkeypatch.setattr("gnochi_core.models.loader.load_models", no_eval)
    per = tmp_path / "samples.json"
    per.write_text("{}")
    md = tmp_path / "new.md"
    rc, out, err = gnochi("eval", *FAST, "--markdown", md, "--per-sample", per)
    assert rc == 2 and "--per-sample" in err and "--overwrite" in err, err
    assert out == "" and not md.exists() and per.read_text() == "{}"


def test_overwrite_replaces_both_outputs_atomically(tmp_path, fake_exact, monkeypatch):
    monkeypatch.setenv("GNOCHI_PROGRESS_S", "1000")
    md, per = tmp_path / "table.md", tmp_path / "samples.json"
    md.write_text("an earlier table\n")
    per.write_text("{}")
    rc, out, err = gnochi("eval", *FAST, "--markdown", md, "--per-sample", per, "--overwrite")
    assert rc == 0, err
    assert "| (b) cVAE (L_rec, L_KL) | Yes |" in md.read_text()
    saved = json.loads(per.read_text())
    assert saved["format"] == "gnochi-eval-samples/1"
    assert len(saved["samples"]["ood"]["b"]["inter_cm3"]) == 4
    assert sorted(p.name for p in tmp_path.iterdir()) == ["samples.json", "table.md"]  # no temp


# ----------------------------------------------------------------------------- progress
def test_progress_goes_to_stderr_with_an_eta_and_quiet_drops_it(fake_exact, monkeypatch):
    monkeypatch.setenv("GNOCHI_PROGRESS_S", "0")  # a line on every update
    rc, out, err = gnochi("eval", *FAST, "--variants", "b,d", "--json")
    assert rc == 0, err
    result = json.loads(out)  # stdout is the JSON object alone
    assert set(result["ood"]) == {"b", "d"}
    lines = [x for x in err.splitlines() if x.startswith("gnochi eval: checked")]
    assert lines[0].startswith("gnochi eval: checked 1/8 samples (12.5%)") and "ETA" in lines[0]
    assert lines[-1].startswith("gnochi eval: checked 8/8 samples (100.0%)"), lines
    rc, out2, err = gnochi("eval", *FAST, "--variants", "b,d", "--json", "--quiet")
    assert rc == 0 and "gnochi eval: checked" not in err, err
    assert json.loads(out2)["ood"] == result["ood"]


class Counter:
    def __init__(self):
        self.done = 0

    def update(self, n=1):
        self.done += n


@pytest.mark.parametrize("pool", [False, True])
def test_progress_keeps_the_results_and_their_order(tmp_path, pool, monkeypatch):
    from gnochi_core.body.model import Body
    from gnochi_core.body.registry import load_body_data
    from gnochi_core.models.loader import load_models

    monkeypatch.setenv("GNOCHI_PROGRESS_S", "1000")
    models = load_models(None, dtype=np.float64, variant="d")
    variants = {"b": load_models(None, dtype=np.float64, variant="b"), "d": models}
    body = Body(load_body_data("open"))
    test = load_dataset(make_dataset(tmp_path / "D"), "test")
    ood, _, _ = E.ood_conditioning("real", 3, 0, 0.1)
    cfg = E.EvalConfig(id_poses=3, samples=3, rec_pairs=4)

    def run(progress):
        checker = E.PairChecker(check=fake_check)
        if pool:  # the worker path (ordered chunks), on threads sharing the stand-in check
            checker.workers, checker._pool = 2, ThreadPoolExecutor(2)
        with checker:
            return E.evaluate(variants, test, ood, body, None, cfg, checker, progress=progress)

    quiet, shown = run(False), run(True)
    assert json.dumps(quiet) == json.dumps(shown)  # same values, same order, bit for bit
    # the order is (pose, sample): the first OOD sample of b is pose 0 with latent 0
    z = E.ood_latents(3, models.latent, cfg, 3)
    p0 = body.rest_joints()[0]
    th_c = E.to_6d(E._matrix(ood[0, 1:]))
    th, rot, tr = variants["b"].react(th_c, z[0], fix=True)
    aa_r, t_r = E.reaction_pose(th, rot, tr, p0)
    aa_c, t_c = E.conditioning_pose(th_c, p0)
    from gnochi_core.pose import Pose

    want = fake_check(body, Pose(aa_c, np.asarray(t_c)), Pose(aa_r[2], t_r[2]))["inter_cm3"]
    assert shown["samples"]["ood"]["b"]["inter_cm3"][2] == want

    checker = E.PairChecker(check=fake_check)
    if pool:
        checker.workers, checker._pool = 2, ThreadPoolExecutor(2)
    pairs = [(aa_c, t_c, aa_r[k], t_r[k]) for k in range(3)] * 3
    count = Counter()
    with checker:
        assert checker.map(pairs, progress=count) == checker.map(pairs)
    assert count.done == len(pairs)


# ----------------------------------------------------------------------------- manifest body
def test_manifest_body_path_is_refused(tmp_path, weights):
    body_file = tmp_path / "my_body.npz"
    shutil.copy(ASSETS / "open_body.npz", body_file)
    data = make_dataset(tmp_path / "D", body=str(body_file))
    manifest = data / "manifest.json"
    for argv in (
        ["eval", "--weights", weights, "--data", data, "--no-ood"],
        ["dataset", "stats", data],
    ):
        r = run_gnochi(argv, inputs=[data, body_file, weights])
        r.assert_user_error(names=[manifest, repr(str(body_file)), "registered", "--body FILE"])
        assert len([x for x in r.stderr.splitlines() if x.strip()]) == 1, r.stderr
    for bad in ("", 3, None, ["open"]):
        m = json.loads(manifest.read_text())
        m["body"] = bad
        manifest.write_text(json.dumps(m))
        with pytest.raises(ValueError, match="manifest.json") as e:
            read_manifest(data)
        assert "open" in str(e.value) and "smpl" in str(e.value)


def test_registered_manifest_bodies_and_a_command_line_body(tmp_path, fake_exact, monkeypatch):
    monkeypatch.setenv("GNOCHI_PROGRESS_S", "1000")
    assert read_manifest(make_dataset(tmp_path / "open", body="open"))["body"] == "open"
    assert read_manifest(make_dataset(tmp_path / "smpl", body="smpl"))["body"] == "smpl"
    assert "body" not in read_manifest(make_dataset(tmp_path / "none", body=None))
    body_file = tmp_path / "my_body.npz"
    shutil.copy(ASSETS / "open_body.npz", body_file)
    data = make_dataset(tmp_path / "D", body=str(body_file))
    # the command line gives the body file; the manifest's path is never read
    assert load_dataset(data, body=str(body_file)).manifest["body"] == str(body_file)
    before = sha256_of(data)
    argv = ["eval", "--data", data, "--no-ood", "--variants", "b", "--id-poses", "2"]
    rc, out, err = gnochi(*argv, "--samples", "2", "--rec-pairs", "2", "--body", body_file)
    assert rc == 0, err
    assert sha256_of(data) == before
    rc, _, err = gnochi(*argv, "--samples", "2", "--rec-pairs", "2")
    assert rc == 2 and "--body FILE" in err and "Traceback" not in err, err
