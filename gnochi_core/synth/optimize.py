"""Batched pose optimization for the interaction synthesizer (torch autograd, CPU).

`optimize_batch(problem, config, limits) -> (axis_angle (2, B, 24, 3), transl (2, B, 3), info)`
refines B samples at once (any mix of archetypes). Person 0 is A and person 1 is B. Only
about a thousand vertices per body are skinned: an even sample of the surface, the declared
contact regions, both hands, the soles and the buttocks. Terms, each a function on tensors:

1. contacts: closest distance between two regions' samples -> 0, the surfaces facing
   each other
2. penetration: each sample's signed distance to the other body (from its nearest sample
   there, refreshed every few steps) >= a small gap; capsules for deep overlaps
3. self-penetration: capsule pairs of one body may not overlap more than in the hint
4. floor: support regions' lowest point on y = 0, nothing below it, feet level
5. balance: centre of mass over the feet (standing people)
6. hints: local rotations near the hint pose, relaxed arms and the head near their world
   orientation, root position near the sampled placement

Joint limits are hard: after every step the rotations are projected into the limit boxes
(`joint_limits.project_to_limits_torch`). The exact mesh check comes after, in `synth`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from gnochi_core.body import kinematics_torch as KT
from gnochi_core.body.joint_limits import JointLimits, project_to_limits_torch
from gnochi_core.body.rotations_torch import axis_angle_to_matrix
from gnochi_core.body.skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS
from gnochi_core.collision.capsules_torch import capsule_distance_matrix, pose_capsules

__all__ = ["OptConfig", "Problem", "optimize_batch", "soft_min"]

_HANDS = [JOINT_INDEX[n] for n in ("left_wrist", "right_wrist", "left_hand", "right_hand")]
_ANKLES = [JOINT_INDEX["left_ankle"], JOINT_INDEX["right_ankle"]]
_TOES = [JOINT_INDEX["left_foot"], JOINT_INDEX["right_foot"]]
_ARMS = [
    j
    for j, n in enumerate(JOINT_NAMES)
    if n.split("_")[-1] in ("shoulder", "elbow", "wrist", "hand")
]


@dataclass(frozen=True)
class OptConfig:
    """Weights and schedule of the synthesizer's optimization (dimensionless unless noted)."""

    steps: int = 120
    lr_rot: float = 0.03  # Adam step on axis-angle (rad)
    lr_transl: float = 0.01  # Adam step on root translation (m)
    lr_final: float = 0.05  # the learning rates decay (cosine) to this fraction
    nn_every: int = 8  # steps between nearest-neighbour refreshes
    contact: float = 1.0  # per (soft-min distance / 1 cm)^2
    contact_tau: float = 0.004  # softmax temperature (m) of the facing term's weights
    align: float = 0.3
    penetration: float = 1.0  # per sample, (gap deficit / 1 cm)^2
    gap: float = 0.003  # wanted clearance along the other body's normal (m)
    near: float = 0.08  # only samples this close to their neighbour on the other body count (m)
    capsule: float = 1.0  # deep overlaps, per capsule pair (/ 1 cm)^2
    capsule_tol: float = 0.03  # capsules stick out of the mesh; overlaps below this are free
    self_capsule: float = 1.0
    floor: float = 10.0
    feet_level: float = 2.0
    balance: float = 1.0
    balance_margin: float = 0.04  # (m) across the feet, around the segment joining them
    hint: float = 1.0
    placement: float = 0.2  # per (root xz offset / 5 cm)^2
    ramp: float = 0.3  # penetration terms ramp up over this fraction of the steps
    # pull toward the hint per joint, (||R - R_hint||_F^2); an arm whose hand makes a declared
    # contact is "active" and uses active_arm instead
    stiffness: dict = field(
        default_factory=lambda: {
            "pelvis": 2.0,
            "spine": 2.0,
            "neck": 1.0,
            "head": 1.0,
            "collar": 3.0,
            "shoulder": 2.5,
            "elbow": 1.0,
            "wrist": 0.5,
            "hand": 1.0,
            "hip": 1.0,
            "knee": 1.0,
            "ankle": 0.5,
            "foot": 2.0,
        }
    )
    active_arm: dict = field(
        default_factory=lambda: {
            "collar": 0.5,
            "shoulder": 0.15,
            "elbow": 0.15,
            "wrist": 0.3,
            "hand": 1.0,
        }
    )

    # pull toward the hint's *world* orientation (||G - G_hint||_F^2): relaxed arms keep
    # hanging the way the hint has them when the torso leans, and heads stay level
    world_stiffness: dict = field(
        default_factory=lambda: {
            "shoulder": 1.5,
            "elbow": 1.0,
            "head": 0.5,
        }
    )

    def joint_stiffness(self, active_sides=()) -> np.ndarray:
        """(2, 24): local and world stiffness per joint; active_sides: "left" / "right" arms
        that reach for a contact (no world pull on those)."""
        out = np.zeros((2, NUM_JOINTS))
        for j, n in enumerate(JOINT_NAMES):
            side, _, key = n.partition("_") if n.startswith(("left_", "right_")) else ("", "", n)
            key = "spine" if key.startswith("spine") else key
            active = side in active_sides and key in self.active_arm
            out[0, j] = (self.active_arm if active else self.stiffness)[key]
            out[1, j] = 0.0 if active else self.world_stiffness.get(key, 0.0)
        return out


