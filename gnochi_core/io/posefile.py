"""Pose and pair files: ``gnochi-pose/1`` and ``gnochi-pair/1`` as JSON or .npz.

Pose JSON::

    {"format": "gnochi-pose/1", "body": "open",
     "axis_angle": [[x, y, z] x 24], "transl": [x, y, z]}

``axis_angle`` (24, 3) radians, parent-local, SMPL joint order (joint 0 = global
orientation); ``transl`` (3,) metres, SMPL frame. Hand-written files may give ``axis_angle``
as ``{joint_name: [x, y, z]}``; joints left out are zero. ``body`` defaults to ``"open"``.

Pair JSON: ``{"format": "gnochi-pair/1", "body": "open", "a": <pose>, "b": <pose>,
"meta": {...}}`` with both poses in world coordinates; the inner poses may omit ``format``
and ``body``. Pair .npz keys: ``format, body, a_axis_angle, a_transl, b_axis_angle,
b_transl`` (and ``meta`` as a JSON string).

Writes are atomic. JSON floats are rounded to 12 decimals, so read(write(x)) matches x to
1e-12; .npz is exact.

A file never chooses which other files get loaded: its ``body`` names a registered body
(`FILE_BODIES`: "open", "smpl"), never a path; a body file comes from the command line
(``--body FILE``) or the environment (``$GNOCHI_SMPL_PATH``). Translations beyond
`MAX_TRANSL_M` (1 km) from the origin are refused: there the float32 meshes and the metres
voxel lattice collapse.
"""

from __future__ import annotations

import json
import math
import numbers
import warnings
from pathlib import Path

import numpy as np

from gnochi_core.body.skeleton import JOINT_NAMES, NUM_JOINTS, joint_index
from gnochi_core.pose import Pair, Pose
from gnochi_core.util.files import atomic_write_npz, atomic_write_text, read_json, read_npz

__all__ = [
    "POSE_FORMAT",
    "PAIR_FORMAT",
    "Pose",
    "Pair",
    "parse_pose",
    "pose_to_dict",
    "parse_pair",
    "pair_to_dict",
    "read_pose",
    "write_pose",
    "read_pair",
    "write_pair",
    "FILE_BODIES",
    "MAX_TRANSL_M",
]

POSE_FORMAT = "gnochi-pose/1"
PAIR_FORMAT = "gnochi-pair/1"
_DECIMALS = 12
_POSE_KEYS = {"format", "body", "axis_angle", "transl"}
_PAIR_KEYS = {"format", "body", "a", "b", "meta"}
#: The body names a pose or pair file may give (`gnochi_core.body.registry`).
FILE_BODIES = ("open", "smpl")
#: The largest |transl| component (m) a pose or pair file may hold.
MAX_TRANSL_M = 1000.0


# ----------------------------------------------------------------------------- parsing
def _fail(source: str | None, msg: str):
    raise ValueError(f"{source}: {msg}" if source else msg)


def _check_body(body, source: str | None, where: str = "body") -> str:
    """`body` when it is a registered body name; ValueError otherwise (a path never loads)."""
    if not isinstance(body, str) or not body:
        _fail(source, f'{where} must be a non-empty string such as "open", got {body!r}')
    if body not in FILE_BODIES:
        _fail(
            source,
            f"{where} {body!r} is not a registered body ({', '.join(map(repr, FILE_BODIES))}); "
            "a file names its body and never gives a path to one: pass a body file on the "
            "command line with --body FILE (or set $GNOCHI_SMPL_PATH for 'smpl')",
        )
    return body


def _check_transl(t, source: str | None, where: str = "transl"):
    """`t` (3,) when every component is within `MAX_TRANSL_M`; ValueError otherwise."""
    far = float(np.max(np.abs(np.asarray(t, dtype=np.float64))))
    if far > MAX_TRANSL_M:
        _fail(
            source,
            f"{where} lies {far:.4g} m from the origin, beyond the {MAX_TRANSL_M:g} m (1 km) "
            "a pose may be placed at; is the file in millimetres or centimetres? give metres",
        )
    return t


