"""`gnochi blender` without Blender: argument parsing, frame ranges, the build verb, the
batch's temporal smoothing."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from gnochi_core.body.rotations import axis_angle_to_quat
from gnochi_core.cli.blender import batch_parser, parse_frames
from gnochi_core.cli.main import build_parser, main
from gnochi_core.rig.smoothing import smooth_poses


def test_parse_frames():
    assert parse_frames("1-10") == (1, 10)
    assert parse_frames(" 5 ") == (5, 5)
    assert parse_frames("0-0") == (0, 0)
    for bad in ("10-1", "a-b", "", "-3", "1-2-3", "1.5-3"):
        with pytest.raises(ValueError, match="--frames"):
            parse_frames(bad)


def test_cli_parses_both_sub_verbs(tmp_path):
    ap = build_parser()
    a = ap.parse_args(["blender", "build-extension", "--out", str(tmp_path), "--json"])
    assert a.blender_verb == "build-extension" and a.json
    b = ap.parse_args(
        [
            "blender",
            "batch",
            "--blend",
            "f.blend",
            "--conditioning",
            "C",
            "--frames",
            "1-10",
            "--out",
            "g.blend",
        ]
    )
    assert (b.samples, b.seed, b.candidate, b.smooth, b.no_fix, b.refine, b.json) == (
        1,
        0,
        0,
        0,
        False,
        True,
        False,
    )
    c = batch_parser().parse_args(
        [
            "--conditioning",
            "C",
            "--frames",
            "3",
            "--out",
            "g.blend",
            "--samples",
            "4",
            "--seed",
            "9",
            "--json",
        ]
    )
    assert (c.samples, c.seed, c.json) == (4, 9, True)


def test_batch_user_errors_exit_2(tmp_path, capsys):
    missing = tmp_path / "nope.blend"
    rc = main(
        [
            "blender",
            "batch",
            "--blend",
            str(missing),
            "--conditioning",
            "C",
            "--frames",
            "1-3",
            "--out",
            str(tmp_path / "o.blend"),
        ]
    )
    assert rc == 2 and "no such file" in capsys.readouterr().err
    f = tmp_path / "f.blend"
    f.write_bytes(b"BLENDER")
    rc = main(
        [
            "blender",
            "batch",
            "--blend",
            str(f),
            "--conditioning",
            "C",
            "--frames",
            "9-3",
            "--out",
            str(tmp_path / "o.blend"),
        ]
    )
    assert rc == 2 and "--frames" in capsys.readouterr().err


@pytest.mark.slow
def test_build_extension_verb(tmp_path, capsys):
    assert main(["blender", "build-extension", "--out", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["zip"].endswith(f"gnochi_copilot-{out['version']}.zip")
    with zipfile.ZipFile(out["zip"]) as z:
        assert z.testzip() is None
        assert f"wheels/{out['wheel']}" in z.namelist()
    before = Path(out["zip"]).read_bytes()
    # a zip of the same version is replaced only with --overwrite, refused before any work
    assert main(["blender", "build-extension", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--overwrite" in err and out["zip"] in err and "Traceback" not in err
    assert Path(out["zip"]).read_bytes() == before
    assert main(["blender", "build-extension", "--out", str(tmp_path), "--overwrite"]) == 0
    assert zipfile.is_zipfile(out["zip"])


def test_smooth_poses():
    rng = np.random.default_rng(0)
    T = 30
    base = np.tile(0.4 * rng.standard_normal((1, 24, 3)), (T, 1, 1))
    tr = np.tile([0.1, 0.9, -0.2], (T, 1))
    # A constant sequence is a fixed point (also through the q / -q ambiguity).
    aa, t = smooth_poses(base, tr, 3)
    np.testing.assert_allclose(aa, base, atol=1e-12)
    np.testing.assert_allclose(t, tr, atol=1e-12)
    # Noise shrinks; radius 0 is the identity.
    noisy = base + 0.05 * rng.standard_normal(base.shape)
    tn = tr + 0.01 * rng.standard_normal(tr.shape)
    aa, t = smooth_poses(noisy, tn, 3)
    err = lambda a: np.abs(axis_angle_to_quat(a) - axis_angle_to_quat(base)).mean()  # noqa: E731
    assert err(aa) < 0.6 * err(noisy)
    assert np.abs(t - tr).mean() < 0.6 * np.abs(tn - tr).mean()
    a0, t0 = smooth_poses(noisy, tn, 0)
    np.testing.assert_array_equal(a0, noisy)
    # The ends use the shorter window: a linear ramp in translation is kept exactly inside.
    ramp = np.linspace(0, 1, T)[:, None] * np.ones(3)
    _, tr2 = smooth_poses(base, ramp, 2)
    np.testing.assert_allclose(tr2[2:-2], ramp[2:-2], atol=1e-12)
    with pytest.raises(ValueError):
        smooth_poses(base, tr[:-1], 1)
    with pytest.raises(ValueError):
        smooth_poses(base, tr, -1)
