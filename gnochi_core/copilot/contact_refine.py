"""The touch refine: R made valid against C (the exact refine), then brought into the contacts
asked for, still valid (numpy only: it runs inside Blender).

`TouchRefiner.run(aa, t, alternatives)`:

1. the plain exact refine (`refine.Refiner`): R valid, exact Inter <= 1 cm³; this is the
   fallback, and the `touch_*` moves below are measured from it;
2. the reading of the touch request (`touch.touch_alternatives`) whose targets lie nearest
   in all is chosen; a target is *met* when R's region vertices come within 1 cm
   (`TOUCH_M`) of the surface of C's region (`touch.surface_distance`);
3. a reach test per unmet target: a goal behind R's chest (`BEHIND_M`, a limb would reach
   backwards) is left alone, and so is one beyond the chain's reach from its base joint
   (`reach.Goal.reach_m`) plus the root's step `max_root_m` (out of reach);
4. the reach (`reach.ReachSolver`): IK on the limb chains; the root steps only where a goal
   lies beyond the chains' reach, or the chains alone fell short; targets it still cannot
   meet (blocked by C's body, or by the joint limits) are dropped and the reach is redone
   from the plain refine without them, so no limb is left contorted towards a goal it missed;
5. validity: the exact lattice Inter; above 1 cm³ a polish (the reach testing every
   candidate vertex), then the penalty resolver with the feet put back and one more polish
   (`_validate`); then every guarantee is checked: Inter <= 1 cm³,
   the met targets still within 1 cm, each sole's height within `FEET_M` of the plain
   refine's, the centre of mass over the feet (`COM_OVER_M`) or no more than `COM_M` further
   outside the support polygon than before, no joint further outside its limits than before,
   the pose prior's energy at most `ENERGY_RISE` above the plain refine's. A result that
   fails any of them is dropped for the plain refine's, every target reported unmet with
   the reason.

info (added to the plain refine's keys): touch_variant (the reading used), touch_stage
("already", "met", "partial", "unmet"), targets (per target: c_region, r_region,
distance_before_m, distance_after_m, met, reason), touch_joint_change_rad (mean geodesic
change over the 24 joints from the plain refine), touch_max_joint_change_rad,
touch_root_move_m (horizontal), refine_joint_change_rad / refine_root_move_m (the same from
the input), touch_iters (the reach's iterations); refine_inter_cm3 is the final pose's.
"""

from __future__ import annotations

import numpy as np

from gnochi_core.body.balance import balance
from gnochi_core.body.joint_limits import limit_violation, project_to_limits, widened_limits
from gnochi_core.collision.metrics.check import CONTACT_M
from gnochi_core.collision.resolver.solver import joint_rotation_change
from gnochi_core.copilot.reach import FROZEN_JOINTS, ReachSolver
from gnochi_core.copilot.refine import REFINE_INTER_CM3

__all__ = [
    "TOUCH_M",
    "FEET_M",
    "COM_M",
    "COM_OVER_M",
    "MAX_ROOT_M",
    "REACH_FRACTION",
    "BEHIND_M",
    "ENERGY_RISE",
    "TouchRefiner",
]

#: A target is met when its regions come this close (m): the contact distance.
TOUCH_M = CONTACT_M
#: Each sole ends within this height (m) of where the plain refine left it.
FEET_M = 0.01
#: R's centre of mass ends over its feet: within COM_OVER_M (m) of the support polygon seen
#: from above, or at most COM_M further outside it than the plain refine left it (a pose
#: that already leans out may lean a little more, as a raised arm does).
COM_OVER_M = 0.03
COM_M = 0.03
#: The root may step at most this far (m, horizontally) to bring a goal within reach.
MAX_ROOT_M = 0.3
#: A goal farther than this share of the chain's reach from its base asks the root to step.
REACH_FRACTION = 0.9
#: A goal farther than this (m) behind R's chest (its frontal plane at the chain's base) is
#: not reached for: R would have to reach backwards.
BEHIND_M = 0.05
#: The prior energy of R's body joints may rise at most this share over the plain refine's
#: (above it the touch pose is contorted).
ENERGY_RISE = 0.4
_SPINE3 = 9
#: Joint-limit slack (rad) of the "no joint further out" check.
_LIMIT_TOL = 1e-4