def _check_format(obj: dict, expected: str, other: str, source: str | None, *, required=True):
    fmt = obj.get("format")
    if fmt is None:
        if not required:
            return
        hint = ""
        if expected == POSE_FORMAT and {"a", "b"} <= set(obj):
            hint = f" (it looks like a pair: use it where a pair is expected, with {other!r})"
        elif expected == PAIR_FORMAT and "axis_angle" in obj:
            hint = (
                f" (it looks like a single pose: use it where a pose is expected, with {other!r})"
            )
        _fail(source, f'missing field \'format\'; add "format": "{expected}"{hint}')
    if fmt == expected:
        return
    kind = "pose" if expected == POSE_FORMAT else "pair"
    if fmt == other:
        other_kind = "pair" if kind == "pose" else "pose"
        _fail(
            source,
            f"this is a {other_kind} file ({other}), but a {kind} file ({expected}) is "
            f"expected here; pass a {kind} file, or read it as a {other_kind}",
        )
    _fail(source, f"{fmt!r} is not supported; expected {expected}")


def _number(x, where: str, source: str | None) -> float:
    if isinstance(x, bool) or not isinstance(x, (numbers.Real, np.floating, np.integer)):
        _fail(source, f"{where} is {x!r}, not a number")
    v = float(x)
    if not math.isfinite(v):
        _fail(source, f"{where} is {v}, must be finite (no NaN or inf)")
    return v


def _vec3(v, where: str, source: str | None) -> list[float]:
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        _fail(source, f"{where} must be a list of 3 numbers [x, y, z], got {v!r}")
    return [_number(x, f"{where}[{i}]", source) for i, x in enumerate(v)]


def _parse_axis_angle(aa, source: str | None, prefix: str) -> np.ndarray:
    out = np.zeros((NUM_JOINTS, 3))
    if isinstance(aa, dict):
        for name, v in aa.items():
            try:
                j = joint_index(str(name))
            except ValueError as e:
                _fail(source, f"{prefix}axis_angle: {e}")
            out[j] = _vec3(v, f"{prefix}axis_angle[{name!r}]", source)
        return out
    if isinstance(aa, np.ndarray):
        aa = aa.tolist()
    if not isinstance(aa, (list, tuple)):
        _fail(
            source,
            f"{prefix}axis_angle must be a list of 24 [x, y, z] or a dict "
            f"{{joint_name: [x, y, z]}}, got {type(aa).__name__}",
        )
    if len(aa) != NUM_JOINTS:
        _fail(
            source,
            f"{prefix}axis_angle must have shape (24, 3): got {len(aa)} joints, "
            f"expected 24 in SMPL order ({', '.join(JOINT_NAMES[:3])}, ...)",
        )
    for j, v in enumerate(aa):
        out[j] = _vec3(v, f"{prefix}axis_angle[{j}] ({JOINT_NAMES[j]})", source)
    return out


def parse_pose(
    obj: dict,
    *,
    source: str | None = None,
    default_body: str = "open",
    require_format: bool = True,
    _prefix: str = "",
) -> Pose:
    """A Pose from a decoded gnochi-pose/1 dict; ValueError names `source` and the problem."""
    if not isinstance(obj, dict):
        _fail(source, f"{_prefix or 'a pose '}must be a JSON object, got {type(obj).__name__}")
    _check_format(obj, POSE_FORMAT, PAIR_FORMAT, source, required=require_format)
    for key in ("axis_angle", "transl"):
        if key not in obj:
            _fail(
                source,
                f"missing field '{_prefix}{key}'; a pose needs \"axis_angle\" "
                '(24 x [x, y, z] radians) and "transl" ([x, y, z] metres)',
            )
    extra = sorted(set(obj) - _POSE_KEYS)
    if extra:
        warnings.warn(f"{source or 'pose'}: ignoring unknown fields {extra}", stacklevel=3)
    body = _check_body(obj.get("body", default_body), source, f"{_prefix}body")
    aa = _parse_axis_angle(obj["axis_angle"], source, _prefix)
    transl = _check_transl(
        _vec3(obj["transl"], f"{_prefix}transl", source), source, f"{_prefix}transl"
    )
    return Pose(aa, np.asarray(transl), body)