@dataclass
class Problem:
    """One batch of B samples (any mix of archetypes), as numpy arrays.

    aa0 (2, B, 24, 3) hint poses (root = facing yaw and lean); t0 (2, B, 3) root translations
    (y is re-fitted to the floor here); rest_joints (24, 3); sample_rest (S, 3), sample_weights
    (S, 24), sample_normals (S, 3): the skinned vertex subset at rest; surface (Ns,) indices of
    the even surface sample into the subset; contacts_a, contacts_b (B, C, K) indices into the
    subset of each sample's C contact regions on A and on B (padded); contact_weight,
    contact_align (B, C) (0 on padding); soles (2, Kf) left and right; buttocks (Kb,);
    seated (2, B) bool; balance (2, B) weights (0 = no balance term); stiffness (2, B, 2, 24)
    per-joint pull toward the hint's local and world rotations; capsules (24, 7).
    Optional: free (2, B, 24) bool, the joints the optimizer may move (None: all); a person
    whose root (joint 0) is not free also keeps its root translation, unfitted to the floor;
    a joint that is not free keeps its aa0 value exactly, unprojected. anchor (2, B, 24, 3):
    the poses the hint terms pull toward (None: aa0).
    """

    aa0: np.ndarray
    t0: np.ndarray
    rest_joints: np.ndarray
    sample_rest: np.ndarray
    sample_weights: np.ndarray
    sample_normals: np.ndarray
    surface: np.ndarray
    contacts_a: np.ndarray
    contacts_b: np.ndarray
    contact_weight: np.ndarray
    contact_align: np.ndarray
    soles: np.ndarray
    buttocks: np.ndarray
    seated: np.ndarray
    balance: np.ndarray
    stiffness: np.ndarray
    capsules: np.ndarray
    free: np.ndarray | None = None
    anchor: np.ndarray | None = None


# ------------------------------------------------------------------------ pure functions
def soft_min(x: torch.Tensor, tau: float, dim) -> torch.Tensor:
    """-tau * logsumexp(-x / tau): a smooth lower bound of min(x) over `dim`."""
    return -tau * torch.logsumexp(-x / tau, dim=dim)


def _tree_distance() -> np.ndarray:
    n = NUM_JOINTS
    D = np.full((n, n), 99)
    for i in range(n):
        D[i, i] = 0
        j, d = i, 0
        anc = {}
        while j >= 0:
            anc[j] = d
            j, d = int(PARENTS[j]), d + 1
        for k in range(n):
            kk, dk = k, 0
            while kk >= 0 and kk not in anc:
                kk, dk = int(PARENTS[kk]), dk + 1
            D[i, k] = anc[kk] + dk
    return D


_SELF_PAIRS = torch.as_tensor(np.triu(_tree_distance() >= 3, 1))
_CROSS_MASK = np.ones((NUM_JOINTS, NUM_JOINTS), dtype=bool)
_CROSS_MASK[_HANDS, :] = False
_CROSS_MASK[:, _HANDS] = False
_CROSS_MASK = torch.as_tensor(_CROSS_MASK)


