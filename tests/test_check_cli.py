"""`gnochi check`: a valid pair in text and JSON, and bad files rejected with exit 2 and one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gnochi_core.cli.main import main

pytest.importorskip("igl")


def pose_dict(aa, transl):
    return {"axis_angle": np.asarray(aa).tolist(), "transl": list(transl)}


@pytest.fixture
def hug_pair(tmp_path, open_body_data):
    from gnochi_core.io.examples import resolve_pose

    aa = np.asarray(resolve_pose("hug_open").axis_angle)
    bb = aa.copy()
    bb[0] = [0, np.pi, 0]
    obj = {
        "format": "gnochi-pair/1",
        "body": "open",
        "a": pose_dict(aa, [0, 0, 0]),
        "b": pose_dict(bb, [0, 0, 0.35]),
    }
    path = tmp_path / "pair.json"
    path.write_text(json.dumps(obj))
    return path, obj


def test_check_json(hug_pair, capsys):
    path, _ = hug_pair
    assert main(["check", "--pair", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("inter_cm3", "iou", "min_distance_m", "contact", "self_inter_cm3"):
        assert key in out
    assert out["inter_cm3"] > 0 and out["contact"] is True and out["min_distance_m"] < 0
    assert isinstance(out["iou"], float) and out["body"] == "open"


def test_check_npz_pair(hug_pair, tmp_path, capsys):
    from gnochi_core.io.posefile import read_pair, write_pair

    path, _ = hug_pair
    npz = write_pair(tmp_path / "pair.npz", read_pair(path))
    assert main(["check", "--pair", str(npz), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["inter_cm3"] > 0


def test_check_text(hug_pair, capsys):
    path, _ = hug_pair
    assert main(["check", "--pair", str(path), "--body", "open"]) == 0
    text = capsys.readouterr().out
    assert "intersection volume" in text and "cm³" in text and "contact" in text


def _write(tmp_path, obj, name="bad.json"):
    p = tmp_path / name
    p.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return p


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda o: o.update(format="gnochi-pair/9"), "gnochi-pair/1"),
        (lambda o: o.update(format="gnochi-pose/1"), "gnochi-pair/1"),
        (lambda o: o["a"]["axis_angle"][3].__setitem__(1, float("nan")), "NaN"),
        (lambda o: o.pop("b"), "missing field 'b'"),
        (lambda o: o["a"].pop("axis_angle"), "axis_angle"),
        (lambda o: o["b"].update(transl=[0, 0]), "transl"),
    ],
)
def test_bad_pairs_exit_2_with_one_line(hug_pair, tmp_path, capsys, mutate, message):
    _, obj = hug_pair
    obj = json.loads(json.dumps(obj))
    mutate(obj)
    path = _write(tmp_path, json.dumps(obj, allow_nan=True))
    assert main(["check", "--pair", str(path)]) == 2
    err = capsys.readouterr()
    assert err.out == ""
    lines = err.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gnochi check: error:")
    assert message in lines[0]


def test_missing_file_and_bad_voxel(hug_pair, tmp_path, capsys):
    assert main(["check", "--pair", str(tmp_path / "nope.json")]) == 2
    assert "not found" in capsys.readouterr().err
    assert main(["check", "--pair", str(_write(tmp_path, "{not json"))]) == 2
    assert "not valid JSON" in capsys.readouterr().err
    path, _ = hug_pair
    assert main(["check", "--pair", str(path), "--voxel", "0.02"]) == 2
    assert "--voxel" in capsys.readouterr().err