def _round(x: float) -> float:
    r = round(float(x), _DECIMALS)
    return 0.0 if r == 0 else r  # no "-0.0"


def pose_to_dict(pose: Pose) -> dict:
    """The gnochi-pose/1 dict (list form, floats rounded to 12 decimals)."""
    return {
        "format": POSE_FORMAT,
        "body": pose.body,
        "axis_angle": [[_round(x) for x in row] for row in pose.axis_angle],
        "transl": [_round(x) for x in pose.transl],
    }


def parse_pair(obj: dict, *, source: str | None = None) -> Pair:
    """A Pair from a decoded gnochi-pair/1 dict."""
    if not isinstance(obj, dict):
        _fail(source, f"a pair must be a JSON object, got {type(obj).__name__}")
    _check_format(obj, PAIR_FORMAT, POSE_FORMAT, source)
    for key in ("a", "b"):
        if key not in obj:
            _fail(source, f'missing field \'{key}\'; a pair needs two poses "a" and "b"')
    extra = sorted(set(obj) - _PAIR_KEYS)
    if extra:
        warnings.warn(f"{source or 'pair'}: ignoring unknown fields {extra}", stacklevel=2)
    body = _check_body(obj.get("body", "open"), source)
    meta = obj.get("meta", {})
    if not isinstance(meta, dict):
        _fail(source, f"meta must be a JSON object, got {type(meta).__name__}")
    poses = {}
    for key in ("a", "b"):
        p = parse_pose(
            obj[key], source=source, default_body=body, require_format=False, _prefix=f"{key}."
        )
        if p.body != body:
            _fail(
                source,
                f"{key}.body is {p.body!r} but the pair's body is {body!r}; both "
                "people must use the same body",
            )
        poses[key] = p
    return Pair(poses["a"], poses["b"], body, dict(meta))


def pair_to_dict(pair: Pair) -> dict:
    out = {
        "format": PAIR_FORMAT,
        "body": pair.body,
        "a": pose_to_dict(pair.a),
        "b": pose_to_dict(pair.b),
    }
    if pair.meta:
        out["meta"] = pair.meta
    return out


