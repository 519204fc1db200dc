"""The copilot's exact refine (beyond the paper): R made valid against C held fixed.

`Copilot.generate(refine=True)` / `Copilot.refine` call `Refiner`: the SDF penalty resolver
on R alone, then rigid backstops, each result measured on the exact check's lattice, so the
exact Inter always ends <= 1 cm³ (REFINE_INTER_CM3). numpy only: it runs inside Blender.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from gnochi_core.util.arrays import in_box
from gnochi_core.util.memo import once

if TYPE_CHECKING:
    from gnochi_core.body.model import Body
    from gnochi_core.pose import Pose


#: The refine's promise (docs/contracts.md, "Metrics"): exact Inter <= 1 cm³ on the `check`
#: metric's lattice.
REFINE_INTER_CM3 = 1.0
#: The backstop's bisection bracket (m): its answer lies this close to a placement that still
#: overlaps, so the bodies end within this distance of each other (in contact: <= 1 cm).
BACKSTOP_TOL_M = 0.002
#: The backstop's first trial distance (m); it doubles until R clears C.
BACKSTOP_START_M = 0.01
#: Horizontal directions the backstop tries, fanned evenly around C's pelvis -> R's pelvis.
BACKSTOP_DIRECTIONS = 8
#: A resolver result whose pose prior energy (21 body joints) rises by more than this share
#: over R as given is contorted: the refine goes on to the rigid stages from R as given.
REFINE_ENERGY_RISE = 0.25
#: The contact test queries the vertices of each body within this distance (m) of the other's
#: bounding box: 1 cm of contact plus a margin well above the part SDF's error (< 4 mm).
TOUCH_BOX_M = 0.025


class Refiner:
    """The exact refine of reactions to one C (held fixed): resolver, then guaranteed backstops.

    The penalty resolver alone stops at its step limit, and 1.7% of ID samples that start
    deep inside C (up to 17,000 cm³) end above 1 cm³. So each stage's result is measured on
    the exact check's lattice (numpy winding numbers), and the first that keeps the promise
    (Inter <= 1 cm³, and in contact when R was or `run`'s keep_contact asks) is returned:

    1. ``resolver``: one resolver pass; 2. ``resolver x2``: a second pass from where the
    first stopped (at its step limit); a resolver result that contorts R (prior energy up by
    more than REFINE_ENERGY_RISE, with `energy`) is not kept, and the rigid stages below then
    start from R as given; 3. ``input``: R as given, when it is valid and
    touching and the resolver pushed it out of contact; 4. ``backstop+resolver`` /
    ``backstop``: R (the passes' best) translated rigidly, horizontally, the least distance
    that clears it (`push_out`), then a resolver pass from there, kept when it is still
    valid and touching; 5. ``pull-in``: a valid R out of contact slid back towards C until
    it touches.

    The backstop always terminates valid: bodies are bounded, and past the distance where
    their extents along the direction part, no lattice centre is inside both. Its bisection
    ends BACKSTOP_TOL_M from an overlapping placement, so the bodies touch. Everything is
    numpy (it runs inside Blender); contact of the resolver's results is judged by the fast
    part-SDF estimate (`touching`), the backstop's by construction.
    """

    def __init__(
        self,
        body: Body,
        part_sdf,
        skin_faces: np.ndarray,
        pose_c: Pose,
        max_steps: int | None = None,
        energy=None,
    ):
        """body: the `Body`; part_sdf: its fast part SDF (`collision.sdf.fast`); skin_faces:
        (F', 3) the main-skin faces the exact check measures (`main_skin_faces`); energy:
        axis_angle (n, 24, 3) -> (n,) pose prior energies, or None (no plausibility test)."""
        self.energy = energy
        from gnochi_core.collision.metrics.lattice import VOXEL

        self.body, self.part_sdf, self.pose_c, self.voxel = body, part_sdf, pose_c, VOXEL
        self.overrides = {} if max_steps is None else {"max_steps": int(max_steps)}
        self.out_c = body.forward(pose_c.axis_angle, pose_c.transl)
        self.faces = skin_faces
        self._sdf_c = None  # C's posed part SDF, for the contact estimate
        self._cross_c = None  # C's lattice crossings over its own xz extent, for `inter`
        v = self.out_c.vertices
        self._box_c = (v.min(0), v.max(0))

    # -------------------------------------------------------------- measurements
    def inter(self, aa, t) -> float:
        """Exact lattice Inter (cm³) of R (aa, t) with C: `check_pair`'s definition.

        C's crossings with the lattice columns are found once, over C's whole xz extent; each
        call finds R's over the bounding-box overlap only and counts the centres inside both
        (`intersection_volume_crossings`, the count `intersection_volume` makes: tests check
        that the two agree)."""
        return self.inter_vertices(self.body.forward(aa, t).vertices)

    def inter_vertices(self, v_r: np.ndarray) -> float:
        """`inter` for R's posed vertices (V, 3)."""
        from gnochi_core.collision.metrics.lattice import column_crossings
        from gnochi_core.collision.metrics.volume import intersection_volume_crossings

        lo = np.maximum(self._box_c[0], v_r.min(0))
        hi = np.minimum(self._box_c[1], v_r.max(0))
        if np.any(lo > hi):
            return 0.0
        if self._cross_c is None:
            self._cross_c = column_crossings(self.out_c.vertices, self.faces, self.voxel)
        cross_r = column_crossings(v_r, self.faces, self.voxel, (lo[[0, 2]], hi[[0, 2]]))
        return intersection_volume_crossings(self._cross_c, cross_r) * 1e6

    def posed_sdf_c(self):
        """C's posed part SDF (with the blend-zone walk), built once."""
        if self._sdf_c is None:
            self._sdf_c = self.part_sdf.pose(self.out_c.transforms)
        return self._sdf_c

    def touching(self, aa, t, inter: float) -> bool:
        """Contact (docs/contracts.md, "Metrics"): Inter > 0, or min distance <= 1 cm, the
        distance estimated from either body's vertices in the other's part SDF.

        Only vertices inside the other body's bounding box grown by TOUCH_BOX_M are queried:
        any other vertex is farther than that from every vertex of the other body, so its
        signed distance is well above 1 cm and cannot decide contact. `touching_reference`
        queries every vertex (`collision.metrics.estimate`); tests check that they agree."""
        from gnochi_core.collision.metrics.check import CONTACT_M

        if inter > 0:
            return True
        out_r = self.body.forward(aa, t)
        v_r, v_c = out_r.vertices, self.out_c.vertices
        m = TOUCH_BOX_M
        near_r = in_box(v_r, self._box_c[0] - m, self._box_c[1] + m)
        if near_r.any() and float(self.posed_sdf_c().sdf(v_r[near_r]).min()) <= CONTACT_M:
            return True
        near_c = in_box(v_c, v_r.min(0) - m, v_r.max(0) + m)
        if not near_c.any():
            return False
        sdf_r = self.part_sdf.pose(out_r.transforms)
        return float(sdf_r.sdf(v_c[near_c]).min()) <= CONTACT_M

    def touching_reference(self, aa, t, inter: float) -> bool:
        """`touching` with every vertex of both bodies queried (`estimate_min_distance`)."""
        from gnochi_core.collision.metrics.check import CONTACT_M
        from gnochi_core.collision.metrics.estimate import estimate_min_distance

        if inter > 0:
            return True
        out_r = self.body.forward(aa, t)
        return (
            estimate_min_distance(self.part_sdf, self.out_c, out_r, self.posed_sdf_c()) <= CONTACT_M
        )

    def resolve(self, aa, t):
        from gnochi_core.collision.resolver.solver import resolve_poses

        # the exact blend-zone walk throughout: a rigid-grid first stage (2x faster steps)
        # overshot and left 3 of 8 trained-model hugs 1.7 cm apart, out of contact
        res = resolve_poses(
            self.body,
            self.pose_c.axis_angle,
            self.pose_c.transl,
            aa,
            t,
            fixed=("a",),
            sdf=self.part_sdf,
            **self.overrides,
        )
        return res.axis_angle_b, res.transl_b, int(res.steps)

    # -------------------------------------------------------------- the stages
    def run(self, aa0, t0, keep_contact: bool | None = None):
        """R (aa0 (24, 3), t0 (3,), world) refined: (aa, t, info). info: refine_stage (which
        stage answered, see the class), refine_steps (resolver steps, all passes),
        refine_backstop_m (rigid distance moved), refine_inter_cm3 (exact, final).

        keep_contact: whether the result must touch C; None: when R as given touches C
        (`gnochi resolve` passes whether the pair touched before its own resolver ran)."""
        steps, limit = 0, REFINE_INTER_CM3
        # the input is measured only when a result is out of contact (touching input must
        # stay touching) or the stages fall back on it: most refines never need it
        i0 = once(lambda: self.inter(aa0, t0))
        touching0 = once(lambda: self.touching(aa0, t0, i0()))
        must_touch = touching0 if keep_contact is None else (lambda: bool(keep_contact))

        def done(stage, aa, t, inter, moved=0.0):
            return (
                aa,
                t,
                {
                    "refine_stage": stage,
                    "refine_steps": steps,
                    "refine_backstop_m": float(moved),
                    "refine_inter_cm3": float(inter),
                },
            )

        e0 = once(lambda: self._energy(aa0))

        def plausible(aa):
            """The resolver did not contort R: its energy rose at most REFINE_ENERGY_RISE."""
            if self.energy is None or aa is aa0:
                return True
            base = e0()
            return not np.isfinite(base) or self._energy(aa) <= base * (1.0 + REFINE_ENERGY_RISE)

        def keeps(aa, t, inter):
            return (
                inter <= limit
                and (self.touching(aa, t, inter) or not must_touch())
                and plausible(aa)
            )

        aa, t, n = self.resolve(aa0, t0)
        steps += n
        best = (self.inter(aa, t), aa, t)
        if keeps(aa, t, best[0]):
            return done("resolver", aa, t, best[0])
        if best[0] > limit:  # stopped at the step limit: go on from there
            aa, t, n = self.resolve(aa, t)
            steps += n
            second = (self.inter(aa, t), aa, t)
            if keeps(aa, t, second[0]):
                return done("resolver x2", aa, t, second[0])
            best = min(best, second, key=lambda c: c[0])
        if i0() <= limit and touching0():
            return done("input", aa0, t0, i0())
        inter, aa, t = best
        if not plausible(aa):  # contorted: the rigid stages start from R as given
            inter, aa, t = i0(), aa0, t0
        d0 = self.direction(aa, t)
        if inter > limit:
            s, d = self.push_out(aa, t, d0)
            t_b = t + s * d
            i_b = self.inter(aa, t_b)
            aa_r, t_r, n = self.resolve(aa, t_b)
            steps += n
            i_r = self.inter(aa_r, t_r)
            if i_r <= limit and self.touching(aa_r, t_r, i_r) and plausible(aa_r):
                return done("backstop+resolver", aa_r, t_r, i_r, s)
            return done("backstop", aa, t_b, i_b, s)
        s = self.pull_in(aa, t, d0)
        if s is None:  # nothing of C lies along that line: valid, but out of contact
            return done("resolver", aa, t, inter)
        t_p = t - s * d0
        return done("pull-in", aa, t_p, self.inter(aa, t_p), s)

    def _energy(self, aa) -> float:
        return float(self.energy(np.asarray(aa, dtype=np.float64)[None])[0])

    # -------------------------------------------------------------- rigid moves
    def direction(self, aa, t) -> np.ndarray:
        """(3,) unit horizontal direction from C's pelvis to R's (C's facing if they share a
        vertical line, world +Z if C lies with its face straight up or down)."""
        joints_r = self.body.forward(aa, t).joints
        for v in (joints_r[0] - self.out_c.joints[0], self.out_c.transforms[0, :3, 2]):
            d = np.array([v[0], 0.0, v[2]], dtype=np.float64)
            if np.linalg.norm(d) > 1e-2:
                return d / np.linalg.norm(d)
        return np.array([0.0, 0.0, 1.0])

    def _extent(self, aa, t, d) -> float:
        """Distance along d past which R (moved by it) and C are parted by a plane, plus a
        voxel: no lattice centre can then be inside both, so Inter is exactly 0."""
        v_r = self.body.forward(aa, t).vertices
        return float((self.out_c.vertices @ d).max() - (v_r @ d).min()) + self.voxel + 1e-3

    def push_out(self, aa, t, d0):
        """(s, d): the least distance s found, over BACKSTOP_DIRECTIONS directions d fanned
        around d0, that takes R (aa, t + s d) to Inter <= 1 cm³; within BACKSTOP_TOL_M of an
        overlapping placement. Doubling from BACKSTOP_START_M, then bisection."""
        ang = (
            np.arctan2(d0[0], d0[2])
            + 2 * np.pi * np.arange(BACKSTOP_DIRECTIONS) / BACKSTOP_DIRECTIONS
        )
        dirs = np.stack([np.sin(ang), np.zeros_like(ang), np.cos(ang)], axis=1)
        far = np.array([self._extent(aa, t, d) for d in dirs])
        over, s = np.zeros(len(dirs)), BACKSTOP_START_M
        while True:  # ends: s doubles past every extent, where all are clear
            trial = np.minimum(s, far)
            clear = [
                k
                for k, d in enumerate(dirs)
                if trial[k] >= far[k] or self.inter(aa, t + trial[k] * d) <= REFINE_INTER_CM3
            ]
            if clear:
                break
            over, s = trial, 2 * s
        found = [(self._bisect(aa, t, dirs[k], clear=trial[k], over=over[k]), k) for k in clear]
        s_best, k = min(found)
        return s_best, dirs[k]

    def pull_in(self, aa, t, d0):
        """The distance s that slides a valid R (aa, t) towards C (t - s d0) until it touches
        (BACKSTOP_TOL_M from overlapping), or None when no overlap lies along that line."""
        v_r = self.body.forward(aa, t).vertices
        past = float((v_r @ d0).max() - (self.out_c.vertices @ d0).min()) + self.voxel
        clear, s = 0.0, BACKSTOP_START_M
        while s < past:
            if self.inter(aa, t - s * d0) > REFINE_INTER_CM3:
                return self._bisect(aa, t, -d0, clear=clear, over=s)
            clear, s = s, 2 * s
        return None

    def _bisect(self, aa, t, d, clear: float, over: float) -> float:
        """Bisect distances along d between `clear` (Inter <= 1 cm³) and `over` (> 1 cm³) to
        within BACKSTOP_TOL_M; returns the clear end."""
        while abs(clear - over) > BACKSTOP_TOL_M:
            mid = 0.5 * (clear + over)
            if self.inter(aa, t + mid * d) <= REFINE_INTER_CM3:
                clear = mid
            else:
                over = mid
        return clear


def main_skin_faces(faces) -> np.ndarray:
    """Indices of the faces of the largest edge-connected component of a mesh (numpy only).

    The exact check measures the main skin alone (`metrics.PairChecker`, by igl's facet
    components): the open body's eyes and teeth are separate shells inside the head. The
    refine runs inside Blender without igl, so it labels components itself: faces sharing an
    edge are joined by min-label hooking and pointer jumping, a few vectorised rounds."""
    f = np.asarray(faces, dtype=np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise ValueError(f"faces must be a non-empty (F, 3) array, got {f.shape}")
    edges = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    key = edges[:, 0] * (int(f.max()) + 1) + edges[:, 1]
    order = np.argsort(key, kind="stable")
    key, owner = key[order], np.repeat(np.arange(len(f)), 3)[order]
    shared = key[1:] == key[:-1]
    a, b = owner[:-1][shared], owner[1:][shared]
    label = np.arange(len(f))  # label[i] <= i and in i's component, throughout
    while True:
        m = np.minimum(label[a], label[b])
        new = label.copy()
        for idx in (label[a], label[b], a, b):  # hook both ends and their representatives
            np.minimum.at(new, idx, m)
        while True:  # pointer jumping: every face to its representative's representative
            nxt = new[new]
            if np.array_equal(nxt, new):
                break
            new = nxt
        if np.array_equal(new, label):
            break
        label = new
    return np.flatnonzero(label == np.bincount(label).argmax())
