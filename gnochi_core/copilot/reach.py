"""Reach: damped least-squares IK that brings regions of R onto regions of C (numpy only).

`ReachSolver` moves the limb chain that carries each R region (for a palm: wrist, elbow,
shoulder, collar, then the spine, ever stiffer) so that the region's centre vertex (the
*effector*) lands on the nearest point of C's region, lifted `CLEARANCE_M` along C's surface
normal, with the region's mean normal turned to face C's surface. Each iteration solves

    min_dq  Σ_targets |J_p dq + r_p|² + W_ALIGN² |J_n dq + r_n|²
            + K_COLLIDE Σ_active (g_v dq + δ_v)² + dq^T D dq

over the chain joints' world-frame rotation increments (the penalty resolver's degrees of
freedom, `collision.resolver.kinematics`), plus the root's horizontal translation when a
target is beyond the chain's reach. r_p is the effector's offset from its goal (capped at
MAX_PULL_M per iteration), r_n the sum of the two unit normals, and the collision rows keep
R's moving vertices outside C (C's posed part SDF, the rigid grids: fast; the exact lattice
check after the reach decides validity). D weighs each joint's rotation by its stiffness
(`JOINT_COST`), so the arm moves before the spine and the root moves last. Legs and the
pelvis never move, and the root moves only horizontally, so the feet keep their heights.
Each step is capped (MAX_ROT_STEP, MAX_ROOT_STEP) and every moved joint is projected into its
limits (widened to the start pose where that was already outside them: a joint is never
taken further out than it was); the root's total move is at most `max_root_m`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gnochi_core.body.joint_limits import (
    JointLimits,
    limit_components,
    project_to_limits,
    widened_limits,
)
from gnochi_core.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from gnochi_core.body.skeleton import JOINT_INDEX, NUM_JOINTS, PARENTS
from gnochi_core.collision.resolver.kinematics import (
    DOF,
    apply_increment,
    joint_points,
    normal_rows,
    point_jacobians,
    vertex_arms,
)
from gnochi_core.synth.contacts import region_faces, surface_distance

__all__ = [
    "CLEARANCE_M",
    "JOINT_COST",
    "Goal",
    "ReachResult",
    "ReachSolver",
    "FROZEN_JOINTS",
]

#: The goal lies this far (m) off C's surface, along its normal: resting on it, not in it.
CLEARANCE_M = 0.003
#: Collision rows hold R's vertices this far (m) outside C (less than the goal's clearance).
COLLIDE_CLEARANCE_M = 0.001
#: The reach is done once every target is within tol_m and nothing is deeper than this (m)
#: inside C (the exact check and the resolver after it settle the rest).
COLLIDE_TOL_M = 0.002
#: Vertices within this distance (m) beyond the collision clearance are watched.
COLLIDE_WATCH_M = 0.03
#: Weight of a collision row against a target row.
K_COLLIDE = 20.0
#: Weight of the facing term (m per unit of normal mismatch).
W_ALIGN = 0.2
#: The facing term grows from 0 to W_ALIGN as the effector comes within this (m) of its goal.
ALIGN_FROM_M = 0.2
#: Within this distance (m) of C's region, R's nearest region vertex is pulled onto it, and
#: the centre's pull drops to CENTRE_PULL_NEAR of its weight.
NEAR_FROM_M = 0.05
CENTRE_PULL_NEAR = 0.3
#: Weight of the distance to C's region centroid in the choice of the goal point (< 1: the
#: side the effector comes from still counts).
CENTRE_WEIGHT = 1.0
#: While the effector is off to the side of its goal by l (m), the goal is lifted
#: min(APPROACH_M, APPROACH_GAIN * l) off C's surface.
APPROACH_M = 0.06
APPROACH_GAIN = 0.5
#: The effector is pulled at most this far (m) per iteration.
MAX_PULL_M = 0.04
#: Per-iteration caps: joint rotation (rad), root translation (m).
MAX_ROT_STEP = 0.12
MAX_ROOT_STEP = 0.03
#: Damping scale (m² per rad²) times a joint's cost: the price of turning it.
DAMPING = 2.0e-3
#: Relative stiffness of the joints a reach may turn; the root translation's cost is per m².
JOINT_COST = {
    "left_hand": 20.0,
    "right_hand": 20.0,
    "left_wrist": 1.5,
    "right_wrist": 1.5,
    "left_elbow": 1.0,
    "right_elbow": 1.0,
    "left_shoulder": 1.0,
    "right_shoulder": 1.0,
    "left_collar": 8.0,
    "right_collar": 8.0,
    "neck": 10.0,
    "head": 10.0,
    "spine3": 20.0,
    "spine2": 20.0,
    "spine1": 20.0,
}
ROOT_COST = 400.0
#: The root (pelvis) and the legs never turn in a reach.
_FROZEN = {"pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle"}
_FROZEN |= {"right_ankle", "left_foot", "right_foot"}
FROZEN_JOINTS = np.array(sorted(JOINT_INDEX[n] for n in _FROZEN))
#: Vertices the rigid grids put closer than this (m) to C are measured again with the
#: blend-zone walk.
BLEND_BELOW_M = 0.015
#: The reach stops after this many iterations that bring the targets no closer (1 mm).
STALL_ITERS = 6
#: At most this many of R's vertices are tested against C per iteration.
MAX_COLLIDE_QUERIES = 200


@dataclass
class Goal:
    """One target's geometry: C's region (posed vertices, outward normals, the posed
    triangles of its surface and their longest edge, m), R's region, its
    effector vertex and the patch whose mean normal must face C, the effector's joint and
    the chain of joints that may turn for it (effector first), and the chain's reach (m)
    from its base joint."""

    c_points: np.ndarray
    c_normals: np.ndarray
    c_tris: np.ndarray
    c_edge: float
    r_idx: np.ndarray
    effector: int
    patch: np.ndarray
    joint: int
    chain: tuple[int, ...]
    base: int
    reach_m: float


@dataclass
class ReachResult:
    """rot (24, 3, 3) local rotations and transl (3,) of R; offsets (n,) m: each target's
    distance at the end; iters: iterations run; collide_m: the deepest collision row
    (m, negative = inside C by the rigid grids) at the end."""

    rot: np.ndarray
    transl: np.ndarray
    offsets: np.ndarray
    iters: int
    collide_m: float


def _nearest_pair(goal: Goal, verts: np.ndarray):
    """(R vertex, C point (3,), C's normal there (3,), distance (m)) of the nearest pair of
    R-region and C-region vertices."""
    x = verts[goal.r_idx]
    q = goal.c_points
    d2 = (x * x).sum(1)[:, None] - 2.0 * (x @ q.T) + (q * q).sum(1)[None]
    i, k = np.unravel_index(int(np.argmin(d2)), d2.shape)
    return int(goal.r_idx[i]), q[k], goal.c_normals[k], float(np.sqrt(max(d2[i, k], 0.0)))


def _chain(joint: int) -> tuple[int, ...]:
    """The joints from `joint` up to (not including) the pelvis, skipping frozen ones."""
    out, j = [], joint
    names = list(JOINT_INDEX)
    while j > 0:
        if names[j] not in _FROZEN and names[j] in JOINT_COST:
            out.append(j)
        j = int(PARENTS[j])
    return tuple(out)


def _base(chain: tuple[int, ...]) -> int:
    """The chain's most proximal cheap joint (cost <= the collar's): the reach is measured
    from it. A chain of stiff joints only (a torso region) is based at its effector joint."""
    cheap = [j for j in chain if JOINT_COST[list(JOINT_INDEX)[j]] <= JOINT_COST["left_collar"]]
    return cheap[-1] if cheap else chain[0] if chain else 0


class ReachSolver:
    """IK towards contact goals on C for one body and one C (held fixed).

    model: the resolver's `BodyModel` of the body; verts_c (V, 3), G_c (24, 4, 4): C's
    posed vertices and joint transforms; c_sdf, c_rigid: C's posed part SDF, with the
    blend-zone walk and without (`PartSDF.pose(G, blend=...)`);
    regions: the body's region vertex sets; limits: `JointLimits`."""

    def __init__(
        self, model, verts_c: np.ndarray, G_c: np.ndarray, c_sdf, c_rigid, regions: dict, limits
    ):
        self.m, self.verts_c, self.G_c, self.c_sdf = model, verts_c, G_c, c_sdf
        self.c_rigid = c_rigid
        self.regions, self.limits = regions, limits
        self._dominant = model.weights.argmax(1)
        self._centre = {}
        names = list(JOINT_INDEX)
        self.cost = np.array([JOINT_COST.get(n, np.inf) for n in names])

    # ------------------------------------------------------------------ set-up
    def effector(self, r_region: str) -> tuple[int, np.ndarray]:
        """(effector vertex, patch): the region's vertex nearest its rest centroid, and the
        region's vertices within 4 cm of it (their mean normal is the region's facing)."""
        hit = self._centre.get(r_region)
        if hit is None:
            idx = np.asarray(self.regions[r_region])
            rest = self.m.rest_vertices[idx]
            k = int(np.argmin(((rest - rest.mean(0)) ** 2).sum(1)))
            near = np.linalg.norm(rest - rest[k], axis=1) <= 0.04
            hit = (int(idx[k]), idx[near])
            self._centre[r_region] = hit
        return hit

    def goal(self, target) -> Goal:
        """The `Goal` of one `touch.ContactTarget`."""
        c_idx = np.asarray(self.regions[target.c_region])
        r_idx = np.asarray(self.regions[target.r_region])
        eff, patch = self.effector(target.r_region)
        joint = int(self._dominant[eff])
        chain = _chain(joint)
        base = _base(chain)
        rest_j = self.m.rest_joints
        # reach: the bone lengths from the base down to the effector's joint, then to it
        path, j = [], joint
        while j != base and j > 0:
            path.append(j)
            j = int(PARENTS[j])
        reach = float(np.linalg.norm(self.m.rest_vertices[eff] - rest_j[joint]))
        reach += sum(float(np.linalg.norm(rest_j[k] - rest_j[PARENTS[k]])) for k in path)
        tris = self.verts_c[self.m.faces[region_faces(self.m.faces, c_idx)]]
        return Goal(
            c_points=self.verts_c[c_idx],
            c_normals=self.m.vertex_normals(self.verts_c, c_idx),
            c_tris=tris,
            c_edge=float(np.linalg.norm(tris - np.roll(tris, 1, axis=1), axis=2).max()),
            r_idx=r_idx,
            effector=eff,
            patch=patch,
            joint=joint,
            chain=chain,
            base=base,
            reach_m=reach,
        )

    def aim(self, goal: Goal, verts: np.ndarray):
        """(goal point (3,), C's normal there (3,)) for R's current vertices: the C-region
        vertex that minimizes its distance to the effector plus CENTRE_WEIGHT times its
        distance to the region's centroid (a hand lands towards the middle of a shoulder,
        on the side it comes from), lifted CLEARANCE_M along its normal."""
        x = verts[goal.effector]
        q = goal.c_points
        score = np.linalg.norm(q - x, axis=1) + CENTRE_WEIGHT * np.linalg.norm(
            q - q.mean(0), axis=1
        )
        k = int(np.argmin(score))
        n = goal.c_normals[k]
        return goal.c_points[k] + CLEARANCE_M * n, n

    def distance(self, goal: Goal, verts: np.ndarray) -> float:
        """The target's distance (m): R's region vertices to C's region surface."""
        return surface_distance(verts[goal.r_idx], goal.c_tris)

    # ------------------------------------------------------------------ the solve
    def solve(
        self,
        aa0: np.ndarray,
        t0: np.ndarray,
        goals: list[Goal],
        *,
        root: bool = False,
        max_root_m: float = 0.3,
        max_iters: int = 40,
        tol_m: float = 0.007,
        max_queries: int | None = MAX_COLLIDE_QUERIES,
        limits_from=None,
        root_from=None,
    ) -> ReachResult:
        """IK from R (aa0 (24, 3), t0 (3,)) towards the goals; root: whether the root may
        move (horizontally, at most max_root_m in all from root_from, default t0).
        max_queries: R's vertices tested against C per iteration (None: every candidate, and
        the reach goes on until nothing is inside C). limits_from: the pose (24, 3) whose
        components widen the limits (default aa0)."""
        m = self.m
        moved = sorted({j for g in goals for j in g.chain})
        cols = [3 * j + k for j in moved for k in range(3)]
        if root:
            cols += [72, 74]
        cols = np.array(cols, dtype=np.int64)
        damp = np.array(
            [self.cost[j] for j in moved for _ in range(3)] + ([ROOT_COST] * 2 if root else [])
        )
        damp = DAMPING * damp
        lim = widened_limits(self.limits, aa0 if limits_from is None else limits_from)
        root_from = np.array(t0 if root_from is None else root_from, dtype=np.float64)
        self._max_queries = max_queries
        col_tol = COLLIDE_TOL_M if max_queries is not None else 0.0
        rot = axis_angle_to_matrix(aa0)
        t = np.array(t0, dtype=np.float64)
        # the vertices that may move: those carried by a moved joint (all, with the root)
        # the vertices a moved joint carries (its subtree's skinning weight); all with the root
        self._carried = (
            (m.weights @ m.sub.T)[:, moved].max(1) > 0.02
            if not root
            else np.ones(len(m.weights), bool)
        )
        self._inside = np.zeros(0, np.int64)
        best, stall, it, collide = np.inf, 0, 0, 0.0
        offsets, dists = np.zeros(len(goals)), np.zeros(len(goals))
        for it in range(max_iters + 1):
            verts, G, A = m.pose(rot, t)
            Jrows, res = [], []
            for gi, g in enumerate(goals):
                aim, n_c = self.aim(g, verts)
                x = verts[g.effector]
                # approach from outside: the goal is lifted along C's normal while the
                # effector is off to the side of it, and comes down as it arrives above
                rel = x - aim
                lateral = float(np.linalg.norm(rel - (rel @ n_c) * n_c))
                aim = aim + min(APPROACH_M, APPROACH_GAIN * lateral) * n_c
                r_p = x - aim
                offsets[gi] = float(np.linalg.norm(r_p))
                arms = vertex_arms(
                    joint_points(A, m.rest_vertices[[g.effector]]),
                    m.weights[[g.effector]],
                    G[:, :3, 3],
                    m.sub,
                )
                Jp = point_jacobians(arms)[0]
                n_r = m.vertex_normals(verts, g.patch).mean(0)
                n_r /= max(np.linalg.norm(n_r), 1e-9)
                s = m.weights[g.effector] @ m.sub.T  # (24,) weight carried by each subtree
                Jn = point_jacobians((s[:, None] * n_r[None])[None])[0]
                Jn[:, 72:] = 0.0
                pull = min(1.0, MAX_PULL_M / max(offsets[gi], 1e-12))
                # the facing term comes in as the effector nears its goal
                w_al = W_ALIGN * float(np.clip((ALIGN_FROM_M - offsets[gi]) / ALIGN_FROM_M, 0, 1))
                # near C, R's region vertex nearest C's region is pulled onto it too (a
                # palm settles on a round shoulder with its nearest part, not its centre)
                v, q, n_q, gap = _nearest_pair(g, verts)
                near = float(np.clip((NEAR_FROM_M - gap) / NEAR_FROM_M, 0.0, 1.0))
                w_c = 1.0 - (1.0 - CENTRE_PULL_NEAR) * near
                Jv = point_jacobians(
                    vertex_arms(
                        joint_points(A, m.rest_vertices[[v]]), m.weights[[v]], G[:, :3, 3], m.sub
                    )
                )[0]
                Jrows += [w_c * Jp, w_al * Jn, near * Jv]
                res += [
                    w_c * pull * r_p,
                    w_al * (n_r + n_c),
                    near * (verts[v] - q - CLEARANCE_M * n_q),
                ]
                # the surface distance is at least the gap to C's region vertices less twice
                # the longest edge of its faces (each face has a region vertex, and every
                # point of a face lies within an edge of its corners): it is measured only
                # once it may be under the tolerance
                dists[gi] = self.distance(g, verts) if gap - 2 * g.c_edge <= tol_m else gap
            crow, cres = self._collide(verts, G, A, it)
            collide = float(cres.min()) if len(cres) else 1.0
            lrow, lres = _limit_rows(rot, G, moved, lim)
            crow, cres = np.concatenate([crow, lrow]), np.concatenate([cres, lres])
            total = float(dists.sum())
            if dists.max() <= tol_m and collide >= -col_tol:
                break
            if total < best - 1e-3:
                best, stall = total, 0
            else:
                stall += 1
            if it == max_iters or stall >= STALL_ITERS:
                break
            dq = self._step(np.concatenate(Jrows), np.concatenate(res), crow, cres, cols, damp)
            full = np.zeros(DOF)
            full[cols] = dq
            rot, t = apply_increment(rot, G[:, :3, :3], t, full, m.parents)
            rot = _project(rot, moved, lim)
            if root:
                t = _clamp_root(t, root_from, max_root_m)
        return ReachResult(rot, t, dists.copy(), it, collide)

    def _collide(self, verts, G, A, it):
        """Collision rows (n, 75) and residuals δ - clearance (n,) of R's movable vertices
        near C: those whose capsule comes within the watch band of C's capsules
        (`BodyModel.near`), at most MAX_COLLIDE_QUERIES of them (a shifting stride; the
        vertices found inside C last time are always tested again), in C's part SDF."""
        m = self.m
        carried = self._carried
        idx = m.near(
            verts,
            G,
            self.verts_c,
            self.G_c,
            COLLIDE_CLEARANCE_M + COLLIDE_WATCH_M,
            keep=lambda i: i[carried[i]],
        )
        cap = self._max_queries
        if cap is not None and len(idx) > cap:
            stride = -(-len(idx) // cap)
            idx = np.union1d(idx[it % stride :: stride], self._inside)
        self.last_queries = len(idx)
        if len(idx) == 0:
            self._inside = np.zeros(0, np.int64)
            return np.zeros((0, DOF)), np.zeros(0)
        d, n = self._sdf_c(verts[idx])
        self._inside = idx[d < COLLIDE_CLEARANCE_M]
        near = np.flatnonzero(d < COLLIDE_CLEARANCE_M + COLLIDE_WATCH_M)
        if len(near) == 0:
            return np.zeros((0, DOF)), np.zeros(0)
        idx, d, n = idx[near], d[near], n[near]
        arms = vertex_arms(
            joint_points(A, m.rest_vertices[idx]), m.weights[idx], G[:, :3, 3], m.sub
        )
        return normal_rows(arms, n), d - COLLIDE_CLEARANCE_M

    def _sdf_c(self, points: np.ndarray):
        """(d, outward normals) of points against C: the rigid grids for all, then the
        blend-zone walk (`collision.sdf.fast`) for those the grids put within
        BLEND_BELOW_M, where the rigid answer can be a centimetre or two off."""
        d, n = self.c_rigid.sdf_and_grad(points)
        d, n = np.asarray(d, np.float64), np.asarray(n, np.float64)
        close = np.flatnonzero(d < BLEND_BELOW_M)
        if close.size:
            db, nb = self.c_sdf.sdf_and_grad(points[close])
            d[close], n[close] = db, nb
        return d, n

    @staticmethod
    def _step(J, r, crow, cres, cols, damp) -> np.ndarray:
        """The damped least-squares step over the columns `cols`, with the collision rows as
        one-sided penalties: active when violated now, or when the step would violate them
        (two rounds of growing the active set)."""
        Jc = J[:, cols]
        H = Jc.T @ Jc + np.diag(damp)
        b = -(Jc.T @ r)
        C = crow[:, cols] if len(crow) else np.zeros((0, len(cols)))
        active = cres < 0
        dq = np.zeros(len(cols))
        for _ in range(3):
            Ca = C[active]
            Hk = H + K_COLLIDE * (Ca.T @ Ca)
            bk = b - K_COLLIDE * (Ca.T @ cres[active])
            dq = np.linalg.solve(Hk, bk)
            grow = ~active & (cres + C @ dq < 0)
            if not grow.any():
                break
            active |= grow
        # caps, each joint's rotation and the root translation on its own: one joint at its
        # cap (a wrist turning to face C) does not slow the others
        nrot = len(cols) - (2 if cols[-1] == 74 else 0)
        w = dq[:nrot].reshape(-1, 3)
        w *= np.minimum(1.0, MAX_ROT_STEP / np.maximum(np.linalg.norm(w, axis=1), 1e-12))[:, None]
        if nrot < len(cols):
            dq[nrot:] *= min(1.0, MAX_ROOT_STEP / max(np.linalg.norm(dq[nrot:]), 1e-12))
        return dq


#: Limit rows hold each component this far (rad) inside its bound.
LIMIT_MARGIN = 0.01
#: Components within this (rad) of a bound get a limit row.
LIMIT_NEAR = 0.3
#: Weight of a limit row (per rad) against a target row (per m).
K_LIMIT = 1.0
_FD = 1e-5


def _limit_rows(rot: np.ndarray, G: np.ndarray, moved: list[int], lim: JointLimits):
    """One-sided rows (n, 75) and residuals (n,) that keep the moved joints' limit
    components inside [lo + margin, hi - margin], each as sqrt(K_LIMIT / K_COLLIDE) of a
    collision row; only components within LIMIT_NEAR of a bound get one. A world increment
    ω_j of joint j turns its local rotation by R_w,jᵀ ω_j (to first order, whatever its
    ancestors do), so the components' Jacobian is the finite-difference one in j's frame,
    times R_w,jᵀ."""
    mv = np.array([j for j in moved if lim.limited[j]], dtype=np.int64)
    empty = np.zeros((0, DOF)), np.zeros(0)
    if mv.size == 0:
        return empty
    c0 = _components(rot[mv], lim.twist_axis[mv])
    lo, hi = lim.lo[mv] + LIMIT_MARGIN, lim.hi[mv] - LIMIT_MARGIN
    near = np.flatnonzero(((c0 - lo) < LIMIT_NEAR).any(1) | ((hi - c0) < LIMIT_NEAR).any(1))
    if near.size == 0:
        return empty
    mv, c0, lo, hi = mv[near], c0[near], lo[near], hi[near]
    k = len(mv)
    R = rot[mv]
    steps = axis_angle_to_matrix(np.eye(3) * _FD)  # (3, 3, 3): a small turn about x, y, z
    moved_R = (R[:, None] @ steps[None]).reshape(-1, 3, 3)  # (k * 3, 3, 3)
    c1 = _components(moved_R, np.repeat(lim.twist_axis[mv], 3)).reshape(k, 3, 3)
    Jl = np.swapaxes(c1 - c0[:, None, :], 1, 2) / _FD  # (k, component, local axis)
    Jw = Jl @ np.swapaxes(G[mv, :3, :3], -1, -2)  # d components / d ω_j (world frame)
    w = np.sqrt(K_LIMIT / K_COLLIDE)
    rows, res = [], []
    for sign, gap in ((1.0, c0 - lo), (-1.0, hi - c0)):
        a, comp = np.nonzero(np.isfinite(gap) & (gap < LIMIT_NEAR))
        if a.size == 0:
            continue
        r = np.zeros((a.size, DOF))
        cols = 3 * mv[a][:, None] + np.arange(3)[None]
        np.put_along_axis(r, cols, sign * w * Jw[a, comp], axis=1)
        rows.append(r)
        res.append(w * gap[a, comp])
    if not rows:
        return empty
    return np.concatenate(rows), np.concatenate(res)


def _components(R: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Limit components (m, 3) of local rotations R (m, 3, 3) with twist axes (m,)."""
    return limit_components(matrix_to_axis_angle(R), axes)


def _project(rot: np.ndarray, moved: list[int], lim: JointLimits) -> np.ndarray:
    """The moved joints' local rotations projected into the (widened) limits."""
    aa = matrix_to_axis_angle(rot[moved])
    full = np.zeros((NUM_JOINTS, 3))
    full[moved] = aa
    proj = project_to_limits(full, lim)[moved]
    changed = np.flatnonzero(np.any(proj != aa, axis=1))
    if changed.size:
        out = rot.copy()
        out[np.asarray(moved)[changed]] = axis_angle_to_matrix(proj[changed])
        return out
    return rot


def _clamp_root(t: np.ndarray, t0: np.ndarray, max_root_m: float) -> np.ndarray:
    d = t - t0
    d[1] = 0.0
    n = float(np.hypot(d[0], d[2]))
    if n > max_root_m:
        d *= max_root_m / n
    return t0 + d