class _SampleLBS(torch.autograd.Function):
    """Points and (unnormalized) normals of the samples from their blended transforms:
    T (S, 3, 4, P), vh (S, 4) homogeneous rest points, n (S, 3) rest normals ->
    x (S, 3, P) = T vh, n (S, 3, P) = T[:, :, :3] n.

    The same numbers as ``(T * vh).sum(-1)`` in both directions (the four products add in
    order, and each gradient entry is the same one or two products), without autograd's
    full-size zero-padded slice gradient."""

    @staticmethod
    def forward(ctx, T, vh, n):
        ctx.save_for_backward(vh, n)
        return (T * vh[:, None, :, None]).sum(2), (T[:, :, :3] * n[:, None, :, None]).sum(2)

    @staticmethod
    def backward(ctx, gx, gn):
        vh, n = ctx.saved_tensors
        if gx is None:
            gx = torch.zeros_like(gn)
        g = gx[:, :, None, :] * vh[:, None, :, None]
        if gn is not None:
            g[:, :, :3] += gn[:, :, None, :] * n[:, None, :, None]
        return g, None, None


class _Posed:
    """Skinned samples, normals, joint frames and capsules of all 2B bodies."""

    def __init__(self, prob_t: dict, aa: torch.Tensor, transl: torch.Tensor):
        R = axis_angle_to_matrix(aa)  # (P, 24, 3, 3)
        G, joints = KT.forward_kinematics(R, prob_t["rest"], PARENTS)
        A = KT.skinning_transforms(G, prob_t["rest"])
        self.R, self.G = R, G
        # LBS of the few samples: blended transforms T (S, 3, 4, P), then products and sums
        # over contiguous rows of P (batched 3x4 matmuls are slow on CPU)
        P, nj = A.shape[0], A.shape[1]
        T = prob_t["w"] @ A[:, :, :3, :].permute(1, 2, 3, 0).reshape(nj, 12 * P)
        x, n = _SampleLBS.apply(T.reshape(-1, 3, 4, P), prob_t["vh"], prob_t["n"])
        self.x = x.permute(2, 0, 1).contiguous() + transl[:, None, :]
        n = n.permute(2, 0, 1).contiguous()
        self.n = n / n.norm(dim=-1, keepdim=True).clamp(min=1e-9)
        self.caps = pose_capsules(prob_t["caps"], G)[0] + transl[:, None, None, :]
        self.joints = joints + transl[:, None, :]


def _selector(idx) -> slice | torch.Tensor:
    """An index array as a slice where it is a run of consecutive indices (a view, not a
    copy; the same values), else as a long tensor."""
    idx = np.asarray(idx, dtype=np.int64)
    if idx.ndim == 1 and len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return torch.as_tensor(idx)


def _to_torch(prob: Problem, dtype) -> dict:
    def t(x, dt=dtype):
        return torch.as_tensor(np.array(x), dtype=dt)

    def flat(x, dt=dtype):  # (2, B, ...) -> (2B, ...): A's samples, then B's
        x = np.asarray(x)
        return t(x.reshape((-1,) + x.shape[2:]), dt)

    return {
        "rest": t(prob.rest_joints),
        "w": t(prob.sample_weights),
        "vh": t(np.concatenate([prob.sample_rest, np.ones((len(prob.sample_rest), 1))], 1)),
        "n": t(prob.sample_normals),
        "caps": t(prob.capsules),
        "surface": _selector(prob.surface),
        "buttocks": _selector(prob.buttocks),
        "arm": torch.as_tensor(np.isin(prob.sample_weights[prob.surface].argmax(1), _ARMS)),
        "soles": t(prob.soles, torch.long),
        "ca": t(prob.contacts_a, torch.long),
        "cb": t(prob.contacts_b, torch.long),
        "cw": t(prob.contact_weight),
        "cal": t(prob.contact_align),
        "seated": flat(prob.seated.astype(np.float64)),
        "balance": flat(prob.balance),
        "stiffness": flat(prob.stiffness),
    }


