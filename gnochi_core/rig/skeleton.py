"""Rig skeletons (bpy-free): the `Rig` type, forward kinematics between per-bone local
transforms and world frames, and our own SMPL skeleton as a `Rig`.

A rig is bone names, parents and rest bone frames, all as numpy arrays, in OUR frame (Y up, the
character faces +Z, its left is +X; `frames.blender_to_gnochi` converts Blender's Z-up armature
or world space). A bone frame is a rigid 4x4: its rotation columns are the bone's local axes
(any convention: Blender's Y-along-the-bone with its roll, BVH's world-aligned axes, ...), its
translation is the bone's head. A pose is the same bones' frames, posed: ``pose_world (..., J,
4, 4)``. Positions may be in any unit (metres, centimetres, BVH inches): retargeting
(`retarget`) scales by ratios of leg lengths, so the unit cancels. The floor is y = 0 in the
space of the matrices.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from gnochi_core.body import kinematics as K
from gnochi_core.body.rotations import axis_angle_to_matrix
from gnochi_core.body.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS
from gnochi_core.rig.frames import nearest_rotation, rigid_inverse
from gnochi_core.util.arrays import check_array

__all__ = [
    "Rig",
    "basis_to_world",
    "world_to_basis",
    "smpl_rig",
    "smpl_pose_world",
    "rest_joints_of",
]


def rest_joints_of(body, betas=None) -> np.ndarray:
    """(24, 3) rest joints of a `Body`, a `BodyData` or a (24, 3) array."""
    if hasattr(body, "rest_joints"):
        return np.asarray(body.rest_joints(betas), dtype=np.float64)
    if hasattr(body, "J_regressor") and hasattr(body, "v_template"):
        return np.asarray(body.J_regressor @ body.v_template, dtype=np.float64)
    return check_array("rest_joints", body, (NUM_JOINTS, 3)).reshape(NUM_JOINTS, 3)


@dataclass(frozen=True, eq=False)
class Rig:
    """A bpy-free skeleton. Every array is in our frame (Y up, faces +Z, left = +X).

    names: (J,) unique bone names. parents: (J,) int, -1 for a root (any order; a bone's
    parent need not come first). rest: (J, 4, 4) rest bone frames in armature or world space:
    rotation columns = the bone's local axes, translation = its head; a uniform scale (an
    armature object's scale baked into world matrices) is removed, shear is refused. tails:
    (J, 3) rest tails or None (informative; BVH end sites). unit: the length of one armature
    unit in the unit of these positions (the armature object's uniform scale when the matrices
    are world space, else 1); only `world_to_basis` / `basis_to_world` use it, to express basis
    translations in armature units. Retargeting is unit-free. name, meta: free.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    rest: np.ndarray
    tails: np.ndarray | None = None
    unit: float = 1.0
    name: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        names = tuple(str(n) for n in self.names)
        nj = len(names)
        if nj == 0:
            raise ValueError("a rig needs at least one bone")
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"rig bone names must be unique; repeated: {dup}")
        parents = np.asarray(self.parents, dtype=np.int64).reshape(-1)
        if parents.shape != (nj,):
            raise ValueError(f"parents must have shape ({nj},), got {parents.shape}")
        bad = [names[i] for i in range(nj) if not -1 <= parents[i] < nj or parents[i] == i]
        if bad:
            raise ValueError(f"bones with an invalid parent index: {bad}")
        rest = check_array("rest", self.rest, (4, 4))
        if rest.shape != (nj, 4, 4):
            raise ValueError(f"rest must have shape ({nj}, 4, 4), got {rest.shape}")
        R = rest[:, :3, :3]
        det = np.linalg.det(R)
        R = R / np.cbrt(np.where(det > 0, det, 1.0))[:, None, None]
        err = np.abs(R @ np.swapaxes(R, -1, -2) - np.eye(3)).max(axis=(1, 2))
        err = np.where(det > 0, err, np.inf)
        if np.any(err > 1e-4):
            raise ValueError(
                "rest frames must be rotations times a uniform scale (det > 0, no shear or "
                f"non-uniform scale): check bones {[names[i] for i in np.flatnonzero(err > 1e-4)][:10]}"
            )
        if not (np.isfinite(self.unit) and self.unit > 0):
            raise ValueError(f"unit must be a positive number, got {self.unit!r}")
        rest = rest.copy()
        rest[:, :3, :3] = nearest_rotation(R)
        rest[:, 3, :] = (0.0, 0.0, 0.0, 1.0)
        tails = (
            None
            if self.tails is None
            else check_array("tails", self.tails, (3,)).reshape(nj, 3).copy()
        )
        for a in (parents, rest) + (() if tails is None else (tails,)):
            a.flags.writeable = False
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "rest", rest)
        object.__setattr__(self, "tails", tails)
        object.__setattr__(self, "unit", float(self.unit))
        _ = self.order  # reject cycles now

    @classmethod
    def from_heads(cls, names, parents, heads, rotations=None, **kw) -> "Rig":
        """A rig from rest heads (J, 3) and optional rest orientations (J, 3, 3) (identity:
        world-aligned bone axes, as in BVH). `parents` may be indices or parent names (None /
        "" for a root)."""
        names = tuple(str(n) for n in names)
        heads = check_array("heads", heads, (3,)).reshape(-1, 3)
        if len(heads) != len(names):
            raise ValueError(f"heads: {len(heads)} rows for {len(names)} bones")
        par = list(parents)
        if par and any(isinstance(p, str) or p is None for p in par):
            idx = {n: i for i, n in enumerate(names)}
            unknown = [p for p in par if p and p not in idx]
            if unknown:
                raise ValueError(f"parents name bones that the rig lacks: {unknown}")
            par = [idx[p] if p else -1 for p in par]
        rest = np.tile(np.eye(4), (len(names), 1, 1))
        if rotations is not None:
            rest[:, :3, :3] = check_array("rotations", rotations, (3, 3)).reshape(-1, 3, 3)
        rest[:, :3, 3] = heads
        return cls(names, np.asarray(par, dtype=np.int64), rest, **kw)

    @property
    def num_bones(self) -> int:
        return len(self.names)

    @property
    def heads(self) -> np.ndarray:
        """(J, 3) rest heads."""
        return self.rest[:, :3, 3]

    @cached_property
    def order(self) -> tuple[int, ...]:
        """Bone indices with every parent before its children."""
        nj = len(self.names)
        children: list[list[int]] = [[] for _ in range(nj)]
        roots = []
        for i, p in enumerate(self.parents):
            (roots if p < 0 else children[p]).append(i)
        out, stack = [], roots[::-1]
        while stack:
            i = stack.pop()
            out.append(i)
            stack.extend(children[i][::-1])
        if len(out) != nj:
            cyc = sorted(set(range(nj)) - set(out))
            raise ValueError(f"rig parents form a cycle through {[self.names[i] for i in cyc]}")
        return tuple(out)

    @cached_property
    def rest_local(self) -> np.ndarray:
        """(J, 4, 4) each rest frame relative to its parent's rest frame (roots: the rest frame)."""
        out = self.rest.copy()
        has = self.parents >= 0
        out[has] = rigid_inverse(self.rest[self.parents[has]]) @ self.rest[has]
        out.flags.writeable = False
        return out

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"rig has no bone {name!r}") from None

    def parent_names(self) -> dict[str, str]:
        """``{bone: parent_bone}`` for non-root bones (what `detect_bone_map` takes)."""
        return {n: self.names[p] for n, p in zip(self.names, self.parents) if p >= 0}


