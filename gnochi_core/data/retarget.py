"""Retarget poses between any rig and SMPL's 24 joints (bpy-free; shared by BVH import and the
Blender add-on).

The rig (`Rig`)
---------------
A rig is bone names, parents and rest bone frames, all as numpy arrays, in OUR frame (Y up, the
character faces +Z, its left is +X; `blender_to_gnochi` converts Blender's Z-up armature or world
space). A bone frame is a rigid 4x4: its rotation columns are the bone's local axes (any
convention: Blender's Y-along-the-bone with its roll, BVH's world-aligned axes, ...), its
translation is the bone's head. A pose is the same bones' frames, posed: ``pose_world (..., J,
4, 4)``. Positions may be in any unit (metres, centimetres, BVH inches): retargeting scales by
ratios of leg lengths, so the unit cancels, and `retarget_from_smpl` answers in the rig's unit.
The floor is y = 0 in the space of the matrices.

The math (rest-pose aware world-delta transfer)
------------------------------------------------
For SMPL joint j driven by bone b, with rest frame ``Rs_b`` and posed frame ``P_b`` (rotations):

1. World delta of the bone: ``D_b = P_b Rs_b^T``. It is the rotation, in world, that took the
   bone's rigid body from rest to pose; it does not depend on the bone's local-axis convention.
2. Rest alignment ``A_j``: the global rotation of our joint j in the SMPL pose that looks like
   the rig's rest pose (identity when the rig's rest is our T-pose). The body part moves
   rigidly with the bone, so our joint's global rotation in the posed frame is
   ``G_j = D_b A_j``. At the rig's rest (``D = I``) this is ``A_j``: an A-pose rig at rest gives
   our arms 45 degrees down, and the same rig posed with horizontal arms (``D_b = A_j^T``) gives
   ``G = I``, our T-pose.
3. ``A_j`` is built from joint positions at rest (heads of mapped bones vs our rest joints):
   - body frame ``F = [x, y, z]``: x = left-hip minus right-hip direction, y = world up made
     orthogonal to x, z = x cross y (forward, horizontal). ``A_body = F_rig F_ours^T``: a
     global rotation only (identity for a rig facing +Z with level hips). The pelvis, spine1-3,
     neck, head, collars, ankles and feet use ``A_body``: their rest poses are "neutral
     standing" in every rig (feet flat on the floor), whatever each rig's joint placement.
   - limb frame for hips, knees, shoulders, elbows: ``L(d, f) = [d, f', d x f']`` with d the
     bone direction (joint to its child joint) and f' the body's forward direction made
     orthogonal to d; ``A_j = L_rig L_ours^T``. This is where T-pose vs A-pose differ.
   - wrists and hands inherit their elbow's ``A`` (a hand is straight with its forearm at rest).
4. Unmapped joints (see `bone_maps`): the pelvis-spine-neck-head chain shares the rotation
   between mapped neighbours a and d (n steps apart) equally: the k-th joint after a gets
   ``G = G_a exp(log(G_a^T G_d) k / n)``; collars, feet and hands keep an identity
   parent-local rotation.
5. Parent-local rotations: ``R_j = G_parent^T G_j`` (``R_0 = G_0``), then axis-angle.
6. Translation, through the hip centre h (the mean of the two hip-joint heads, well defined in
   every rig): ``h_ours = S h_rig`` with ``S = diag(s_g, s, s_g)``; s = our leg length / the rig's
   (hip to knee to ankle, both sides), so feet stay on the floor; s_g (the ground scale) = s by
   default, or shared by the two people of a pair. Our pelvis is ``h_ours + G_0 (p0 - h0)`` with
   p0, h0 our rest pelvis and hip centre; ``transl = pelvis - p0``.

`retarget_from_smpl` inverts it: ``P_b = G_j A_j^T Rs_b`` for mapped bones, the pelvis bone is
placed so that the rig's hip centre lands on ``S^-1 h_ours``, other mapped bones keep their rest
offset from their parent, and unmapped bones keep their rest pose relative to their parent (an
identity `world_to_basis`). So ``to_smpl(from_smpl(x)) == x`` when all 24 joints are mapped.

Control rigs (`ControlDrive`)
-----------------------------
A generated Rigify rig's deform bones follow constraints, so a pose is written onto its controls.
Each control c follows one deform bone d rigidly: with d's target ``P_d`` (from `from_smpl`) and
rest ``Rs_d``, the body part's rigid motion is ``M_d = P_d Rs_d^-1`` and the control's target is
``M_d Rs_c`` (the control's own rest frame differs from d's and from ours: rest-pose aware). The
root control (Rigify's torso) follows the deform bone whose rest head is nearest its pivot (the
hips/chest pivot), so the trunk hangs from where the pose puts that joint. The constraints in
between (MCH parents, IK/FK blends, follow sliders) are the rig's: the caller evaluates them and
turns targets into local transforms through the evaluated parents. A deform bone whose twist the
rig takes from a neighbour gets the rest from its tweak: `ControlDrive.twist` is the Y rotation
that carries the evaluated deform bone onto its target.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from gnochi_core.body import kinematics as K
from gnochi_core.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_quat
from gnochi_core.body.skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS
from gnochi_core.util import check_array

from .bone_maps import check_bone_map

__all__ = [
    "Rig", "Retargeter", "retarget_to_smpl", "retarget_from_smpl", "world_to_basis",
    "basis_to_world", "smpl_rig", "smpl_pose_world", "rest_joints_of", "blender_to_gnochi",
    "gnochi_to_blender", "BLENDER_TO_GNOCHI", "nearest_rotation", "rigid_inverse", "ControlDrive",
    "rotation_angle",
]  # fmt: skip

#: x_ours = BLENDER_TO_GNOCHI @ x_blender: Blender's Z up / faces -Y to our Y up / faces +Z.
BLENDER_TO_GNOCHI = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

_J = JOINT_INDEX
_UP = np.array([0.0, 1.0, 0.0])
_CHAIN = tuple(_J[n] for n in ("pelvis", "spine1", "spine2", "spine3", "neck", "head"))
_LIMB_CHILD = {
    "left_hip": "left_knee", "right_hip": "right_knee", "left_knee": "left_ankle",
    "right_knee": "right_ankle", "left_shoulder": "left_elbow", "right_shoulder": "right_elbow",
    "left_elbow": "left_wrist", "right_elbow": "right_wrist",
}  # fmt: skip
_INHERIT = {"left_wrist": "left_elbow", "right_wrist": "right_elbow",
            "left_hand": "left_elbow", "right_hand": "right_elbow"}  # fmt: skip


# ----------------------------------------------------------------------------- helpers
def rigid_inverse(M: np.ndarray) -> np.ndarray:
    """Inverse of rigid 4x4 transforms (..., 4, 4): ``[R^T | -R^T t]``."""
    out = np.zeros_like(M)
    Rt = np.swapaxes(M[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ M[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation nearest each (..., 3, 3) matrix (polar factor by SVD; removes bone scale)."""
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt


def _convert(x, C: np.ndarray, unit: float) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape[-2:] == (4, 4):
        out = a.copy()
        out[..., :3, :] = C @ a[..., :3, :]
        out[..., :3, 3] *= unit
        return out
    if a.shape[-1:] == (3,):
        return (a @ C.T) * unit
    raise ValueError(f"expected (..., 4, 4) matrices or (..., 3) points, got {a.shape}")


def blender_to_gnochi(x, unit: float = 1.0) -> np.ndarray:
    """Blender (Z up, faces -Y) to our frame (Y up, faces +Z), times `unit` (metres per
    Blender unit, e.g. the armature object's scale).

    x: (..., 4, 4) frames (left-multiplied: ``C @ M``, so each bone keeps its own local axes and
    Blender's matrix_basis is unchanged) or (..., 3) points.
    """
    return _convert(x, BLENDER_TO_GNOCHI, unit)


def gnochi_to_blender(x, unit: float = 1.0) -> np.ndarray:
    """Inverse of `blender_to_gnochi` (``unit`` metres per Blender unit, as there)."""
    return _convert(x, BLENDER_TO_GNOCHI.T, 1.0 / unit)


def _frame(primary: np.ndarray, secondary: np.ndarray, what: str) -> np.ndarray:
    """(3, 3) with columns [p, s', p x s']: p = unit primary, s' = secondary orthogonal to p."""
    p = np.asarray(primary, dtype=np.float64)
    n = np.linalg.norm(p)
    if n < 1e-9:
        raise ValueError(f"rest pose: {what} has zero length; two mapped joints coincide")
    p = p / n
    s = secondary - np.dot(secondary, p) * p
    ns = np.linalg.norm(s)
    if ns < 1e-6:
        raise ValueError(f"rest pose: {what} is parallel to the body's reference axis")
    s = s / ns
    return np.stack([p, s, np.cross(p, s)], axis=-1)