def _floor_lows(x: torch.Tensor, pt: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """Lowest heights of the soles (P, 2) and of the buttocks (P,). A hard min: a soft-min
    sits below the lowest point by up to tau log(K) on a flat sole, and the optimizer would
    tilt the feet to shrink that gap."""
    return x[:, pt["soles"], 1].min(-1).values, x[:, pt["buttocks"], 1].min(-1).values


def _nearest(xa: torch.Tensor, xb: torch.Tensor):
    """Nearest neighbours both ways between point sets xa (B, S, 3) and xb (B, S', 3):
    (index in xb (B, S), distance (B, S), index in xa (B, S'), distance (B, S')). One
    squared-distance matrix per sample, no square root over it (one sample at a time: the
    matrices of a whole batch do not fit in cache)."""
    c = 0.5 * (xa.mean(1, keepdim=True) + xb.mean(1, keepdim=True))  # precision in float32
    a, b = xa - c, xb - c
    a2, b2 = (a * a).sum(-1), (b * b).sum(-1)
    out = [[], [], [], []]
    for i in range(a.shape[0]):
        j = slice(i, i + 1)
        d2 = torch.baddbmm(b2[j, None, :], a[j], b[j].transpose(1, 2), alpha=-2.0)[0]
        best_ab, idx_ab = d2.min(-1)  # d2 = |b|^2 - 2 a.b
        d2 += a2[i][:, None]
        best_ba, idx_ba = d2.min(-2)
        for o, v in zip(out, (idx_ab, best_ab, idx_ba, best_ba), strict=True):
            o.append(v)
    idx_ab, best_ab, idx_ba, best_ba = (torch.stack(o) for o in out)
    return (
        idx_ab,
        torch.sqrt((best_ab + a2).clamp(min=0.0)),
        idx_ba,
        torch.sqrt(best_ba.clamp(min=0.0)),
    )


def _penetration(xa, na, xb, nb, idx_ab, idx_ba, gap: float, near: float):
    """Sum over samples of (gap - s)_+^2 / (1 cm)^2, both ways; (B,).

    s estimates a sample's signed distance to the other body from its nearest sample q there
    (normal n_q; the index is refreshed every few steps, the distance is current): the depth
    along n_q when the sample is behind q's tangent plane, else the plain distance |x - q|
    (the plane alone would flag samples beside q as touching). Samples farther than `near`
    from q are skipped (their neighbour may be stale)."""
    out = 0.0
    for x, xo, no, idx in ((xa, xb, nb, idx_ab), (xb, xa, na, idx_ba)):
        g = idx[..., None].expand(-1, -1, 3)
        q = torch.gather(xo, 1, g)
        nq = torch.gather(no, 1, g)
        diff = x - q
        dist = torch.sqrt((diff * diff).sum(-1) + 1e-12)
        sd = (diff * nq).sum(-1)
        s = torch.where(sd < 0, sd, dist)
        w = (dist.detach() < near).to(x.dtype)
        out = out + (torch.relu(gap - s) * w / 0.01).pow(2).sum(-1)
    return out


def _balance(x: torch.Tensor, joints: torch.Tensor, pt: dict, margin: float) -> torch.Tensor:
    """(P,) squared distance (/ 1 cm^2) of the centre of mass outside the support: a band
    around the segment joining the two foot centres (midway between ankle and toe joints),
    `margin` wide across the feet and a half foot (8 cm) along them. xz plane only; the
    centre of mass is the surface samples' mean."""
    # the arms count for the mass but do not get to balance the body (they hold the partner)
    xs = torch.where(pt["arm"][None, :, None], x[:, pt["surface"]].detach(), x[:, pt["surface"]])
    com = xs.mean(1)[:, [0, 2]]
    ank, toe = joints[:, _ANKLES][..., [0, 2]], joints[:, _TOES][..., [0, 2]]  # (P, 2, 2)
    centre = 0.5 * (ank + toe)
    fl, fr = centre[:, 0], centre[:, 1]
    d = fr - fl
    s = (((com - fl) * d).sum(-1) / (d * d).sum(-1).clamp(min=1e-6)).clamp(0.0, 1.0)
    off = com - (fl + s[:, None] * d)
    u = (toe - ank).sum(1)
    u = u / u.norm(dim=-1, keepdim=True).clamp(min=1e-6)
    along = (off * u).sum(-1)
    across = off[:, 0] * u[:, 1] - off[:, 1] * u[:, 0]
    return (torch.relu(along.abs() - 0.08) / 0.01).pow(2) + (
        torch.relu(across.abs() - margin) / 0.01
    ).pow(2)


def _gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, S, 3), idx (B, ...) -> (B, ..., 3)."""
    b = idx.shape[0]
    g = torch.gather(x, 1, idx.reshape(b, -1, 1).expand(-1, -1, 3))
    return g.reshape(idx.shape + (3,))


def _contacts(xa, na, xb, nb, pt: dict, tau: float):
    """Distance term (B,) and facing term (B,) over each sample's declared contacts.

    The distance is the closest pair of the two regions' samples (a hard min, so the surfaces
    really meet); the facing term asks the mean normals around that closest pair (softmax
    weights at temperature tau) to oppose."""
    XA, XB = _gather(xa, pt["ca"]), _gather(xb, pt["cb"])  # (B, C, K, 3)
    D = torch.cdist(XA, XB)  # (B, C, K, K)
    flat = D.flatten(2)
    d = flat.min(-1).values  # (B, C)
    e_c = ((torch.relu(d - 0.001) / 0.01).pow(2) * pt["cw"]).sum(-1)
    p = torch.softmax(-flat / tau, dim=-1).view_as(D)
    mna = (p.sum(3)[..., None] * _gather(na, pt["ca"])).sum(2)  # (B, C, 3)
    mnb = (p.sum(2)[..., None] * _gather(nb, pt["cb"])).sum(2)
    e_al = ((1.0 + (mna * mnb).sum(-1)) * pt["cal"]).sum(-1)
    return e_c, e_al, d


def optimize_batch(
    prob: Problem, cfg: OptConfig, limits: JointLimits, dtype=torch.float32, threads: int | None = 1
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Refine a batch; returns (axis_angle (2, B, 24, 3), transl (2, B, 3), info).

    threads: torch intra-op threads while optimizing (restored after). The tensors are small,
    so one thread is fastest, and parallel work belongs to separate processes (the dataset
    builder's workers); None keeps torch's setting."""
    old = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(int(threads))
    try:
        with torch.enable_grad():
            return _optimize(prob, cfg, limits, dtype)
    finally:
        torch.set_num_threads(old)