# --------------------------------------------------------------------------- JSON text
def _dumps(obj, indent: int = 0) -> str:
    """JSON with one small number list per line (24 joints read as 24 lines)."""
    pad, inner = " " * indent, " " * (indent + 1)
    if isinstance(obj, dict) and obj:
        items = [f"{inner}{json.dumps(str(k))}: {_dumps(v, indent + 1)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(obj, list) and any(isinstance(v, (list, dict)) for v in obj):
        return "[\n" + ",\n".join(inner + _dumps(v, indent + 1) for v in obj) + "\n" + pad + "]"
    return json.dumps(obj, allow_nan=False, default=_json_default)


def _json_default(x):
    """numpy scalars and arrays in `meta` become plain JSON numbers and lists."""
    if isinstance(x, (np.generic, np.ndarray)):
        return x.tolist()
    raise TypeError(f"pair meta value {x!r} ({type(x).__name__}) is not JSON-serializable")


def _write_json(path: Path, obj: dict) -> Path:
    text = _dumps(obj) + "\n"
    return atomic_write_text(path, text)


def _read_json(path: Path) -> dict:
    return read_json(path, "pose or pair file")


def _suffix(path: Path, what: str) -> str:
    s = path.suffix.lower()
    if s not in (".json", ".npz"):
        raise ValueError(f"{path}: a {what} file must end in .json or .npz, not {s or '(none)'!r}")
    return s


# ---------------------------------------------------------------------------- npz files
def _npz_dict(path: Path) -> dict:
    return read_npz(
        path, "pose or pair .npz", "re-create it (gnochi_core.io.posefile.write_pose / write_pair)"
    )


def _npz_str(z: dict, key: str, default=None):
    if key not in z:
        return default
    a = z[key]
    if a.shape != () or a.dtype.kind not in "US":
        return a.tolist()  # let the format checks report a wrong value
    return str(a)


def _npz_array(z: dict, key: str, shape: tuple, source: str) -> np.ndarray:
    if key not in z:
        _fail(source, f"missing field '{key}'")
    a = z[key]
    if a.dtype.kind not in "iuf":
        _fail(source, f"{key} must be numeric, got dtype {a.dtype}")
    if a.shape != shape:
        _fail(source, f"{key} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        _fail(source, f"{key} contains NaN or inf")
    return a.astype(np.float64)


def _npz_format(z: dict, expected: str, other: str, source: str):
    if "format" in z:
        probe = {"format": _npz_str(z, "format")}
    else:  # let _check_format name the missing field and guess pose vs pair from the keys
        probe = {"a": 1, "b": 1} if "a_axis_angle" in z else {}
        if "axis_angle" in z:
            probe["axis_angle"] = 1
    _check_format(probe, expected, other, source)


def _npz_open(path: Path, expected: str, other: str) -> tuple[dict, str, str]:
    """(fields, source, body) of a pose or pair .npz: its format checked as `expected`, and
    its body (default "open") a non-empty string."""
    z = _npz_dict(path)
    src = str(path)
    _npz_format(z, expected, other, src)
    return z, src, _check_body(_npz_str(z, "body", "open"), src)


# ------------------------------------------------------------------------------- public
def read_pose(path: str | Path) -> Pose:
    """Read a gnochi-pose/1 .json or .npz file."""
    path = Path(path)
    if _suffix(path, "pose") == ".json":
        return parse_pose(_read_json(path), source=str(path))
    z, src, body = _npz_open(path, POSE_FORMAT, PAIR_FORMAT)
    transl = _check_transl(_npz_array(z, "transl", (3,), src), src)
    return Pose(_npz_array(z, "axis_angle", (NUM_JOINTS, 3), src), transl, body)


def write_pose(path: str | Path, pose: Pose) -> Path:
    """Write a Pose atomically as .json (rounded to 1e-12) or .npz (exact)."""
    path = Path(path)
    if not isinstance(pose, Pose):
        raise ValueError(f"write_pose needs a Pose, got {type(pose).__name__}")
    if _suffix(path, "pose") == ".json":
        return _write_json(path, pose_to_dict(pose))
    return atomic_write_npz(
        path,
        format=np.array(POSE_FORMAT),
        body=np.array(pose.body),
        axis_angle=pose.axis_angle,
        transl=pose.transl,
    )


def read_pair(path: str | Path) -> Pair:
    """Read a gnochi-pair/1 .json or .npz file (world coordinates)."""
    path = Path(path)
    if _suffix(path, "pair") == ".json":
        return parse_pair(_read_json(path), source=str(path))
    z, src, body = _npz_open(path, PAIR_FORMAT, POSE_FORMAT)
    meta = {}
    if "meta" in z:
        try:
            meta = json.loads(_npz_str(z, "meta"))
        except (TypeError, json.JSONDecodeError):
            _fail(src, "meta must be a JSON object string")
        if not isinstance(meta, dict):
            _fail(src, "meta must be a JSON object string")
    poses = [
        Pose(
            _npz_array(z, f"{k}_axis_angle", (NUM_JOINTS, 3), src),
            _check_transl(_npz_array(z, f"{k}_transl", (3,), src), src, f"{k}_transl"),
            body,
        )
        for k in ("a", "b")
    ]
    return Pair(poses[0], poses[1], body, meta)


def write_pair(path: str | Path, pair: Pair) -> Path:
    """Write a Pair atomically as .json or .npz."""
    path = Path(path)
    if not isinstance(pair, Pair):
        raise ValueError(f"write_pair needs a Pair, got {type(pair).__name__}")
    if _suffix(path, "pair") == ".json":
        return _write_json(path, pair_to_dict(pair))
    return atomic_write_npz(
        path,
        format=np.array(PAIR_FORMAT),
        body=np.array(pair.body),
        a_axis_angle=pair.a.axis_angle,
        a_transl=pair.a.transl,
        b_axis_angle=pair.b.axis_angle,
        b_transl=pair.b.transl,
        meta=np.array(json.dumps(pair.meta, sort_keys=True, default=_json_default)),
    )
