"""Retarget poses between any rig (`skeleton.Rig`) and SMPL's 24 joints (bpy-free; shared by
BVH import and the Blender add-on). Retargeting scales by ratios of leg lengths, so the rig's
unit cancels, and `retarget_from_smpl` answers in the rig's unit.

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
"""

from __future__ import annotations

import numpy as np

from gnochi_core.body import kinematics as K
from gnochi_core.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from gnochi_core.body.skeleton import JOINT_INDEX, NUM_JOINTS, PARENTS
from gnochi_core.rig.bone_maps import check_bone_map
from gnochi_core.rig.frames import nearest_rotation, rigid_inverse
from gnochi_core.rig.skeleton import Rig, rest_joints_of
from gnochi_core.util.arrays import check_array

__all__ = ["Retargeter", "retarget_to_smpl", "retarget_from_smpl"]

_J = JOINT_INDEX
_UP = np.array([0.0, 1.0, 0.0])
_CHAIN = tuple(_J[n] for n in ("pelvis", "spine1", "spine2", "spine3", "neck", "head"))
_LIMB_CHILD = {
    "left_hip": "left_knee",
    "right_hip": "right_knee",
    "left_knee": "left_ankle",
    "right_knee": "right_ankle",
    "left_shoulder": "left_elbow",
    "right_shoulder": "right_elbow",
    "left_elbow": "left_wrist",
    "right_elbow": "right_wrist",
}
_INHERIT = {
    "left_wrist": "left_elbow",
    "right_wrist": "right_elbow",
    "left_hand": "left_elbow",
    "right_hand": "right_elbow",
}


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
            return sum(
                np.linalg.norm(P[_J[f"{s}_{a}"]] - P[_J[f"{s}_{b}"]])
                for s in ("left", "right")
                for a, b in (("hip", "knee"), ("knee", "ankle"))
            )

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
            P[_J["left_hip"]] + P[_J["right_hip"]]
        )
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
                need = [
                    u
                    for u in (int(rig.parents[top]), anchor.get(top, (-1,))[0])
                    if u >= 0 and not done[u]
                ]
                if need:
                    if any(u in stack for u in need):
                        raise ValueError(
                            f"bone map: bone {rig.names[top]!r} hangs below the bone "
                            "of its own SMPL child; map the rig's deform chain"
                        )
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
                G[..., j, :, :] = G[..., a, :, :] @ axis_angle_to_matrix(
                    matrix_to_axis_angle(rel) * (k / n)
                )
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


def retarget_to_smpl(
    rig: Rig, pose_world, mapping: dict, body, *, betas=None, ground_scale=None
) -> tuple[np.ndarray, np.ndarray]:
    """Rig pose -> SMPL pose: ``(axis_angle (..., 24, 3), transl (..., 3))``.

    pose_world: (..., J, 4, 4) posed bone frames, same space and bone-axis convention as
    `rig.rest`. See the module doc for the math and `Retargeter` for the arguments; build a
    `Retargeter` yourself to reuse the rest alignment across calls.
    """
    return Retargeter(rig, mapping, body, betas=betas, ground_scale=ground_scale).to_smpl(
        pose_world
    )


def retarget_from_smpl(
    axis_angle, transl, body, rig: Rig, mapping: dict, *, betas=None, ground_scale=None
) -> np.ndarray:
    """SMPL pose -> rig pose_world (..., J, 4, 4) in the rig's space and unit (the inverse of
    `retarget_to_smpl`); `world_to_basis` turns it into per-bone local transforms."""
    return Retargeter(rig, mapping, body, betas=betas, ground_scale=ground_scale).from_smpl(
        axis_angle, transl
    )
