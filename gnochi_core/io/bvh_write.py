"""BVH writing: a `Bvh` as text, and poses of a rig or of the SMPL body as BVH motion."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gnochi_core.io.bvh import Bvh, matrix_to_euler
from gnochi_core.rig.frames import nearest_rotation
from gnochi_core.rig.skeleton import Rig, smpl_pose_world, smpl_rig
from gnochi_core.util.arrays import check_array
from gnochi_core.util.files import atomic_write_text

__all__ = ["format_bvh", "write_bvh", "bvh_from_pose", "bvh_from_smpl"]


# ------------------------------------------------------------------------------ writing
def format_bvh(bvh: Bvh, decimals: int = 9) -> str:
    """BVH text (tabs, one frame per line, `decimals` digits after the point)."""
    fmt = f"{{:.{decimals}f}}"

    def num(v) -> str:
        s = fmt.format(float(v))
        return "0" if float(s) == 0 else s.rstrip("0").rstrip(".") if "." in s else s

    out = ["HIERARCHY"]
    children = [[] for _ in bvh.names]
    for j, p in enumerate(bvh.parents):
        if p >= 0:
            children[p].append(j)

    def emit(j: int, depth: int):
        pad = "\t" * depth
        out.append(f"{pad}{'ROOT' if bvh.parents[j] < 0 else 'JOINT'} {bvh.names[j]}")
        out.append(pad + "{")
        out.append(f"{pad}\tOFFSET " + " ".join(num(v) for v in bvh.offsets[j]))
        if bvh.channels[j]:
            out.append(f"{pad}\tCHANNELS {len(bvh.channels[j])} " + " ".join(bvh.channels[j]))
        for c in children[j]:
            emit(c, depth + 1)
        if j in bvh.end_sites:
            out.extend(
                [
                    f"{pad}\tEnd Site",
                    f"{pad}\t{{",
                    f"{pad}\t\tOFFSET " + " ".join(num(v) for v in bvh.end_sites[j]),
                    f"{pad}\t}}",
                ]
            )
        out.append(pad + "}")

    for j in np.flatnonzero(bvh.parents < 0):
        emit(int(j), 0)
    out += ["MOTION", f"Frames: {bvh.num_frames}", f"Frame Time: {bvh.frame_time:.10g}"]
    out += [" ".join(num(v) for v in row) for row in bvh.motion]
    return "\n".join(out) + "\n"


def write_bvh(path: str | Path, bvh: Bvh, decimals: int = 9) -> Path:
    """Write `bvh` atomically (`bvh_from_pose` builds one from any rig's pose)."""
    return atomic_write_text(path, format_bvh(bvh, decimals))


def bvh_from_pose(
    rig: Rig,
    pose_world,
    *,
    frame_time: float = 1.0 / 30.0,
    order="ZXY",
    position_joints=None,
    end_length: float = 0.0,
) -> Bvh:
    """A BVH that moves like `rig` posed by `pose_world` (F, J, 4, 4) (or (J, 4, 4), one frame).

    The BVH skeleton is world-aligned at rest with offsets from the rig's rest heads (BVH has no
    rest orientations), so each joint's BVH rotation is the parent-local part of the bones'
    world deltas ``D = P Rs^T``: ``R_j = D_parent^T D_j``. order: one Tait-Bryan order for all
    rotation channels, or one per joint. position_joints: joints given 6 channels (default: the
    roots); their position channels hold the local translation (``D_parent^T (head - head_p)``).
    Leaves get an End Site from `rig.tails`, or `end_length` along the parent bone when the rig
    has none (0: no End Site). Writes the rig's own units and frame (ours is Y up, as BVH).
    """
    P = check_array("pose_world", pose_world, (rig.num_bones, 4, 4))
    if P.ndim == 3:
        P = P[None]
    nj = rig.num_bones
    orders = [order] * nj if isinstance(order, str) else list(order)
    if len(orders) != nj:
        raise ValueError(f"order: {len(orders)} entries for {nj} joints")
    pos_joints = set(
        np.flatnonzero(rig.parents < 0).tolist()
        if position_joints is None
        else [rig.index(j) if isinstance(j, str) else int(j) for j in position_joints]
    )
    # Re-index so that parents come first (BVH file order)
    order_idx = list(rig.order)
    new = {b: i for i, b in enumerate(order_idx)}
    parents = np.array([new[rig.parents[b]] if rig.parents[b] >= 0 else -1 for b in order_idx])
    heads = rig.heads[order_idx]
    offsets = np.array([heads[i] - (heads[p] if p >= 0 else 0.0) for i, p in enumerate(parents)])
    D = nearest_rotation(P[..., order_idx, :3, :3]) @ np.swapaxes(
        rig.rest[order_idx, :3, :3], -1, -2
    )
    pos = P[..., :3, 3][..., order_idx, :]
    cols, chans = [], []
    for i, b in enumerate(order_idx):
        p = parents[i]
        Dp = D[:, p] if p >= 0 else np.eye(3)
        local = np.swapaxes(Dp, -1, -2) @ D[:, i]
        o = orders[b].upper()
        ch = []
        if b in pos_joints:
            t = pos[:, i] - (pos[:, p] if p >= 0 else 0.0)
            t = (np.swapaxes(Dp, -1, -2) @ t[..., None])[..., 0]
            cols += [t[:, 0], t[:, 1], t[:, 2]]
            ch += ["Xposition", "Yposition", "Zposition"]
        e = matrix_to_euler(local, o)
        cols += [e[:, 0], e[:, 1], e[:, 2]]
        ch += [f"{a}rotation" for a in o]
        chans.append(tuple(ch))
    ends = {}
    for i, b in enumerate(order_idx):
        if np.any(parents == i):
            continue
        if rig.tails is not None and np.linalg.norm(rig.tails[b] - rig.heads[b]) > 0:
            ends[i] = rig.tails[b] - rig.heads[b]
        elif end_length > 0 and parents[i] >= 0:
            d = offsets[i]
            n = np.linalg.norm(d)
            if n > 0:
                ends[i] = d / n * end_length
    motion = np.stack(cols, axis=-1)
    return Bvh(
        tuple(rig.names[b] for b in order_idx),
        parents,
        offsets,
        tuple(chans),
        motion,
        frame_time,
        ends,
    )


def bvh_from_smpl(
    axis_angle, transl, body, *, betas=None, frame_time: float = 1.0 / 30.0, order="ZXY"
) -> Bvh:
    """Our poses as a BVH with SMPL's 24 joint names (metres, Y up, faces +Z).

    axis_angle: (F, 24, 3) or (24, 3) radians, parent-local; transl: (F, 3) or (3,) metres;
    body: a `Body`, `BodyData` or (24, 3) rest joints (the skeleton's offsets). The root has 6
    channels (its position is the posed pelvis), the others 3. `bvh_to_rig` +
    `retarget_to_smpl` with the ``smpl`` preset read it back exactly (to the 9 written decimals).
    """
    rig = smpl_rig(body, betas)
    return bvh_from_pose(
        rig, smpl_pose_world(axis_angle, transl, body, betas), frame_time=frame_time, order=order
    )
