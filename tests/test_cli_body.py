"""`gnochi body` and the numpy-only runtime."""

from __future__ import annotations

import json

import numpy as np
from numpy_only import run_numpy_only

from gnochi_core.cli.main import main


def test_import_and_gnochi_body_numpy_only(tmp_path):
    r = run_numpy_only(
        f"""
        import gnochi_core, sys
        from gnochi_core.cli.main import main
        rc = main(["body", "--pose", "hug_open", "--out", r"{tmp_path}/x.glb",
                   "--png", r"{tmp_path}/x.png", "--json"])
        heavy = [m for m in ("torch", "trimesh", "igl", "scipy", "bpy") if m in sys.modules]
        assert not heavy, heavy
        sys.exit(rc)
        """
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["renderer"] == "numpy"
    assert 1.55 < out["height_m"] < 1.9
    assert (tmp_path / "x.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "x.glb").read_bytes()[:4] == b"glTF"


def test_body_from_pose_file(tmp_path, capsys):
    pose = {
        "format": "gnochi-pose/1",
        "body": "open",
        "axis_angle": {"left_shoulder": [0, 0, -1.2]},
        "transl": [0, 0, 0],
    }
    p = tmp_path / "p.json"
    p.write_text(json.dumps(pose))
    assert (
        main(
            [
                "body",
                "--pose",
                str(p),
                "--out",
                str(tmp_path / "y.glb"),
                "--json",
                "--renderer",
                "numpy",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["vertices"] == 13718
    import trimesh

    m = trimesh.load(tmp_path / "y.glb", force="mesh")
    assert len(m.vertices) == 13718
    np.testing.assert_allclose(m.bounds[0][1], 0.0, atol=0.05)


def test_body_bad_input(tmp_path, capsys):
    assert main(["body", "--pose", "no_such_pose", "--png", str(tmp_path / "a.png")]) == 2
    err = capsys.readouterr().err
    assert "no example pose 'no_such_pose'" in err and "standing" in err
    assert main(["body", "--pose", "standing", "--out", str(tmp_path / "a.obj")]) == 2
    assert ".glb" in capsys.readouterr().err
    bad = tmp_path / "nan.json"
    bad.write_text(
        '{"format": "gnochi-pose/1", "axis_angle": {"head": [NaN, 0, 0]}, "transl": [0,0,0]}'
    )
    assert main(["body", "--pose", str(bad), "--png", str(tmp_path / "b.png")]) == 2
    assert "NaN" in capsys.readouterr().err
    assert not (tmp_path / "b.png").exists()
    wrong = tmp_path / "v2.json"
    wrong.write_text('{"format": "gnochi-pose/2", "axis_angle": {}, "transl": [0,0,0]}')
    assert main(["body", "--pose", str(wrong), "--png", str(tmp_path / "c.png")]) == 2
    assert "gnochi-pose/1" in capsys.readouterr().err