def _optimize(prob: Problem, cfg: OptConfig, limits: JointLimits, dtype):
    pt = _to_torch(prob, dtype)
    nb = prob.aa0.shape[1]
    aa0 = torch.as_tensor(prob.aa0, dtype=dtype).reshape(2 * nb, NUM_JOINTS, 3)
    t0 = torch.as_tensor(prob.t0, dtype=dtype).reshape(2 * nb, 3)
    A_, B_ = slice(0, nb), slice(nb, 2 * nb)
    rad = pt["caps"][:, 6]
    with torch.no_grad():
        hold = aa0.clone()  # what joints that are not free keep
        aa0 = project_to_limits_torch(aa0, limits)
        ref = aa0
        if prob.anchor is not None:
            ref = torch.as_tensor(prob.anchor, dtype=dtype).reshape(2 * nb, NUM_JOINTS, 3)
            ref = project_to_limits_torch(ref, limits)
        R0 = axis_angle_to_matrix(ref)
        G0 = _Posed(pt, ref, t0).G[..., :3, :3]
        free = torch.ones(2 * nb, NUM_JOINTS, dtype=torch.bool)
        if prob.free is not None:
            free = torch.as_tensor(np.asarray(prob.free, dtype=bool).reshape(2 * nb, NUM_JOINTS))
            aa0 = torch.where(free[..., None], aa0, hold)
        # put each person's support on the floor
        soles, butt = _floor_lows(_Posed(pt, aa0, t0).x, pt)
        low = torch.where(
            pt["seated"] > 0, torch.minimum(soles.min(-1).values, butt), soles.min(-1).values
        )
        t0[:, 1] -= torch.where(free[:, 0], low, torch.zeros_like(low))
        caps0 = _Posed(pt, aa0, t0).caps
        self_allow = torch.clamp(capsule_distance_matrix(caps0, rad, caps0, rad), max=0.0) - 0.005
    k_joint, k_world = pt["stiffness"][:, 0], pt["stiffness"][:, 1]  # (P, 24) each
    aa = aa0.clone().requires_grad_(True)
    tr = t0.clone().requires_grad_(True)
    opt = torch.optim.Adam(
        [{"params": [aa], "lr": cfg.lr_rot}, {"params": [tr], "lr": cfg.lr_transl}]
    )
    # cosine decay to lr_final of the start: Adam's steps shrink, so the pose settles
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda k: cfg.lr_final + (1 - cfg.lr_final) * 0.5 * (1 + np.cos(np.pi * k / cfg.steps))
    )
    ankles = [JOINT_INDEX["left_ankle"], JOINT_INDEX["right_ankle"]]
    surf = pt["surface"]
    info = {}
    for step in range(cfg.steps):
        ramp = min(1.0, (step + 1) / max(1.0, cfg.ramp * cfg.steps))
        posed = _Posed(pt, aa, tr)
        x, n = posed.x, posed.n
        xa, xb, na, nb_ = x[A_], x[B_], n[A_], n[B_]
        # 1. contacts
        e_c, e_al, d_c = _contacts(xa, na, xb, nb_, pt, cfg.contact_tau)
        loss = cfg.contact * e_c + cfg.align * e_al
        # 2. penetration between the two people: sampled surface, then capsules
        if step % cfg.nn_every == 0:  # every sample (surface, regions, soles) takes part
            with torch.no_grad():
                idx_ab, _, idx_ba, _ = _nearest(xa, xb)
        e_p = _penetration(xa, na, xb, nb_, idx_ab, idx_ba, cfg.gap, cfg.near)
        Dc = capsule_distance_matrix(posed.caps[A_], rad, posed.caps[B_], rad)
        e_cap = ((torch.relu(-Dc - cfg.capsule_tol) / 0.01).pow(2) * _CROSS_MASK).sum((-1, -2))
        loss = loss + ramp * (cfg.penetration * e_p + cfg.capsule * e_cap)
        # per body (P = 2B): 3. self-penetration, 4. floor, 5. balance, 6. hints
        Ds = capsule_distance_matrix(posed.caps, rad, posed.caps, rad)
        e_body = cfg.self_capsule * ((torch.relu(self_allow - Ds) / 0.01).pow(2) * _SELF_PAIRS).sum(
            (-1, -2)
        )
        soles, butt = _floor_lows(x, pt)
        e_f = (soles / 0.01).pow(2).sum(-1) + pt["seated"] * (butt / 0.01).pow(2)
        e_f = e_f + (torch.relu(-x[:, surf, 1]) / 0.01).pow(2).sum(-1)
        e_lvl = (1.0 - posed.G[:, ankles, 1, 1]).sum(-1) * 100.0
        e_body = e_body + cfg.floor * e_f + cfg.feet_level * e_lvl
        e_body = e_body + cfg.balance * pt["balance"] * _balance(
            x, posed.joints, pt, cfg.balance_margin
        )
        e_h = ((posed.R - R0).pow(2).sum((-1, -2)) * k_joint).sum(-1) + (
            (posed.G[..., :3, :3] - G0).pow(2).sum((-1, -2)) * k_world
        ).sum(-1)
        dt = (tr[:, [0, 2]] - t0[:, [0, 2]]) / 0.05
        e_body = e_body + cfg.hint * e_h + cfg.placement * (dt * dt).sum(-1)
        loss = loss + e_body[A_] + e_body[B_]
        opt.zero_grad(set_to_none=True)
        loss.sum().backward()
        opt.step()
        sched.step()
        with torch.no_grad():
            aa.copy_(torch.where(free[..., None], project_to_limits_torch(aa, limits), hold))
            tr.copy_(torch.where(free[:, :1], tr, t0))
        if step == cfg.steps - 1:
            info = {
                "loss": loss.detach().numpy(),
                "contact_m": d_c.detach().numpy(),
                "penetration": e_p.detach().numpy(),
            }
    out_aa = aa.detach().numpy().astype(np.float64).reshape(2, nb, NUM_JOINTS, 3)
    out_t = tr.detach().numpy().astype(np.float64).reshape(2, nb, 3)
    return out_aa, out_t, info