def basis_to_world(rig: Rig, basis) -> np.ndarray:
    """Forward kinematics from per-bone local transforms relative to rest.

    basis: (..., J, 4, 4), Blender's ``pose_bone.matrix_basis`` (identity = rest; translations
    in armature units, see `Rig.unit`). Returns pose_world (..., J, 4, 4):
    ``P_b = P_parent @ rest_local_b @ basis_b``.
    """
    B = np.array(check_array("basis", basis, (rig.num_bones, 4, 4)))
    B[..., :3, 3] *= rig.unit
    L = rig.rest_local @ B
    P = np.empty_like(L)
    for b in rig.order:
        p = rig.parents[b]
        P[..., b, :, :] = L[..., b, :, :] if p < 0 else P[..., p, :, :] @ L[..., b, :, :]
    return P


def world_to_basis(rig: Rig, pose_world) -> np.ndarray:
    """Inverse of `basis_to_world`: (..., J, 4, 4) ``(P_parent rest_local_b)^-1 P_b``.

    What the Blender bridge writes to ``pose_bone.matrix_basis``: it is the same in Blender's
    frame and in ours (both come from left-multiplied frames), and its translations are in
    armature units (divided by `Rig.unit`). Bone scale in pose_world is dropped.
    """
    P = check_array("pose_world", pose_world, (rig.num_bones, 4, 4)).copy()
    P[..., :3, :3] = nearest_rotation(P[..., :3, :3])
    par = np.where(rig.parents >= 0, rig.parents, 0)
    parent_pose = np.where((rig.parents >= 0)[:, None, None], P[..., par, :, :], np.eye(4))
    B = rigid_inverse(parent_pose @ rig.rest_local) @ P
    B[..., :3, 3] /= rig.unit
    return B


def smpl_rig(body, betas=None, name: str = "smpl") -> Rig:
    """Our own skeleton as a Rig: SMPL names and parents, world-aligned rest frames at the rest
    joints, leaf tails 8 cm along the parent bone."""
    J = rest_joints_of(body, betas)
    tails = J.copy()
    for j in range(NUM_JOINTS):
        kids = np.flatnonzero(PARENTS == j)
        if len(kids):
            tails[j] = J[kids[0]]
        else:
            d = J[j] - J[PARENTS[j]]
            tails[j] = J[j] + 0.08 * d / np.linalg.norm(d)
    return Rig.from_heads(JOINT_NAMES, PARENTS, J, tails=tails, name=name)


def smpl_pose_world(axis_angle, transl, body, betas=None) -> np.ndarray:
    """pose_world (..., 24, 4, 4) of `smpl_rig` for an SMPL pose: FK's G (global rotation,
    posed joint position incl. transl)."""
    aa = check_array("axis_angle", axis_angle, (NUM_JOINTS, 3))
    t = np.zeros(3) if transl is None else check_array("transl", transl, (3,))
    J = rest_joints_of(body, betas)
    G, _ = K.forward_kinematics(axis_angle_to_matrix(aa), J, PARENTS)
    G = np.array(np.broadcast_to(G, np.broadcast_shapes(G.shape[:-3], t.shape[:-1]) + G.shape[-3:]))
    G[..., :3, 3] += t[..., None, :]
    return G
