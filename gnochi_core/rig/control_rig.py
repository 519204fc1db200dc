"""Control rigs (bpy-free): world targets for the controls of a rig whose deform bones follow
constraints (`ControlDrive`).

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

from functools import cached_property

import numpy as np

from gnochi_core.body.rotations import matrix_to_quat
from gnochi_core.rig.frames import nearest_rotation, rigid_inverse
from gnochi_core.rig.skeleton import Rig
from gnochi_core.util.arrays import check_array

__all__ = ["ControlDrive", "rotation_angle"]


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
    their direction only). See the module doc for the math;
    `bone_maps.rigify_control_map` builds the arguments.
    """

    def __init__(
        self,
        rig: Rig,
        drives: dict,
        root: str,
        pivot: str,
        twist: dict | None = None,
        depends: dict | None = None,
        swing_only=(),
    ):
        self.rig = rig
        drives = dict(drives)
        if not drives:
            raise ValueError("a control drive needs at least one control")
        heads = rig.heads
        pivot_head = heads[rig.index(pivot)]
        near = min(
            drives.values(), key=lambda d: float(np.linalg.norm(heads[rig.index(d)] - pivot_head))
        )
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
        self._twist_sign = np.sign(
            np.einsum(
                "ki,ki->k",
                rig.rest[tw, :3, 1].reshape(-1, 3),
                rig.rest[self._td, :3, 1].reshape(-1, 3),
            )
        )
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
        return tuple(
            tuple(k for k in range(len(depth)) if depth[k] == lv) for lv in sorted(set(depth))
        )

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
        swing = np.arctan2(
            np.linalg.norm(np.cross(ya, yt), axis=-1), np.einsum("...i,...i->...", ya, yt)
        )
        return (
            np.where(self._swing, swing, full),
            np.linalg.norm(A[..., :3, 3] - T[..., :3, 3], axis=-1),
        )