def rest_joints_of(body, betas=None) -> np.ndarray:
    """(24, 3) rest joints of a `Body`, a `BodyData` or a (24, 3) array."""
    if hasattr(body, "rest_joints"):
        return np.asarray(body.rest_joints(betas), dtype=np.float64)
    if hasattr(body, "J_regressor") and hasattr(body, "v_template"):
        return np.asarray(body.J_regressor @ body.v_template, dtype=np.float64)
    return check_array("rest_joints", body, (NUM_JOINTS, 3)).reshape(NUM_JOINTS, 3)


# --------------------------------------------------------------------------------- Rig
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
        tails = None if self.tails is None else check_array("tails", self.tails, (3,)).reshape(nj, 3).copy()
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


# ------------------------------------------------------------------------- retargeting
class Retargeter:
    """Precomputed retargeting between one rig (with its bone map) and one body.

    rig: `Rig`. mapping: ``{smpl_joint: bone}`` (`bone_maps.detect_bone_map`). body: a `Body`,
    `BodyData` or our (24, 3) rest joints. betas: the body's shape, if any. ground_scale: the
    horizontal scale of the root trajectory (rig unit -> our metres); None uses the leg-length
    ratio `scale`. Build it once per rig and call `to_smpl` / `from_smpl` per frame or batch.
    """

    def __init__(self, rig: Rig, mapping: dict, body, *, betas=None, ground_scale=None):
        if not isinstance(rig, Rig):
            raise TypeError(f"expected a Rig, got {type(rig).__name__}")
        self.rig = rig
        self.mapping = check_bone_map(mapping, rig.names)
        self.rest_joints = J = rest_joints_of(body, betas)
        bone = np.full(NUM_JOINTS, -1, dtype=np.int64)
        for j, b in self.mapping.items():
            bone[_J[j]] = rig.index(b)
        self.bone = bone
        self.mapped = np.flatnonzero(bone >= 0)
        H = np.zeros((NUM_JOINTS, 3))
        H[self.mapped] = rig.heads[bone[self.mapped]]
        self._H = H

        # Rest alignment A (24, 3, 3)
        F_o, F_r = self._body_frame(J, "our body"), self._body_frame(H, "the rig")
        A_body = F_r @ F_o.T
        A = np.tile(A_body, (NUM_JOINTS, 1, 1))
        for j, c in _LIMB_CHILD.items():
            ji, ci = _J[j], _J[c]
            what = f"bone {self.mapping[j]!r} -> {self.mapping[c]!r}"
            L_o = _frame(J[ci] - J[ji], F_o[:, 2], f"our {j} -> {c}")
            L_r = _frame(H[ci] - H[ji], F_r[:, 2], what)
            A[ji] = L_r @ L_o.T
        for j, src in _INHERIT.items():
            A[_J[j]] = A[_J[src]]
        self.A = A
        self.A_body = A_body

        # Scales: our leg length / the rig's
        def legs(P):
            return sum(np.linalg.norm(P[_J[f"{s}_{a}"]] - P[_J[f"{s}_{b}"]])
                       for s in ("left", "right") for a, b in (("hip", "knee"), ("knee", "ankle")))
        self.scale = float(legs(J) / legs(H))
        self.ground_scale = self.scale if ground_scale is None else float(ground_scale)
        if not (np.isfinite(self.ground_scale) and self.ground_scale > 0):
            raise ValueError(f"ground_scale must be a positive number, got {ground_scale!r}")
        self._S = np.array([self.ground_scale, self.scale, self.ground_scale])
        lh, rh = _J["left_hip"], _J["right_hip"]
        self._hip_off_ours = J[0] - 0.5 * (J[lh] + J[rh])
        self._hip_off_rig = 0.5 * (H[lh] + H[rh]) - H[0]
        self._Rs = rig.rest[:, :3, :3]
        self._fill_plan = self._plan_fill()
        self._anchor, self._from_order = self._plan_anchors()

    def _body_frame(self, P: np.ndarray, who: str) -> np.ndarray:
        lat = P[_J["left_hip"]] - P[_J["right_hip"]]
        up = 0.5 * (P[_J["left_shoulder"]] + P[_J["right_shoulder"]]) - 0.5 * (
            P[_J["left_hip"]] + P[_J["right_hip"]])
        if not np.dot(up, _UP) > 0.5 * np.linalg.norm(up):
            raise ValueError(
                f"{who} is not upright in Y-up space at rest (shoulders not above the hips); "
                "convert Blender's Z-up space with blender_to_gnochi, or read the BVH with up='z'"
            )
        return _frame(lat, _UP, f"{who}: left hip -> right hip")

    def _plan_anchors(self) -> tuple[dict, tuple[int, ...]]:
        """Where `from_smpl` puts mapped bones whose SMPL parent's bone is not above them in the
        rig (a generated Rigify rig hangs DEF-thigh under ORG-spine, not DEF-spine): ``{bone:
        (anchor bone, rest head in the anchor's frame (4,))}``, and an order of all bones with
        parents and anchors first."""
        rig, bone = self.rig, self.bone
        anchor = {}
        for j in self.mapped[1:]:
            a = PARENTS[j]
            while a > 0 and bone[a] < 0:
                a = PARENTS[a]
            b, ab = int(bone[j]), int(bone[a])
            if bone[a] < 0 or b == ab:
                continue
            if not (self._above(ab, b) or self._above(b, ab)):
                anchor[b] = (ab, rigid_inverse(rig.rest[ab]) @ rig.rest[b, :, 3])
        order: list[int] = []
        done = np.zeros(rig.num_bones, dtype=bool)
        for b in rig.order:  # parents first, and each anchor before the bones it places
            stack = [b]
            while stack:
                top = stack[-1]
                need = [u for u in (int(rig.parents[top]), anchor.get(top, (-1,))[0])
                        if u >= 0 and not done[u]]
                if need:
                    if any(u in stack for u in need):
                        raise ValueError(f"bone map: bone {rig.names[top]!r} hangs below the bone "
                                         "of its own SMPL child; map the rig's deform chain")
                    stack.extend(need)
                    continue
                stack.pop()
                if not done[top]:
                    done[top] = True
                    order.append(top)
        return anchor, tuple(order)

    def _above(self, a: int, b: int) -> bool:
        """Is bone a an ancestor of bone b in the rig?"""
        p = int(self.rig.parents[b])
        while p >= 0 and p != a:
            p = int(self.rig.parents[p])
        return p >= 0

    def _plan_fill(self) -> list[tuple]:
        """Unmapped joints in SMPL order: ('chain', j, a, d, k, n) or ('identity', j)."""
        mapped = set(self.mapped.tolist())
        plan = []
        chain = list(_CHAIN)
        for i, j in enumerate(chain):
            if j in mapped:
                continue
            a = max(k for k in range(i) if chain[k] in mapped)
            d = min(k for k in range(i + 1, len(chain)) if chain[k] in mapped)
            plan.append(("chain", j, chain[a], chain[d], i - a, d - a))
        for j in range(NUM_JOINTS):
            if j not in mapped and j not in _CHAIN:
                plan.append(("identity", j))
        return plan

    # --------------------------------------------------------------------- to SMPL
    def to_smpl(self, pose_world) -> tuple[np.ndarray, np.ndarray]:
        """pose_world: (..., J, 4, 4) posed bone frames of the rig (same space as its rest).
        Returns axis_angle (..., 24, 3) radians parent-local and transl (..., 3) metres."""
        P = check_array("pose_world", pose_world, (self.rig.num_bones, 4, 4))
        m, bm = self.mapped, self.bone[self.mapped]
        G = np.zeros(P.shape[:-3] + (NUM_JOINTS, 3, 3))
        # 1-2. World delta of each mapped bone, applied to its joint's rest alignment
        D = nearest_rotation(P[..., bm, :3, :3]) @ np.swapaxes(self._Rs[bm], -1, -2)
        G[..., m, :, :] = D @ self.A[m]
        # 4. Fill unmapped joints (SMPL order: parents are done first)
        for step in self._fill_plan:
            if step[0] == "chain":
                _, j, a, d, k, n = step
                rel = np.swapaxes(G[..., a, :, :], -1, -2) @ G[..., d, :, :]
                G[..., j, :, :] = G[..., a, :, :] @ axis_angle_to_matrix(matrix_to_axis_angle(rel) * (k / n))
            else:
                j = step[1]
                G[..., j, :, :] = G[..., PARENTS[j], :, :]
        # 5. Parent-local rotations
        local = G.copy()
        local[..., 1:, :, :] = np.swapaxes(G[..., PARENTS[1:], :, :], -1, -2) @ G[..., 1:, :, :]
        aa = matrix_to_axis_angle(local)
        # 6. Root translation through the hip centre
        lh, rh = self.bone[_J["left_hip"]], self.bone[_J["right_hip"]]
        hip = 0.5 * (P[..., lh, :3, 3] + P[..., rh, :3, 3]) * self._S
        pelvis = hip + (G[..., 0, :, :] @ self._hip_off_ours[:, None])[..., 0]
        return aa, pelvis - self.rest_joints[0]

    # ------------------------------------------------------------------- from SMPL
    def from_smpl(self, axis_angle, transl) -> np.ndarray:
        """axis_angle (..., 24, 3), transl (..., 3) -> pose_world (..., J, 4, 4) of the rig.

        Mapped bones follow our joints' world rotations (through the rest alignment) and keep
        their rest offset from their parent, or, when the bone of their SMPL parent is not above
        them in the rig, from that bone; unmapped bones keep their rest pose relative to their
        parent; bones above the pelvis bone stay at rest. Use `world_to_basis` for per-bone local
        transforms (Blender's matrix_basis).
        """
        aa = check_array("axis_angle", axis_angle, (NUM_JOINTS, 3))
        t = np.zeros(3) if transl is None else check_array("transl", transl, (3,))
        G4, joints = K.forward_kinematics(axis_angle_to_matrix(aa), self.rest_joints, PARENTS)
        batch = np.broadcast_shapes(G4.shape[:-3], t.shape[:-1])
        G = np.broadcast_to(G4[..., :3, :3], batch + (NUM_JOINTS, 3, 3))
        joints = joints + t[..., None, :]
        hip = 0.5 * (joints[..., _J["left_hip"], :] + joints[..., _J["right_hip"], :]) / self._S
        hip = np.broadcast_to(hip, batch + (3,))
        rig = self.rig
        target = {}
        for j in self.mapped:
            target[int(self.bone[j])] = G[..., j, :, :] @ (self.A[j].T @ self._Rs[self.bone[j]])
        pelvis_bone = int(self.bone[0])
        P = np.zeros(batch + (rig.num_bones, 4, 4))
        P[..., 3, 3] = 1.0
        for b in self._from_order:
            p = rig.parents[b]
            if b in target:
                P[..., b, :3, :3] = target[b]
                if b == pelvis_bone:
                    rot = G[..., 0, :, :] @ self.A[0].T
                    P[..., b, :3, 3] = hip - (rot @ self._hip_off_rig[:, None])[..., 0]
                elif b in self._anchor:
                    a, head = self._anchor[b]
                    P[..., b, :3, 3] = (P[..., a, :, :] @ head)[..., :3]
                elif p < 0:
                    P[..., b, :3, 3] = rig.rest[b, :3, 3]
                else:
                    P[..., b, :3, 3] = (P[..., p, :, :] @ rig.rest_local[b, :, 3])[..., :3]
            else:
                P[..., b, :, :] = rig.rest[b] if p < 0 else P[..., p, :, :] @ rig.rest_local[b]
        return P