class TouchRefiner:
    """The touch refine of reactions to one C (held fixed). refiner: the plain `Refiner` of
    that C; model: the resolver's `BodyModel` of the body; regions: the body's region vertex
    sets; limits: `JointLimits`."""

    def __init__(
        self,
        refiner,
        model,
        regions: dict,
        limits,
        max_root_m: float = MAX_ROOT_M,
        energy=None,
        turn: bool = True,
    ):
        """turn: when every unmet target is behind R or out of its reach, R may turn about
        its pelvis to face them and be refined again from there (`_turned`)."""
        self.ref, self.model, self.regions, self.limits = refiner, model, regions, limits
        self.max_root_m = float(max_root_m)
        self.energy = energy
        self.turn = bool(turn)
        out_c = refiner.out_c
        c_sdf = refiner.posed_sdf_c()
        c_rigid = refiner.part_sdf.pose(out_c.transforms, blend=False)
        self.reach = ReachSolver(
            model, out_c.vertices, out_c.transforms, c_sdf, c_rigid, regions, limits
        )

    # ------------------------------------------------------------------ entry point
    def run(self, aa0, t0, alternatives, keep_contact: bool | None = None):
        """R (aa0 (24, 3), t0 (3,), world) refined and brought into contact: (aa, t, info).
        alternatives: [(name, [ContactTarget, ...]), ...] (`touch.touch_alternatives`);
        keep_contact: the plain refine's (`Refiner.run`)."""
        aa_b, t_b, info = self.ref.run(aa0, t0, keep_contact)
        aa, t, tinfo = self.touch(aa_b, t_b, alternatives)
        info = dict(info)
        info.update(tinfo)
        info["refine_inter_cm3"] = tinfo.pop("_inter", info["refine_inter_cm3"])
        info.pop("_inter", None)
        info["refine_joint_change_rad"] = joint_rotation_change(aa0, aa)
        info["refine_root_move_m"] = _root_move(t, t0)
        return aa, t, info

    def touch(self, aa_b, t_b, alternatives, turn: bool | None = None):
        """The touch stages from a valid R (aa_b, t_b): (aa, t, info). turn: as the
        constructor's (None: that one)."""
        turn = self.turn if turn is None else turn
        rs = self.reach
        verts_b, G_b, _ = self.model.pose(_mats(aa_b), t_b)
        name, goals, targets, before = self._choose(alternatives, verts_b)
        base = {"touch_variant": name, "touch_iters": 0}

        def report(aa, t, met, reasons, after, stage, inter=None):
            out = dict(base)
            out["touch_stage"] = stage
            out["targets"] = [
                {
                    "c_region": tg.c_region,
                    "r_region": tg.r_region,
                    "distance_before_m": float(before[i]),
                    "distance_after_m": float(after[i]),
                    "met": bool(met[i]),
                    "reason": reasons[i],
                }
                for i, tg in enumerate(targets)
            ]
            same = aa is aa_b or np.array_equal(aa, aa_b)
            out["touch_joint_change_rad"] = 0.0 if same else joint_rotation_change(aa_b, aa)
            out["touch_max_joint_change_rad"] = 0.0 if same else float(_rel_angles(aa_b, aa).max())
            out["touch_root_move_m"] = _root_move(t, t_b)
            if inter is not None:
                out["_inter"] = float(inter)
            return aa, t, out

        n = len(goals)
        met0 = before <= TOUCH_M
        if met0.all():
            return report(aa_b, t_b, met0, [""] * n, before, "already")
        reasons = ["" if met0[i] else "not tried" for i in range(n)]
        # 3. the reach test
        live, root = [], False
        for i, g in enumerate(goals):
            if met0[i]:
                live.append(i)  # held where it is: a met target must stay met
                continue
            behind = self._behind(g, verts_b, G_b)
            if behind > BEHIND_M:
                reasons[i] = (
                    f"behind R: C's {targets[i].c_region} lies {behind:.2f} m behind R's "
                    f"{targets[i].r_region} side (R would have to reach backwards)"
                )
                continue
            need = self._root_need(g, verts_b, G_b)
            if need > self.max_root_m:
                reasons[i] = (
                    f"out of reach: C's {targets[i].c_region} is {need:.2f} m beyond the reach "
                    f"of R's {targets[i].r_region} (the root may step {self.max_root_m:.2f} m)"
                )
                continue
            root |= need > 0
            live.append(i)
        if not any(not met0[i] for i in live):
            if turn:
                out = self._turned(aa_b, t_b, alternatives, goals, met0, before, verts_b, G_b)
                if out is not None:
                    return out
            return report(aa_b, t_b, met0, reasons, before, "unmet")
        # 4. the reach, redone without the targets it cannot meet
        res, live, fails, root = self._reach(aa_b, t_b, goals, live, root)
        for i, why in fails.items():
            reasons[i] = why
        if res is None:
            return report(aa_b, t_b, met0, reasons, before, "unmet")
        base["touch_iters"] = res.iters
        # 5. validity
        aa, t, inter, why = self._validate(aa_b, t_b, res, [goals[i] for i in live], root)
        after_v = self.model.pose(_mats(aa), t)[0] if why == "" else verts_b
        after = np.array([rs.distance(g, after_v) for g in goals])
        met = after <= TOUCH_M
        if why:
            for i in range(n):
                if not met0[i] and not reasons[i].startswith("out of reach"):
                    reasons[i] = why if i in live else reasons[i]
            return report(aa_b, t_b, met0, reasons, before, "unmet")
        for i in range(n):
            reasons[i] = "" if met[i] else (reasons[i] or "not met")
        if met.sum() <= met0.sum():  # nothing gained: keep the plain refine's pose
            return report(aa_b, t_b, met0, reasons, before, "unmet")
        return report(aa, t, met, reasons, after, "met" if met.all() else "partial", inter)

    # ------------------------------------------------------------------ stages
    def _turned(self, aa_b, t_b, alternatives, goals, met0, before, verts, G):
        """R turned about its pelvis (a yaw) to face the unmet targets, made valid and touching
        by the plain refine, then touched from there (without turning again): (aa, t, info),
        kept only when it meets more targets than R as it stood and its root ends within
        `max_root_m` of where R stood; else None. info's moves and
        distances before are measured from R as it stood; touch_turn_deg is the yaw."""
        aims = [self.reach.aim(g, verts)[0] for g, m in zip(goals, met0, strict=True) if not m]
        d = np.mean(aims, axis=0) - G[0, :3, 3]
        fwd = G[_SPINE3, :3, 2]
        yaw = float(np.arctan2(fwd[2] * d[0] - fwd[0] * d[2], fwd[0] * d[0] + fwd[2] * d[2]))
        if abs(yaw) < np.radians(15.0):
            return None  # facing them already: turning changes nothing
        c, s = np.cos(yaw), np.sin(yaw)
        rot = _mats(aa_b)
        rot[0] = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]) @ rot[0]
        aa_t = np.array(aa_b, dtype=np.float64)
        aa_t[0] = _aa(rot[:1])[0]
        aa_r, t_r, _ = self.ref.run(aa_t, t_b, True)
        if _root_move(t_r, t_b) > self.max_root_m:
            return None  # the turned R touches C only after sliding further than a step
        aa, t, info = self.touch(aa_r, t_r, alternatives, turn=False)
        if _root_move(t, t_b) > self.max_root_m:
            return None
        met = np.array([tg["met"] for tg in info["targets"]])
        if met.sum() <= met0.sum():
            return None
        for tg, b in zip(info["targets"], before, strict=True):
            tg["distance_before_m"] = float(b)
        info["touch_turn_deg"] = float(np.degrees(yaw))
        info["touch_joint_change_rad"] = joint_rotation_change(aa_b, aa)
        info["touch_max_joint_change_rad"] = float(_rel_angles(aa_b, aa).max())
        info["touch_root_move_m"] = _root_move(t, t_b)
        return aa, t, info

    def _choose(self, alternatives, verts_b):
        """The reading whose targets lie nearest in all: (name, goals, targets, distances)."""
        best = None
        for name, targets in alternatives:
            goals = [self.reach.goal(tg) for tg in targets]
            d = np.array([self.reach.distance(g, verts_b) for g in goals])
            if best is None or d.sum() < best[3].sum():
                best = (name, goals, list(targets), d)
        return best

    def _behind(self, goal, verts, G) -> float:
        """How far (m) the goal lies behind the frontal plane of R's chest at the chain's base
        joint (R's facing: the spine3 frame's +Z); <= 0 in front. Only a limb reaches: a
        region on R's torso (its chain has no limb joint) is never behind."""
        if goal.base == goal.joint:
            return 0.0
        aim, _ = self.reach.aim(goal, verts)
        forward = G[_SPINE3, :3, 2]
        return -float((aim - G[goal.base, :3, 3]) @ forward)

    def _root_need(self, goal, verts, G) -> float:
        """How far (m) the goal lies beyond REACH_FRACTION of the chain's reach from its base
        joint (0 within it); G: R's posed joint transforms."""
        aim, _ = self.reach.aim(goal, verts)
        base = G[goal.base, :3, 3]
        return max(0.0, float(np.linalg.norm(aim - base)) - REACH_FRACTION * goal.reach_m)

    def _reach(self, aa_b, t_b, goals, live, root):
        """Run the reach on the live goals. When the chains alone fall short the root may
        step too; goals still missed are dropped and the reach runs again without them.
        Returns (ReachResult or None, the goals met or held, {goal: reason}, root used)."""
        fails = {}
        for _ in range(3):
            res = self.reach.solve(
                aa_b, t_b, [goals[i] for i in live], root=root, max_root_m=self.max_root_m
            )
            verts = self.model.pose(res.rot, res.transl)[0]
            dist = {i: self.reach.distance(goals[i], verts) for i in live}
            missed = [i for i in live if dist[i] > TOUCH_M]
            if not missed:
                return res, live, fails, root
            if not root:  # the chains alone fell short: the root may step
                root = True
                continue
            for i in missed:
                fails[i] = (
                    f"blocked: the reach ended {dist[i]:.3f} m away (C's body or R's joint "
                    "limits in the way)"
                )
            live = [i for i in live if i not in missed]
            if not live:
                break
        return None, live, fails, root

    def _validate(self, aa_b, t_b, res, goals, root):
        """(aa, t, exact Inter, "" or why the result is dropped) for a reach result.

        Above 1 cm³ of exact Inter the reach runs again from there testing every candidate
        vertex (a polish, legs and pelvis still fixed); still above, the penalty resolver
        clears the overlap, its joints go back into their limits, the legs, the pelvis and
        the root's height back to the plain refine's, and a polish brings the targets back."""
        ref, rs = self.ref, self.reach
        kw = {"root": root, "max_root_m": self.max_root_m, "limits_from": aa_b, "root_from": t_b}
        rot, t = res.rot, res.transl
        verts = self.model.pose(rot, t)[0]
        inter = ref.inter_vertices(verts)
        if inter > REFINE_INTER_CM3:
            res = rs.solve(_aa(rot), t, goals, max_queries=None, max_iters=12, **kw)
            rot, t = res.rot, res.transl
            verts = self.model.pose(rot, t)[0]
            inter = ref.inter_vertices(verts)
        if inter > REFINE_INTER_CM3:  # the resolver clears it; its joints back into limits
            aa, t, _ = ref.resolve(_aa(rot), t)
            aa = project_to_limits(aa, widened_limits(self.limits, aa_b))
            aa[FROZEN_JOINTS] = aa_b[FROZEN_JOINTS]  # the feet where they were
            t = np.array([t[0], t_b[1], t[2]])
            res = rs.solve(aa, t, goals, max_queries=None, max_iters=12, **kw)
            rot, t = res.rot, res.transl
            verts = self.model.pose(rot, t)[0]
            inter = ref.inter_vertices(verts)
        if inter > REFINE_INTER_CM3:
            return aa_b, t_b, inter, f"no valid pose: exact Inter {inter:.1f} cm³ at the touch"
        aa = _keep_unturned(rot, aa_b)
        # measured again on the pose as returned (axis-angle, posed by `Body.forward`)
        inter = ref.inter(aa, t)
        if inter > REFINE_INTER_CM3:
            return aa_b, t_b, inter, f"no valid pose: exact Inter {inter:.1f} cm³ at the touch"
        if any(rs.distance(g, verts) > TOUCH_M for g in goals):
            return aa_b, t_b, inter, "no valid pose: clearing the overlap pushed the touch apart"
        why = self._guarantees(aa_b, t_b, aa, t, verts)
        if why:
            return aa_b, t_b, inter, why
        return aa, t, inter, ""

    def _guarantees(self, aa_b, t_b, aa, t, verts) -> str:
        """What fails of the feet, balance, joint-limit and prior-energy guarantees ("" when
        they all hold)."""
        faces = self.ref.faces
        verts_b = self.model.pose(_mats(aa_b), t_b)[0]
        bal_b = balance(verts_b, faces, self.regions)
        bal = balance(verts, faces, self.regions)
        drift = float(np.abs(bal.sole_heights - bal_b.sole_heights).max())
        if drift > FEET_M:
            return f"the feet would move {drift:.3f} m off their height"
        if bal.com_outside_m > max(COM_OVER_M, bal_b.com_outside_m + COM_M):
            return (
                f"balance: the centre of mass would be {bal.com_outside_m:.3f} m outside the feet"
            )
        worse = limit_violation(aa, self.limits) - limit_violation(aa_b, self.limits)
        if worse.max() > _LIMIT_TOL:
            return "joint limits: the touch would take a joint outside its limits"
        if self.energy is not None:
            e_b, e = (float(x) for x in self.energy(np.stack([aa_b, aa])))
            if np.isfinite(e_b) and e > e_b * (1.0 + ENERGY_RISE):
                return f"contorted: the pose prior's energy would rise from {e_b:.0f} to {e:.0f}"
        return ""


def _root_move(t, t_ref) -> float:
    """The horizontal distance (m) between two root translations."""
    return float(np.hypot(*(np.asarray(t) - t_ref)[[0, 2]]))


def _mats(aa):
    from gnochi_core.body.rotations import axis_angle_to_matrix

    return axis_angle_to_matrix(np.asarray(aa, dtype=np.float64))


def _aa(rot):
    from gnochi_core.body.rotations import matrix_to_axis_angle

    return matrix_to_axis_angle(rot)


def _keep_unturned(rot: np.ndarray, aa_ref: np.ndarray) -> np.ndarray:
    """Local rotations (24, 3, 3) as axis-angle; the joints the touch did not turn keep the
    plain refine's values bit for bit (a round trip through matrices would not)."""
    out = _aa(rot)
    same = np.abs(rot - _mats(aa_ref)).max(axis=(1, 2)) < 1e-12
    out[same] = aa_ref[same]
    return out


def _rel_angles(aa0, aa1) -> np.ndarray:
    """(24,) geodesic angle (rad) between two poses' local rotations, joint by joint."""
    R0, R1 = _mats(aa0), _mats(aa1)
    rel = np.swapaxes(R0, -1, -2) @ R1
    return np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0))
