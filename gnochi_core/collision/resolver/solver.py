"""The SDF penalty resolver (paper 3.2): push two interpenetrating bodies apart, keep contact.

For every vertex of one body that lies inside the other body (or inside a non-adjacent part of
its own body), a penalty ``E = ½ k δ²`` acts along the outward normal at the closest surface
point, on the bones that influence the vertex through the LBS Jacobian
(`resolver.kinematics`); the penetrated body feels the opposite push at the closest point.
``δ = d − c`` is the signed distance d minus a small target clearance c, so resolved vertices
settle on the surface: the bodies end touching, not pushed apart.

Time integration is the optimization form of backward Euler, solved with Gauss-Newton (one
iteration per step by default, the paper's "one Newton iteration works well"):

    Δq = argmin ½ Δqᵀ (M / h²) Δq + ½ k Σ_v (δ_v + g_v Δq)²
    (M / h² + k Gᵀ G) Δq = −k Gᵀ δ        (conjugate gradient, `resolver.cg`)

over the 75 degrees of freedom of each free body (a world rotation increment per joint plus the
root translation; rotations only, so bone lengths never change). Each step starts at rest
(zero velocity): the inertia term anchors a step at the current pose and the motion stops as
soon as nothing penetrates, so the result stays as near the input as the contacts allow.
(Anchoring the inertia at the *input* pose instead pulls resolved vertices back in once they
leave the active set, and contacts chatter.) M is the body's kinetic metric,
``m mean_v J_vᵀ J_v`` (moving the whole body costs its whole mass, moving a hand only the
hand's), plus a per-joint rotational inertia that makes the spine and legs stiffer than the
arms, so arms give way before bodies are shoved apart.

Steps repeat until no vertex penetrates (by the back end) or `max_steps`. Details that keep a
step cheap and robust:

- push direction: the closest-point normal blended with the penetrating vertex's own inward
  normal (``normal_blend``); deep in a thin or curved part the closest-point normals fan out
  and cancel, the vertex's own normal still says which way is back;
- active set: vertices just outside the clearance that a step would push in are held on the
  surface (``watch_band``, ``active_set_iters``);
- queries: only vertices near the other body are queried (its bounding box, then the capsules,
  then distance bounds carried from step to step, `DistanceBounds`), at most
  ``max_queries`` per body and kind in one step;
- self-intersection: a body's vertices against its own non-adjacent parts (the regions of the
  exact check, `metrics.SELF_GROUPS`), through the part masks of the fast grids; a
  self-intersection the steps cannot reduce (interlocked thin parts, often already in the
  input) stops holding the resolve after ``self_patience`` steps once the bodies are apart.

The core is numpy only. ``sdf="fast"`` uses the articulated per-part grids of `collision.sdf.fast`
(numpy only, with self-intersection); ``sdf="exact"`` uses libigl on the posed mesh (imported
lazily; body-body contacts only); ``sdf="auto"`` (the default) takes fast when its grids exist
for the body.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from gnochi_core.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from gnochi_core.body.skeleton import NUM_JOINTS
from gnochi_core.collision.resolver.body import BodyModel
from gnochi_core.collision.resolver.bounds import DistanceBounds
from gnochi_core.collision.resolver.cg import conjugate_gradient
from gnochi_core.collision.resolver.config import (
    ResolverConfig,
    ResolveResult,
    default_joint_inertia,
)
from gnochi_core.collision.resolver.kinematics import (
    DOF,
    apply_increment,
    joint_points,
    kinetic_metric,
    normal_rows,
    point_arms,
    vertex_arms,
)
from gnochi_core.collision.resolver.sdf import PosedBody, make_backend

__all__ = [
    "ResolverConfig",
    "ResolveResult",
    "Resolver",
    "resolve_pair",
    "resolve_poses",
    "joint_rotation_change",
    "default_joint_inertia",
    "BODY_NAMES",
]

BODY_NAMES = ("a", "b")


def joint_rotation_change(aa_in, aa_out, joints=None) -> float:
    """Mean geodesic angle (rad) between two sets of parent-local rotations (24, 3).

    joints: indices to average over (default: all 24, root included)."""
    R0 = axis_angle_to_matrix(np.asarray(aa_in, dtype=np.float64))
    R1 = axis_angle_to_matrix(np.asarray(aa_out, dtype=np.float64))
    rel = np.swapaxes(R0, -1, -2) @ R1
    cos = np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    ang = np.arccos(cos)
    if joints is not None:
        ang = ang[..., list(joints)]
    return float(np.mean(ang))


# ---------------------------------------------------------------------------- solver
class Resolver:
    """Resolver(body, config=None): precomputes per-body data once; call `resolve` per pair.

    body: a `gnochi_core.body.model.Body` (both people share it). The back end named by
    ``config.sdf`` is built on first use.
    """

    def __init__(self, body, config: ResolverConfig | None = None, *, betas=None, backend=None):
        self.config = config or ResolverConfig()
        self.model = BodyModel(body, betas)
        self._backend = backend
        self._part_sdf = None
        self._partial = False
        # a fixed body's posing and SDF set-up, kept across resolves of the same pose (the
        # copilot's refine holds one C against many R): {body: (key, PosedBody)}
        self._fixed_posed: dict = {}

    @property
    def backend(self):
        if self._backend is None:
            self._backend = make_backend(self.config.sdf, self.model.body)
        return self._backend

    # -------------------------------------------------------------- one step's contacts
    def _contacts(self, posed, frees, bounds, step=0):
        """Penetration rows for the current poses. bounds: the `DistanceBounds` of this
        resolve (which vertices are provably too far to need a query).

        Every query against one posed body goes in one back-end call: the other body's
        vertices (all parts) and, with ``self_collision``, the body's own vertices (their
        non-adjacent parts only, through the parts mask).

        Returns (rows (n, 75 * nfree), residuals (n,), penetrating count, deepest depth,
        self-penetrating count)."""
        cfg, m = self.config, self.model
        col = {b: i for i, b in enumerate(frees)}
        rows, res = [], []
        n_pen, depth, n_self = 0, 0.0, 0
        near = cfg.band + cfg.clearance
        watch = cfg.clearance + cfg.watch_band
        use_self = cfg.self_collision and self.backend.supports_parts
        for o in (0, 1):
            jobs = []  # (s, vertex indices, weights): vertices of s to test against body o
            s = 1 - o
            if s in col or o in col:
                xs = posed[s].vertices
                if cfg.cull:
                    keep, culled = bounds.hooks(s, o, posed, watch)
                    idx = m.near(xs, posed[s].G, posed[o].vertices, posed[o].G, near, keep, culled)
                else:
                    idx = np.arange(len(xs))
                jobs.append((s,) + self._subsample(idx, bounds.bound((s, o), idx), step))
            if use_self and o in col:
                keep, culled = bounds.hooks(o, o, posed, watch)
                idx, _ = m.self_candidates(posed[o].vertices, posed[o].G, near, keep, culled)
                jobs.append((o,) + self._subsample(idx, bounds.bound((o, o), idx), step))
            jobs = [j for j in jobs if len(j[1])]
            if not jobs:
                continue
            points = np.concatenate([posed[s].vertices.take(idx, axis=0) for s, idx, _ in jobs])
            parts = None
            if any(s == o for s, _, _ in jobs):
                parts = np.concatenate(
                    [
                        m.self_pairs.take(m.home.take(idx), axis=0)
                        if s == o
                        else np.ones((len(idx), NUM_JOINTS), dtype=bool)
                        for s, idx, _ in jobs
                    ]
                )
            d_all, n_all, w_all = self.backend.query(posed[o], points, parts=parts)
            start = 0
            for s, idx, scale in jobs:
                sl = slice(start, start + len(idx))
                start += len(idx)
                d, nrm = d_all[sl], n_all[sl]
                wy = None if w_all is None else w_all[sl]
                allowed = None if s != o else parts[sl]
                if cfg.cull or s == o:
                    bounds.store((s, o), idx, d, posed)
                if s == o:
                    n_self += int((d < -cfg.self_tolerance).sum())
                else:
                    pen = d < -cfg.tolerance
                    n_pen += int(pen.sum())
                    if pen.any():
                        depth = max(depth, float(-d[pen].min()))
                act = d < watch
                if not act.any():
                    continue
                act = np.flatnonzero(act)  # row gathers by take: 3-7x faster than [mask]
                ia, d, nrm, scale = (
                    idx.take(act),
                    d.take(act),
                    nrm.take(act, axis=0),
                    scale.take(act),
                )
                xs = posed[s].vertices
                wy = self._closest_weights(
                    posed[o],
                    xs.take(ia, axis=0) - d[:, None] * nrm,
                    None if wy is None else wy.take(act, axis=0),
                    None if allowed is None else allowed.take(act, axis=0),
                )
                push = self._push_normals(xs, ia, nrm)
                self._add_rows(rows, res, posed, col, s, o, ia, d, nrm, push, wy, scale)
        if not rows:
            return None, None, n_pen, depth, n_self
        return np.concatenate(rows), np.concatenate(res), n_pen, depth, n_self

    def _closest_weights(self, posed, y, wy, allowed=None):
        """LBS weights (n, 24) of closest points y on a body: the back end's, or one-hot on
        the part of the nearest capsule (the fast grids do not say which part answered)."""
        if wy is not None:
            return wy
        part = self.model.nearest_part(y, posed.G, allowed)
        out = np.zeros((len(y), NUM_JOINTS))
        ok = part >= 0
        out[np.flatnonzero(ok), part[ok]] = 1.0
        if not ok.all():  # no capsules: the root carries it
            out[~ok, 0] = 1.0
        return out

    def _push_normals(self, verts, idx, n_other):
        """The push direction: the penetrated surface's outward normal, blended with the
        penetrating vertex's own inward normal (``normal_blend``). Deep inside a thin or
        curved part the closest-point normals fan out and cancel (a nose in a face); the
        vertex's own normal still says which way is back."""
        beta = self.config.normal_blend
        if beta == 0:
            return n_other
        n = n_other - beta * self.model.vertex_normals(verts, idx)
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        ok = norm[:, 0] > 0.2
        return np.where(ok[:, None], n / np.where(ok[:, None], norm, 1.0), n_other)

    def _subsample(self, idx: np.ndarray, lb, step: int):
        """At most ``max_queries`` of the vertices idx, and the weight (n,) each stands for.

        lb: (n,) their distance bounds, or None (all may penetrate). Vertices that may
        penetrate (bound < 0) come first; if even they exceed the cap, a stride of them
        (shifted every step, so all are visited) is taken and ``self._partial`` is set: such a
        step cannot declare the pair resolved. Vertices known to be outside (only watched
        for the active set) fill what is left of the cap the same way."""
        cap = self.config.max_queries
        ones = np.ones(len(idx))
        if cap <= 0 or len(idx) <= cap or (step == 0 and self.config.full_first):
            return idx, ones
        must = np.ones(len(idx), dtype=bool) if lb is None else lb < 0
        out, wts = [], []
        budget = cap
        for group in (np.flatnonzero(must), np.flatnonzero(~must)):
            if len(group) == 0:
                continue
            if budget <= 0:
                break
            take = group
            if len(group) > budget:
                stride = -(-len(group) // budget)
                take = group[step % stride :: stride]
                if must[group[0]]:
                    self._partial = True
            out.append(take)
            wts.append(np.full(len(take), len(group) / len(take)))
            budget -= len(take)
        sel = np.concatenate(out)
        return idx[sel], np.concatenate(wts)

    def _add_rows(self, rows, res, posed, col, s, o, idx, d, nrm, push, wy, scale):
        """Rows ``push · (J_s(v) − J_o(y))`` for vertices idx of s against body o; nrm is the
        closest-point normal (it locates y), push the direction the penalty acts along."""
        m, cfg = self.model, self.config
        ncol = len(col) * DOF
        out = np.zeros((len(idx), ncol))
        if s in col:
            ps = posed[s]
            xj = joint_points(ps.cache["A"], m.rest_vertices.take(idx, axis=0))
            arms = vertex_arms(xj, m.weights.take(idx, axis=0), ps.G[:, :3, 3], m.sub)
            c = col[s] * DOF
            out[:, c : c + DOF] += normal_rows(arms, push)
        if o in col:
            po = posed[o]
            y = posed[s].vertices.take(idx, axis=0) - d[:, None] * nrm  # the closest point on o
            arms = point_arms(y, wy, po.G[:, :3, 3], m.sub)
            c = col[o] * DOF
            out[:, c : c + DOF] -= normal_rows(arms, push)
        w = np.sqrt(scale)  # a subsampled vertex stands for `scale` vertices
        rows.append(out * w[:, None])
        res.append((d - cfg.clearance) * w)

    # ------------------------------------------------------------------------ solve
    def resolve(self, axis_angle_a, transl_a, axis_angle_b, transl_b, *, fixed=()) -> ResolveResult:
        """Resolve one pair. axis_angle_*: (24, 3) radians, parent-local; transl_*: (3,) m,
        world frame. fixed: names of bodies held still, a subset of ("a", "b") (the copilot's
        refine passes ``fixed=("a",)`` to move only the reaction)."""
        t0 = time.perf_counter()
        cfg, m = self.config, self.model
        fixed = _check_fixed(fixed)
        frees = [i for i, n in enumerate(BODY_NAMES) if n not in fixed]
        if not frees:
            raise ValueError("fixed names both bodies: nothing is left to move")
        aa_in = [_check_aa(axis_angle_a, "axis_angle_a"), _check_aa(axis_angle_b, "axis_angle_b")]
        t_in = [_check_t(transl_a, "transl_a"), _check_t(transl_b, "transl_b")]
        rot = [axis_angle_to_matrix(a) for a in aa_in]
        tr = [t.copy() for t in t_in]
        mass = {}
        history = []
        steps, before, after = 0, None, None
        best_self, since_best = None, 0
        bounds = DistanceBounds()
        acc, inner, iters = None, 0, 0  # Newton iterations within the current step
        posed = [None, None]
        while True:
            for b in (0, 1):  # a fixed body is posed once: its SDF set-up is reused
                if posed[b] is None and b not in frees:
                    posed[b] = self._posed_fixed(b, rot[b], tr[b])
                elif posed[b] is None or b in frees:
                    v, G, A = m.pose(rot[b], tr[b])
                    posed[b] = PosedBody(v, G, {"A": A})
            for b in (0, 1):
                bounds.motion(b, posed[b])
            self._partial = False
            rows, res, n_pen, depth, n_self = self._contacts(posed, frees, bounds, iters)
            history.append({"penetrating": n_pen, "self_penetrating": n_self, "max_depth": depth})
            if before is None:
                before = (n_pen, depth, n_self)
            after = (n_pen, depth, n_self)
            # self-intersections the steps do not reduce (interlocked thin parts, often
            # already in the input) do not hold the resolve once the bodies are apart
            if not self._partial:  # judge progress on full evaluations only
                if best_self is None or n_self < best_self:
                    best_self, since_best = n_self, 0
                else:
                    since_best += 1
            done = (
                n_pen == 0
                and not self._partial
                and (n_self == 0 or since_best >= cfg.self_patience)
            )
            if done or steps >= cfg.max_steps or not frees or rows is None:
                break
            if not mass:
                for b in frees:
                    mass[b] = self._mass(posed[b])
            dq = self._newton_step(rows, res, [mass[b] for b in frees], acc)
            for i, b in enumerate(frees):
                rot[b], tr[b] = apply_increment(
                    rot[b], posed[b].G[:, :3, :3], tr[b], dq[i * DOF : (i + 1) * DOF], m.parents
                )
            acc = dq if acc is None else acc + dq
            inner += 1
            iters += 1
            if inner >= cfg.newton_iters:  # the step is over: the next one starts at rest
                steps, inner, acc = steps + 1, 0, None
        out_aa = [aa_in[b] if b not in frees else _to_axis_angle(rot[b], aa_in[b]) for b in (0, 1)]
        out_t = [t_in[b] if b not in frees else tr[b] for b in (0, 1)]
        return ResolveResult(
            out_aa[0],
            out_t[0],
            out_aa[1],
            out_t[1],
            steps=steps,
            converged=after[0] == 0 and after[2] == 0 and not self._partial,
            penetrating_before=before[0],
            penetrating_after=after[0],
            max_depth_before=before[1],
            max_depth_after=after[1],
            self_penetrating_before=before[2],
            self_penetrating_after=after[2],
            seconds=time.perf_counter() - t0,
            history=history,
        )

    def _posed_fixed(self, b: int, rot: np.ndarray, transl: np.ndarray) -> PosedBody:
        """The posed fixed body b, reused while later resolves hold it at the same pose (bit
        for bit): its vertices, transforms and the back end's posed SDF are built once."""
        key = (rot.tobytes(), transl.tobytes())
        hit = self._fixed_posed.get(b)
        if hit is None or hit[0] != key:
            v, G, A = self.model.pose(rot, transl)
            hit = (key, PosedBody(v, G, {"A": A}))
            self._fixed_posed[b] = hit
        return hit[1]

    def _mass(self, posed: PosedBody) -> np.ndarray:
        """(75, 75) inertia M of one body at its current pose (kg, kg m, kg m²)."""
        m, cfg = self.model, self.config
        idx = m.mass_sample
        xj = joint_points(posed.cache["A"], m.rest_vertices[idx])
        arms = vertex_arms(xj, m.weights[idx], posed.G[:, :3, 3], m.sub)
        M = cfg.mass * kinetic_metric(arms)
        ji = np.repeat(np.asarray(cfg.joint_inertia, dtype=np.float64), 3)
        M[np.arange(ji.size), np.arange(ji.size)] += ji
        return M

    def _newton_step(self, rows, res, masses, acc=None) -> np.ndarray:
        """One Gauss-Newton iteration: (M/h² + k G_Aᵀ G_A) Δq = −(M/h² a + k G_Aᵀ δ_A), then
        the per-iteration caps. a is what earlier iterations of this step moved (None at a
        step's first iteration: the step starts at rest, at the current pose).

        A, the active set, starts as the vertices closer than the clearance (δ < 0). Vertices
        just outside it (within ``watch_band``) that the solved step would push below the
        clearance join A with their own δ ≥ 0 and the step is solved again (at most
        ``active_set_iters`` times): a resolved vertex is held on the surface instead of
        being pushed back in, and contacts do not chatter from step to step. The linear
        solve is conjugate gradient, preconditioned by each body's diagonal block."""
        cfg = self.config
        nb = len(masses)
        n = nb * DOF
        Hm = np.zeros((n, n))
        for i, M in enumerate(masses):
            Hm[i * DOF : (i + 1) * DOF, i * DOF : (i + 1) * DOF] = M / cfg.time_step**2
        inertia = np.zeros(n) if acc is None else Hm @ acc
        active = res < 0
        Ga = rows.compress(active, axis=0)
        H = Hm + cfg.stiffness * (Ga.T @ Ga)
        g = inertia + cfg.stiffness * (Ga.T @ res.compress(active))
        dq = np.zeros(n)
        for it in range(1 + cfg.active_set_iters):
            dq, _ = conjugate_gradient(H, -g, tol=cfg.cg_tol, x0=dq, block=DOF)
            grow = ~active & (res + rows @ dq < 0)
            if not grow.any() or it == cfg.active_set_iters:
                break
            Gg = rows.compress(
                grow, axis=0
            )  # hold these on the surface too: add their rows, solve again
            H += cfg.stiffness * (Gg.T @ Gg)
            g += cfg.stiffness * (Gg.T @ res.compress(grow))
            active |= grow
        return _cap_step(dq, nb, cfg.max_rotation, cfg.max_translation)


def _cap_step(dq: np.ndarray, nb: int, max_rot: float, max_tr: float) -> np.ndarray:
    scale = 1.0
    for i in range(nb):
        block = dq[i * DOF : (i + 1) * DOF]
        w = np.linalg.norm(block[:72].reshape(NUM_JOINTS, 3), axis=1).max()
        t = np.linalg.norm(block[72:])
        if w > max_rot:
            scale = min(scale, max_rot / w)
        if t > max_tr:
            scale = min(scale, max_tr / t)
    return dq * scale


def _to_axis_angle(rot: np.ndarray, aa_in: np.ndarray) -> np.ndarray:
    """Local rotations (24, 3, 3) -> axis-angle; joints that did not turn keep their input."""
    out = matrix_to_axis_angle(rot)
    same = np.abs(rot - axis_angle_to_matrix(aa_in)).max(axis=(1, 2)) < 1e-12
    out[same] = aa_in[same]
    return out


def _check_fixed(fixed) -> tuple[str, ...]:
    if isinstance(fixed, str):
        fixed = (fixed,)
    fixed = tuple(fixed or ())
    bad = [f for f in fixed if f not in BODY_NAMES]
    if bad:
        raise ValueError(f"fixed must name bodies among {BODY_NAMES}, got {bad}")
    return fixed


def _check_aa(x, name) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (NUM_JOINTS, 3):
        raise ValueError(f"{name}: expected shape (24, 3) radians, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or inf")
    return a.copy()


def _check_t(x, name) -> np.ndarray:
    t = np.asarray(x, dtype=np.float64)
    if t.shape != (3,):
        raise ValueError(f"{name}: expected shape (3,) metres, got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"{name}: contains NaN or inf")
    return t.copy()


# ------------------------------------------------------------------------ conveniences
_CACHE: dict = {}


def _resolver_for(body, config: ResolverConfig, part_sdf=None) -> Resolver:
    key = (id(body), config, id(part_sdf))
    r = _CACHE.get(key)
    if (
        r is None
        or r.model.body is not body
        or (part_sdf is not None and r._part_sdf is not part_sdf)
    ):
        if len(_CACHE) > 8:
            _CACHE.clear()
        backend = None
        if part_sdf is not None:
            from gnochi_core.collision.resolver.sdf import FastSdf

            backend = FastSdf(part_sdf, body.weights)
        r = Resolver(body, config, backend=backend)
        r._part_sdf = part_sdf
        _CACHE[key] = r
    return r


def resolve_poses(
    body,
    axis_angle_a,
    transl_a,
    axis_angle_b,
    transl_b,
    *,
    fixed=(),
    config: ResolverConfig | None = None,
    **overrides,
) -> ResolveResult:
    """Resolve two poses on `body` (arrays in, arrays out; see `Resolver.resolve`).

    overrides: ResolverConfig fields, e.g. ``sdf="exact"``, ``max_steps=10``. ``sdf`` may also
    be a loaded `collision.sdf.fast` PartSDF object, which is then used as the (numpy) back end."""
    part_sdf = None
    if "sdf" in overrides and not isinstance(overrides["sdf"], str):
        part_sdf = overrides.pop("sdf")
        overrides["sdf"] = "fast"
    cfg = config or ResolverConfig()
    if overrides:
        cfg = replace(cfg, **overrides)
    return _resolver_for(body, cfg, part_sdf).resolve(
        axis_angle_a, transl_a, axis_angle_b, transl_b, fixed=fixed
    )


def resolve_pair(body, pair, *, fixed=(), config: ResolverConfig | None = None, **overrides):
    """Resolve a `gnochi_core.pose.Pair` (world coordinates).

    Returns ``(resolved Pair, ResolveResult)``; the resolved pair keeps the body and meta."""
    from gnochi_core.pose import Pair, Pose

    r = resolve_poses(
        body,
        pair.a.axis_angle,
        pair.a.transl,
        pair.b.axis_angle,
        pair.b.transl,
        fixed=fixed,
        config=config,
        **overrides,
    )
    out = Pair(
        Pose(r.axis_angle_a, r.transl_a, pair.a.body),
        Pose(r.axis_angle_b, r.transl_b, pair.b.body),
        pair.body,
        dict(pair.meta),
    )
    return out, r
