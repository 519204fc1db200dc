"""Single-performer BVH takes as poses on our body (numpy only).

The one path from a BVH file to our poses, shared by ``gnochi pose import-bvh``, ``gnochi
generate --pose take.bvh``, the shipped real pose set (``scripts/make_real_poses.py``) and the
two-person import (`gnochi_core.dataset.bvh_pairs`):

1. `load_take` reads and parses the file (`gnochi_core.io.bvh.read_bvh`) and refuses one with
   no motion frames.
2. `bvh_rig` turns it into a `Rig` plus per-frame bone frames (`bvh_to_rig`) and picks the bone
   map from the bone names (`detect_bone_map`: CMU/cgspeed, Mixamo, MPFB, Rigify, SMPL, ...).
3. `import_bvh` retargets the chosen frames onto a body with the `Retargeter`;
   `import_bvh_poses` returns them as `Pose` objects.

`select_frames` checks frame indices (0-based) against a take, and `normalize_pose` stands a
pose on the floor at the origin facing +Z.

Bad input raises ValueError (FileNotFoundError for a missing file) naming the file and the fix:
a truncated or malformed file (the parser's line and what it expected), zero frames, a frame
out of range (with the valid range), or a skeleton that no bone-map preset fits (the bones the
closest preset lacks, and the presets tried).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gnochi_core.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from gnochi_core.io.bvh import Bvh, bvh_to_rig, read_bvh
from gnochi_core.pose import Pose
from gnochi_core.rig.bone_maps import detect_bone_map
from gnochi_core.rig.retarget import Retargeter

__all__ = [
    "as_body",
    "pose_body_name",
    "load_take",
    "bvh_rig",
    "select_frames",
    "import_bvh",
    "import_bvh_poses",
    "normalize_pose",
    "heading_angle",
    "frame_names",
]

# Parser messages that mean the file stops before its declared end.
_TRUNCATED = ("ends early", "frames, found", "values; the hierarchy declares")


def as_body(body):
    """A `Body` from a Body, a `BodyData` or a body spec ("open", "smpl", a file path)."""
    from gnochi_core.body.data import BodyData
    from gnochi_core.body.model import Body

    if isinstance(body, Body):
        return body
    if isinstance(body, BodyData):
        return Body(body)
    from gnochi_core.body.registry import load_body_data

    return Body(load_body_data(body))


def pose_body_name(body, body_name: str | None = None) -> str:
    """The ``body`` field of poses on `body` (a `Body`): `body_name` when given, else the body's
    kind, "open" or "smpl" (any other body file counts as "open")."""
    if body_name:
        return str(body_name)
    kind = getattr(body.data, "kind", "open")
    return kind if kind in ("open", "smpl") else "open"


def load_take(path) -> Bvh:
    """Read and parse a BVH file; ValueError for a malformed or truncated file or zero frames."""
    path = Path(path)
    try:
        bvh = read_bvh(path)
    except ValueError as e:
        msg = str(e)
        if any(t in msg for t in _TRUNCATED):
            msg += "; the file looks truncated or damaged: export or copy the take again"
        raise ValueError(msg) from None
    if bvh.num_frames == 0:
        raise ValueError(
            f"{path}: the take has no motion frames ('Frames: 0'); export it with "
            "at least one frame"
        )
    return bvh


def bvh_rig(bvh: Bvh, *, source="<bvh>", mapping=None, scale="auto", up="y"):
    """``(rig, pose_world (F, J, 4, 4), preset, mapping)`` for a parsed take.

    mapping: a bone map ``{smpl_joint: bone}`` (preset "custom"), or None to detect one; a
    skeleton that no preset fits raises ValueError naming `source` and what was expected.
    scale, up: as `bvh_to_rig`.
    """
    rig, W = bvh_to_rig(bvh, scale=scale, up=up, name=Path(str(source)).stem)
    if mapping is not None:
        return rig, W, "custom", mapping
    try:
        preset, mapping = detect_bone_map(rig.names, rig.parent_names())
    except ValueError as e:
        raise ValueError(f"{source}: no recognisable human skeleton: {e}") from None
    return rig, W, preset, mapping


def select_frames(frames, num_frames: int, source="<bvh>", what: str = "frame") -> np.ndarray:
    """Frame indices (0-based) as an int array, checked against a take of `num_frames` frames.

    frames: None (every frame), an int, or a sequence of ints. what: how the message names
    them (a CLI passes its flag, e.g. "--frames"). ValueError gives the valid range.
    """
    if frames is None:
        return np.arange(num_frames, dtype=np.int64)
    idx = np.atleast_1d(np.asarray(frames))
    if idx.size == 0:
        raise ValueError(f"{source}: {what} selects no frames")
    if idx.ndim != 1 or idx.dtype.kind not in "iu":
        raise ValueError(f"{source}: {what} must be whole frame numbers, got {frames!r}")
    idx = idx.astype(np.int64)
    if len(idx) == 0:
        raise ValueError(f"{source}: {what} selects no frames")
    bad = idx[(idx < 0) | (idx >= num_frames)]
    if len(bad):
        valid = "0" if num_frames == 1 else f"0-{num_frames - 1}"
        raise ValueError(
            f"{source}: {what} {int(bad[0])} is out of range: the take has "
            f"{num_frames} frame{'s' if num_frames != 1 else ''}, so valid frames "
            f"are {valid} (0-based)"
        )
    return idx


def import_bvh(
    path,
    body,
    *,
    mapping=None,
    scale="auto",
    up="y",
    frames=None,
    ground_scale=None,
    bvh: Bvh | None = None,
):
    """One BVH file onto our body: ``(axis_angle (F, 24, 3), transl (F, 3), info)``.

    body: a Body, BodyData or body spec. mapping: a bone map, or None to detect one. frames:
    indices to keep (None: all; checked by `select_frames`). ground_scale: see `Retargeter`.
    bvh: the already parsed contents of `path`, to skip reading it again. info: {"preset",
    "mapping", "frame_time", "scale", "leg_ratio", "num_frames", "frames"}. The poses keep the
    take's own placement (root trajectory scaled by the leg-length ratio, feet on the floor).
    """
    bvh = load_take(path) if bvh is None else bvh
    rig, W, preset, mapping = bvh_rig(bvh, source=path, mapping=mapping, scale=scale, up=up)
    idx = select_frames(frames, bvh.num_frames, path)
    try:
        rt = Retargeter(rig, mapping, as_body(body), ground_scale=ground_scale)
    except ValueError as e:
        if "not upright" not in str(e):
            raise ValueError(f"{path}: {e}") from None
        other = "z" if up == "y" else "y"
        raise ValueError(
            f"{path}: the skeleton is not upright when read as {up.upper()}-up; if the "
            f"file is {other.upper()}-up (as Blender exports), read it with --up {other}"
        ) from None
    aa, transl = rt.to_smpl(W[idx])
    return (
        aa,
        transl,
        {
            "preset": preset,
            "mapping": rt.mapping,
            "frame_time": bvh.frame_time,
            "scale": rig.meta["bvh_scale_m_per_unit"],
            "leg_ratio": rt.scale,
            "num_frames": bvh.num_frames,
            "frames": idx.tolist(),
        },
    )


def import_bvh_poses(
    path,
    body="open",
    *,
    frames=None,
    at_origin: bool = False,
    body_name: str | None = None,
    **kwargs,
) -> tuple[list[Pose], dict]:
    """Frames of a single-performer take as Poses: ``(poses, info)`` (`import_bvh`'s info).

    at_origin: `normalize_pose` each one (facing +Z, pelvis above the origin, lowest vertex on
    y = 0) instead of keeping the take's placement. body_name: the poses' ``body`` field
    (default: the body's kind, "open" or "smpl"). Other keywords go to `import_bvh`.
    """
    body = as_body(body)
    aa, transl, info = import_bvh(path, body, frames=frames, **kwargs)
    name = pose_body_name(body, body_name)
    poses = [Pose(a, t, name) for a, t in zip(aa, transl)]
    if at_origin:
        poses = [normalize_pose(p, body) for p in poses]
    return poses, info


def heading_angle(root_matrix) -> np.ndarray:
    """The yaw (radians, about +Y) of the rotation about Y nearest each (..., 3, 3) root
    rotation: ``argmax_t trace(R_y(t)^T R)``. It reads the pelvis's forward and lateral axes
    together, so a pelvis pitched (bending, sitting) or rolled still has a clear heading."""
    R = np.asarray(root_matrix, dtype=np.float64)
    return np.arctan2(R[..., 0, 2] - R[..., 2, 0], R[..., 0, 0] + R[..., 2, 2])


def normalize_pose(pose: Pose, body) -> Pose:
    """`pose` turned about the vertical and moved so that it faces +Z with its pelvis joint
    above the origin and its lowest vertex on y = 0. The root's yaw (`heading_angle`) and the
    horizontal translation are removed; its pitch and roll, and every other joint, are kept."""
    body = as_body(body)
    R0 = axis_angle_to_matrix(pose.axis_angle[0])
    t = -heading_angle(R0)
    c, s = np.cos(t), np.sin(t)
    Ry = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    aa = np.array(pose.axis_angle)
    aa[0] = matrix_to_axis_angle(Ry @ R0)
    j0 = body.rest_joints()[0]
    pelvis = Ry @ (j0 + pose.transl)
    transl = np.array([-j0[0], pelvis[1] - j0[1], -j0[2]])
    low = float(body.forward(aa, transl).vertices[:, 1].min())
    transl[1] -= low
    return Pose(aa, transl, pose.body)


def frame_names(stem: str, frames, num_frames: int) -> list[str]:
    """File stems ``{stem}_f{frame}`` for frames of a take, the frame number zero-padded to the
    width of the take's last frame (``05_03_f0`` in a 6-frame take, ``walk_f0012`` in a
    4,000-frame one), so the files sort in frame order."""
    width = len(str(max(int(num_frames) - 1, 0)))
    return [f"{stem}_f{int(f):0{width}d}" for f in frames]