# ------------------------------------------------------------------------ control rigs
def rotation_angle(R_a, R_b) -> np.ndarray:
    """Angle (radians, in [0, pi]) of the rotation between (..., 3, 3) rotations: ``R_a^T R_b``."""
    R = np.swapaxes(np.asarray(R_a, dtype=np.float64), -1, -2) @ np.asarray(R_b, dtype=np.float64)
    q = matrix_to_quat(R)
    return 2.0 * np.arctan2(np.linalg.norm(q[..., :3], axis=-1), np.abs(q[..., 3]))


class ControlDrive:
    """World targets for the controls of a rig whose deform bones follow constraints.

    rig: the whole armature as a `Rig` (deform bones and controls). drives: ``{control: deform
    bone}`` (each control moves rigidly with its deform bone's body part). root: the control that
    also takes a location; pivot: the bone whose rest head is the root's pivot (the root follows
    the driven deform bone whose rest head is nearest it). twist: ``{deform bone: tweak}``.
    depends: ``{bone: [bones its constraints read]}`` (for `levels`). swing_only: deform bones
    whose twist the rig takes from elsewhere with no tweak to fix it (`deform_error` measures
    their direction only). See the module doc (Control rigs) for the math;
    `bone_maps.rigify_control_map` builds the arguments.
    """

    def __init__(self, rig: Rig, drives: dict, root: str, pivot: str, twist: dict | None = None,
                 depends: dict | None = None, swing_only=()):
        self.rig = rig
        drives = dict(drives)
        if not drives:
            raise ValueError("a control drive needs at least one control")
        heads = rig.heads
        pivot_head = heads[rig.index(pivot)]
        near = min(drives.values(), key=lambda d: float(np.linalg.norm(heads[rig.index(d)] - pivot_head)))
        drives = {root: near, **{c: d for c, d in drives.items() if c != root}}
        #: control names (the order of `targets`), and the deform bone each one follows
        self.controls = tuple(drives)
        self.deforms = tuple(drives.values())
        self.root = root
        self._c = np.array([rig.index(c) for c in self.controls])
        self._d = np.array([rig.index(d) for d in self.deforms])
        # M_d Rs_c = P_d (Rs_d^-1 Rs_c): the control's rest frame in its deform bone's frame
        self._offset = rigid_inverse(rig.rest[self._d]) @ rig.rest[self._c]
        twist = dict(twist or {})
        self.twist_bones = tuple(twist)  # deform bones
        self.tweaks = tuple(twist.values())
        self._td = np.array([rig.index(d) for d in self.twist_bones], dtype=np.int64)
        tw = np.array([rig.index(t) for t in self.tweaks], dtype=np.int64)
        # the tweak's Y axis along (+1) or against (-1) its deform bone's Y axis at rest
        self._twist_sign = np.sign(np.einsum("ki,ki->k", rig.rest[tw, :3, 1].reshape(-1, 3),
                                             rig.rest[self._td, :3, 1].reshape(-1, 3)))
        if np.any(self._twist_sign == 0):
            bad = [t for t, s in zip(self.tweaks, self._twist_sign) if s == 0]
            raise ValueError(f"tweaks {bad} are perpendicular to the bones they twist")
        # what each bone's pose reads: its parent, plus (depends) the bones its constraints read
        up = [[int(p)] if p >= 0 else [] for p in rig.parents]
        for b, subs in (depends or {}).items():
            if b in rig.names:
                up[rig.index(b)] += [rig.index(t) for t in subs if t in rig.names]
        self._up = up
        #: the driven deform bones, as `deform_error` measures them
        self.measured = tuple(dict.fromkeys(self.deforms))
        self._m = np.array([rig.index(d) for d in self.measured])
        self._swing = np.array([d in set(swing_only) for d in self.measured])

    @cached_property
    def levels(self) -> tuple[tuple[int, ...], ...]:
        """Indices into `controls` by level: a control's level is the longest chain of controls
        above it (through parents and the constraints in `depends`). Set a level, evaluate the
        rig, then set the next."""
        is_control = {int(c): k for k, c in enumerate(self._c)}
        memo: dict[int, int] = {}  # bone -> 1 + the level of the nearest controls above (0: none)

        def above(b: int, seen: frozenset) -> int:
            if b in memo:
                return memo[b]
            best = 0
            for u in self._up[b]:
                if u in seen:
                    continue  # a constraint cycle: the rig's own problem, not a level
                lv = above(u, seen | {u})
                best = max(best, lv + 1 if u in is_control else lv)
            memo[b] = best
            return best

        depth = [above(int(c), frozenset({int(c)})) for c in self._c]
        return tuple(tuple(k for k in range(len(depth)) if depth[k] == lv)
                     for lv in sorted(set(depth)))

    def targets(self, pose_world) -> np.ndarray:
        """pose_world: (..., J, 4, 4) the rig's target frames (`Retargeter.from_smpl`; only the
        driven deform bones are read). Returns (..., C, 4, 4) world targets of `controls`; only
        the root's location is meant to be written (the others follow their parents)."""
        P = check_array("pose_world", pose_world, (self.rig.num_bones, 4, 4))
        return P[..., self._d, :, :] @ self._offset

    def twist(self, target, actual) -> np.ndarray:
        """The Y rotation (radians, (..., K)) to add to each tweak of `tweaks` so that its deform
        bone (`twist_bones`) turns from `actual` to `target` about its own axis.

        target, actual: (..., J, 4, 4) the rig's target and evaluated frames (world)."""
        T = check_array("target", target, (self.rig.num_bones, 4, 4))[..., self._td, :3, :3]
        A = check_array("actual", actual, (self.rig.num_bones, 4, 4))[..., self._td, :3, :3]
        q = matrix_to_quat(np.swapaxes(nearest_rotation(A), -1, -2) @ T)  # in the bone's frame
        return 2.0 * np.arctan2(q[..., 1], q[..., 3]) * self._twist_sign

    def deform_error(self, target, actual) -> tuple[np.ndarray, np.ndarray]:
        """How far the evaluated deform bones of `measured` are from their targets: angles
        (radians, (..., M); the angle between the bone axes for swing-only bones) and head
        distances (..., M). target, actual: (..., J, 4, 4) the rig's frames (world)."""
        T = check_array("target", target, (self.rig.num_bones, 4, 4))[..., self._m, :, :]
        A = check_array("actual", actual, (self.rig.num_bones, 4, 4))[..., self._m, :, :]
        full = rotation_angle(nearest_rotation(A[..., :3, :3]), T[..., :3, :3])
        ya, yt = A[..., :3, 1], T[..., :3, 1]
        swing = np.arctan2(np.linalg.norm(np.cross(ya, yt), axis=-1), np.einsum("...i,...i->...", ya, yt))
        return (np.where(self._swing, swing, full),
                np.linalg.norm(A[..., :3, 3] - T[..., :3, 3], axis=-1))


def retarget_to_smpl(rig: Rig, pose_world, mapping: dict, body, *, betas=None,
                     ground_scale=None) -> tuple[np.ndarray, np.ndarray]:
    """Rig pose -> SMPL pose: ``(axis_angle (..., 24, 3), transl (..., 3))``.

    pose_world: (..., J, 4, 4) posed bone frames, same space and bone-axis convention as
    `rig.rest`. See the module doc for the math and `Retargeter` for the arguments; build a
    `Retargeter` yourself to reuse the rest alignment across calls.
    """
    return Retargeter(rig, mapping, body, betas=betas, ground_scale=ground_scale).to_smpl(pose_world)


def retarget_from_smpl(axis_angle, transl, body, rig: Rig, mapping: dict, *, betas=None,
                       ground_scale=None) -> np.ndarray:
    """SMPL pose -> rig pose_world (..., J, 4, 4) in the rig's space and unit (the inverse of
    `retarget_to_smpl`); `world_to_basis` turns it into per-bone local transforms."""
    return Retargeter(rig, mapping, body, betas=betas, ground_scale=ground_scale).from_smpl(
        axis_angle, transl
    )
