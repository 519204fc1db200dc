"""Pose and pair files: round trips, hand-written dict poses, and clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gnochi_core.body.skeleton import JOINT_NAMES
from gnochi_core.io.posefile import (
    PAIR_FORMAT,
    POSE_FORMAT,
    pair_to_dict,
    parse_pair,
    parse_pose,
    pose_to_dict,
    read_pair,
    read_pose,
    write_pair,
    write_pose,
)
from gnochi_core.pose import Pair, Pose


def _pose(seed=0, body="open") -> Pose:
    rng = np.random.default_rng(seed)
    return Pose(rng.normal(scale=0.7, size=(24, 3)), rng.normal(size=3), body)


def _pair(meta=None) -> Pair:
    return Pair(_pose(1), _pose(2), "open", meta or {"archetype": "hug", "seed": 3})


def _write(path: Path, obj) -> Path:
    path.write_text(json.dumps(obj) if not isinstance(obj, str) else obj)
    return path


def _pose_dict(**kw):
    d = {
        "format": POSE_FORMAT,
        "body": "open",
        "axis_angle": [[0.0, 0.0, 0.0]] * 24,
        "transl": [0.0, 0.9, 0.0],
    }
    d.update(kw)
    return {k: v for k, v in d.items() if v is not None}


# ------------------------------------------------------------------------- round trips
def test_pose_json_round_trip(tmp_path):
    p = _pose()
    write_pose(tmp_path / "p.json", p)
    q = read_pose(tmp_path / "p.json")
    np.testing.assert_allclose(q.axis_angle, p.axis_angle, rtol=0, atol=1e-12)
    np.testing.assert_allclose(q.transl, p.transl, rtol=0, atol=1e-12)
    assert q.body == "open" and q.axis_angle.dtype == np.float64
    raw = json.loads((tmp_path / "p.json").read_text())
    assert raw["format"] == POSE_FORMAT and len(raw["axis_angle"]) == 24
    assert list(raw) == ["format", "body", "axis_angle", "transl"]
    # one joint per line, so hand edits and diffs stay readable
    assert len((tmp_path / "p.json").read_text().splitlines()) < 40
    write_pose(tmp_path / "p2.json", q)  # stable: rewriting changes nothing
    assert (tmp_path / "p2.json").read_text() == (tmp_path / "p.json").read_text()


def test_pose_npz_round_trip_is_exact(tmp_path):
    p = _pose(body="smpl")
    write_pose(tmp_path / "p.npz", p)
    assert read_pose(tmp_path / "p.npz") == p
    with np.load(tmp_path / "p.npz", allow_pickle=False) as z:
        assert str(z["format"]) == POSE_FORMAT and set(z.files) == {
            "format",
            "body",
            "axis_angle",
            "transl",
        }


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_pair_round_trip(tmp_path, suffix):
    pair = _pair()
    write_pair(tmp_path / f"pair{suffix}", pair)
    got = read_pair(tmp_path / f"pair{suffix}")
    assert got.body == "open" and got.meta == pair.meta
    for a, b in ((got.a, pair.a), (got.b, pair.b)):
        np.testing.assert_allclose(a.axis_angle, b.axis_angle, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.transl, b.transl, rtol=0, atol=1e-12)
    if suffix == ".npz":
        assert got == pair


def test_pair_json_layout(tmp_path):
    write_pair(tmp_path / "pair.json", _pair())
    raw = json.loads((tmp_path / "pair.json").read_text())
    assert raw["format"] == PAIR_FORMAT and raw["body"] == "open"
    assert raw["a"]["format"] == POSE_FORMAT and len(raw["b"]["axis_angle"]) == 24
    # inner poses may be minimal
    minimal = {
        "format": PAIR_FORMAT,
        "body": "open",
        "a": {"axis_angle": [[0, 0, 0]] * 24, "transl": [0, 0, 0]},
        "b": {"axis_angle": {"head": [0.1, 0, 0]}, "transl": [1, 0, 0]},
    }
    pair = parse_pair(minimal)
    assert pair.b.axis_angle[JOINT_NAMES.index("head"), 0] == 0.1
    assert parse_pair(pair_to_dict(pair)) == pair


def test_dict_round_trip_and_rounding():
    p = Pose(np.full((24, 3), 1e-17), np.array([-0.0, 1 / 3, 2.0]))
    d = pose_to_dict(p)
    assert d["axis_angle"][0] == [0.0, 0.0, 0.0] and d["transl"][0] == 0.0
    assert "-0.0" not in json.dumps(d)
    q = parse_pose(d)
    np.testing.assert_allclose(q.transl, p.transl, rtol=0, atol=1e-12)


def test_pose_is_frozen_and_compares_by_value():
    p = _pose()
    with pytest.raises(ValueError):
        p.axis_angle[0, 0] = 1.0
    with pytest.raises(AttributeError):
        p.body = "smpl"
    assert p == _pose() and p != _pose(5)
    assert Pose.rest().axis_angle.sum() == 0


# ---------------------------------------------------------------------- dict joint names
def test_dict_form_joint_names(tmp_path):
    obj = _pose_dict(axis_angle={"left_elbow": [0, 0, -1.2], "pelvis": [0.1, 0.2, 0.3]})
    p = read_pose(_write(tmp_path / "hand.json", obj))
    np.testing.assert_array_equal(p.axis_angle[18], [0, 0, -1.2])
    np.testing.assert_array_equal(p.axis_angle[0], [0.1, 0.2, 0.3])
    assert np.count_nonzero(p.axis_angle) == 4  # every other joint is zero


def test_unknown_joint_name_lists_valid_names(tmp_path):
    path = _write(tmp_path / "hand.json", _pose_dict(axis_angle={"left_elbw": [0, 0, 1]}))
    with pytest.raises(ValueError) as e:
        read_pose(path)
    msg = str(e.value)
    assert "hand.json" in msg and "left_elbw" in msg and "left_elbow" in msg and "right_hand" in msg


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "obj, needles",
    [
        (
            _pose_dict(format="gnochi-pose/2"),
            ["'gnochi-pose/2' is not supported", "expected gnochi-pose/1"],
        ),
        (_pose_dict(format="something"), ["'something' is not supported"]),
        (_pose_dict(format=None), ["missing field 'format'", '"format": "gnochi-pose/1"']),
        (_pose_dict(transl=None), ["missing field 'transl'"]),
        (_pose_dict(axis_angle=None), ["missing field 'axis_angle'"]),
        (_pose_dict(axis_angle=[[0, 0, 0]] * 23), ["got 23 joints", "expected 24"]),
        (
            _pose_dict(axis_angle=[[0, 0]] * 24),
            ["axis_angle[0] (pelvis) must be a list of 3 numbers"],
        ),
        (
            _pose_dict(axis_angle=[[0, 0, 0]] * 4 + [[0, "x", 0]] + [[0, 0, 0]] * 19),
            ["axis_angle[4] (left_knee)[1] is 'x', not a number"],
        ),
        (
            _pose_dict(axis_angle=[[0, 0, 0]] * 23 + [[0, None, 0]]),
            ["right_hand)[1] is None, not a number"],
        ),
        (_pose_dict(transl=[0, True, 0]), ["transl[1] is True, not a number"]),
        (_pose_dict(transl=[0, 1]), ["transl must be a list of 3 numbers"]),
        (_pose_dict(axis_angle="zero"), ["axis_angle must be a list of 24"]),
        (_pose_dict(body=""), ["body must be a non-empty string"]),
        ([1, 2, 3], ["must be a JSON object"]),
    ],
)
def test_bad_pose_json(tmp_path, obj, needles):
    path = _write(tmp_path / "bad.json", obj)
    with pytest.raises(ValueError) as e:
        read_pose(path)
    for n in needles:
        assert n in str(e.value), (n, str(e.value))
    assert str(path) in str(e.value)


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_nan_inf_are_refused(tmp_path, literal):
    text = json.dumps(_pose_dict(transl=[0, 0, 0])).replace("[0, 0, 0]}", f"[0, {literal}, 0]}}")
    assert literal in text
    with pytest.raises(ValueError, match=r"transl\[1\] is .*must be finite"):
        read_pose(_write(tmp_path / "nan.json", text))
    aa = np.zeros((24, 3))
    aa[3, 2] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        Pose(aa, np.zeros(3))


def test_invalid_json_syntax(tmp_path):
    with pytest.raises(ValueError, match=r"bad\.json: not valid JSON .* line 1"):
        read_pose(_write(tmp_path / "bad.json", '{"format": "gnochi-pose/1",'))


def test_pose_where_pair_expected_and_vice_versa(tmp_path):
    pose_path = write_pose(tmp_path / "pose.json", _pose())
    pair_path = write_pair(tmp_path / "pair.json", _pair())
    with pytest.raises(
        ValueError, match=r"pose\.json: this is a pose file \(gnochi-pose/1\), but a pair"
    ):
        read_pair(pose_path)
    with pytest.raises(
        ValueError, match=r"pair\.json: this is a pair file \(gnochi-pair/1\), but a pose"
    ):
        read_pose(pair_path)
    write_pose(tmp_path / "pose.npz", _pose())
    write_pair(tmp_path / "pair.npz", _pair())
    with pytest.raises(ValueError, match="this is a pose file"):
        read_pair(tmp_path / "pose.npz")
    with pytest.raises(ValueError, match="this is a pair file"):
        read_pose(tmp_path / "pair.npz")
    # without a format string, the keys give it away
    obj = pair_to_dict(_pair())
    del obj["format"]
    with pytest.raises(ValueError, match="it looks like a pair"):
        read_pose(_write(tmp_path / "noformat.json", obj))


def test_bad_pairs(tmp_path):
    obj = pair_to_dict(_pair())
    obj["format"] = "gnochi-pair/9"
    with pytest.raises(
        ValueError, match="'gnochi-pair/9' is not supported; expected gnochi-pair/1"
    ):
        read_pair(_write(tmp_path / "p.json", obj))
    obj = pair_to_dict(_pair())
    del obj["b"]
    with pytest.raises(ValueError, match="missing field 'b'"):
        read_pair(_write(tmp_path / "p.json", obj))
    obj = pair_to_dict(_pair())
    obj["a"]["transl"] = [0, 0]
    with pytest.raises(ValueError, match=r"a\.transl must be a list of 3 numbers"):
        read_pair(_write(tmp_path / "p.json", obj))
    obj = pair_to_dict(_pair())
    obj["b"]["body"] = "smpl"
    with pytest.raises(ValueError, match="both people must use the same body"):
        read_pair(_write(tmp_path / "p.json", obj))
    obj = pair_to_dict(_pair())
    obj["a"]["format"] = "gnochi-pose/3"
    with pytest.raises(ValueError, match="'gnochi-pose/3' is not supported"):
        read_pair(_write(tmp_path / "p.json", obj))
    with pytest.raises(ValueError, match="both people must share one body"):
        Pair(_pose(body="open"), _pose(body="smpl"), "open")


def test_bad_npz(tmp_path):
    np.savez(
        tmp_path / "v2.npz",
        format=np.array("gnochi-pose/2"),
        axis_angle=np.zeros((24, 3)),
        transl=np.zeros(3),
    )
    with pytest.raises(
        ValueError, match="'gnochi-pose/2' is not supported; expected gnochi-pose/1"
    ):
        read_pose(tmp_path / "v2.npz")
    np.savez(
        tmp_path / "shape.npz",
        format=np.array(POSE_FORMAT),
        axis_angle=np.zeros((22, 3)),
        transl=np.zeros(3),
    )
    with pytest.raises(
        ValueError, match=r"shape\.npz: axis_angle must have shape \(24, 3\), got \(22, 3\)"
    ):
        read_pose(tmp_path / "shape.npz")
    aa = np.zeros((24, 3))
    aa[1, 1] = np.inf
    np.savez(tmp_path / "inf.npz", format=np.array(POSE_FORMAT), axis_angle=aa, transl=np.zeros(3))
    with pytest.raises(ValueError, match="axis_angle contains NaN or inf"):
        read_pose(tmp_path / "inf.npz")
    np.savez(tmp_path / "notransl.npz", format=np.array(POSE_FORMAT), axis_angle=np.zeros((24, 3)))
    with pytest.raises(ValueError, match="missing field 'transl'"):
        read_pose(tmp_path / "notransl.npz")
    np.savez(
        tmp_path / "obj.npz",
        format=np.array(POSE_FORMAT),
        axis_angle=np.array([None] * 72, dtype=object).reshape(24, 3),
        transl=np.zeros(3),
    )
    with pytest.raises(
        ValueError, match="obj.npz: .*pickled Python objects, which GNOCHI never loads"
    ):
        read_pose(tmp_path / "obj.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="junk.npz"):
        read_pose(tmp_path / "junk.npz")


def test_paths_and_types(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.json"):
        read_pose(tmp_path / "nope.json")
    with pytest.raises(ValueError, match=r"must end in \.json or \.npz"):
        read_pose(tmp_path / "pose.txt")
    with pytest.raises(ValueError, match="needs a Pose"):
        write_pose(tmp_path / "p.json", {"axis_angle": []})
    with pytest.raises(ValueError, match=r"axis_angle must have shape \(24, 3\)"):
        Pose(np.zeros((21, 3)), np.zeros(3))


def test_unknown_fields_warn(tmp_path):
    with pytest.warns(UserWarning, match=r"ignoring unknown fields \['frame'\]"):
        read_pose(_write(tmp_path / "p.json", _pose_dict(frame=12)))


def test_writes_are_atomic(tmp_path, monkeypatch):
    path = write_pose(tmp_path / "p.json", _pose())
    before = path.read_text()

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr("gnochi_core.util.files.os.replace", boom)
    with pytest.raises(RuntimeError):
        write_pose(path, _pose(9))
    assert path.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.json"]  # no temp file left


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_numpy_meta_is_written_as_plain_json(tmp_path, suffix):
    pair = Pair(_pose(1), _pose(2), meta={"seed": np.int64(4), "score": np.float32(0.5)})
    got = read_pair(write_pair(tmp_path / f"p{suffix}", pair))
    assert got.meta == {"seed": 4, "score": 0.5}
