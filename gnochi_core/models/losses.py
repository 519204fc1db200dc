"""Training losses (torch): KL, the vertex reconstruction L_rec, capsule L_col, L_joints, L_Δ.

`PairPoser` poses both people of a C-relative pair from network outputs: C's root is the
identity at the origin, R's root rotation is r_R and its pelvis sits at t_R
(`gnochi_core.body.relative`). `PairPoser.rec_error` is the mean squared error over R's
vertices and their three coordinates (m², the metric); the training loss scales it by
`reduction_scale`: the cVAE keeps the mean (docs/results.md shows why), CapFix's L_joints
and L_Δ are sums (squared L2 norms).
It is computed one of two ways:

- ``"moments"`` (exact, the full mesh, O(J²) per pair): without pose correctives a posed
  vertex is ``Σ_j w_vj A_j u_v`` with ``u_v = [v; 1]``, so the summed squared error is
  ``Σ_c d_cᵀ M d_c`` where ``d_c`` stacks row c of every ``A_j - Â_j`` (24 x 4 values) and
  ``M = Σ_v x_v x_vᵀ`` with ``x_v = w_v ⊗ u_v`` (96 x 96, precomputed). `PairPoser` keeps a
  square root L of M (``M = L Lᵀ``) and evaluates ``||d_c L||²``.
- ``"dense"``: skin the vertices (all, or a fixed random subset) and average; the slow,
  obvious reference, and the only choice when the body has pose correctives (SMPL posedirs).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from gnochi_core.body import kinematics_torch as KT
from gnochi_core.body.data import BodyData
from gnochi_core.models.nets_torch import rot6d_to_matrix


def kl_divergence(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(μ, σ²) || N(0, I)) summed over the latent dims: (B,)."""
    lv = logvar.clamp(-20.0, 20.0)
    return 0.5 * (lv.exp() + mu * mu - 1.0 - lv).sum(-1)


def safe_norm(x: torch.Tensor, dims, eps: float = 1e-12) -> torch.Tensor:
    """||x|| over `dims`, with a finite gradient at 0."""
    return torch.sqrt((x * x).sum(dims) + eps) - eps**0.5


def collision_loss(D: torch.Tensor, D_T: torch.Tensor, norm: str = "l2") -> torch.Tensor:
    """L_col = ||min(D - D_T, 0)|| per pair (Frobenius over the 24 x 24 capsule pairs): (B,).
    norm "squared": ||.||², whose pull fades with the overlap (shallow overlaps, as in
    contact, cost little; deep ones as much as ever)."""
    x = torch.clamp(D - D_T, max=0.0)
    if norm == "squared":
        return (x * x).sum((-2, -1))
    if norm != "l2":
        raise ValueError(f"collision norm must be 'l2' or 'squared', got {norm!r}")
    return safe_norm(x, (-2, -1))


def _capsule_distance_fallback(seg_a, rad_a, seg_b, rad_b, eps: float = 1e-12):
    """Segment distance minus radii (B, Na, Nb); Ericson's clamped closed form, as the numpy
    `collision.capsules.capsule_distance_matrix`, with gradients kept finite."""
    p1, d1 = seg_a[..., 0, :], seg_a[..., 1, :] - seg_a[..., 0, :]
    p2, d2 = seg_b[..., 0, :], seg_b[..., 1, :] - seg_b[..., 0, :]
    a = (d1 * d1).sum(-1)[..., :, None]
    e = (d2 * d2).sum(-1)[..., None, :]
    b = d1 @ d2.transpose(-1, -2)
    r = p1[..., :, None, :] - p2[..., None, :, :]  # (B, Na, Nb, 3)
    c = (d1[..., :, None, :] * r).sum(-1)
    f = (d2[..., None, :, :] * r).sum(-1)
    denom = a * e - b * b
    s = torch.where(denom > eps, (b * f - c * e) / denom.clamp(min=eps), torch.zeros_like(denom))
    s = s.clamp(0.0, 1.0)
    t = ((b * s + f) / e.clamp(min=eps)).clamp(0.0, 1.0)
    s = ((b * t - c) / a.clamp(min=eps)).clamp(0.0, 1.0)
    diff = r + s[..., None] * d1[..., :, None, :] - t[..., None] * d2[..., None, :, :]
    dist = torch.sqrt((diff * diff).sum(-1) + eps)
    return dist - rad_a[..., :, None] - rad_b[..., None, :]


def capsule_distance(seg_a, rad_a, seg_b, rad_b):
    """D (B, 24, 24) between posed capsules; `collision.capsules_torch` when it exists."""
    try:
        from gnochi_core.collision import capsules_torch as CT
    except ImportError:
        CT = None
    fn = getattr(CT, "capsule_distance_matrix", None) if CT is not None else None
    if fn is None:
        return _capsule_distance_fallback(seg_a, rad_a, seg_b, rad_b)
    return fn(seg_a, rad_a, seg_b, rad_b)


def forward_kinematics_loop(rot: torch.Tensor, rest: torch.Tensor, bones: torch.Tensor, parents):
    """Global rotations (B, J, 3, 3) and posed joints (B, J, 3), root at its rest position.

    One small matmul per joint in index order (parents come first in SMPL's order): for the
    small batches of training this is about twice as fast, forward and backward, as the
    level-batched `kinematics_torch.forward_kinematics` it equals (tests check).
    bones: (J, 3) rest offsets rest_j - rest_parent (rest_0 for the root).
    """
    Rl = rot.unbind(-3)
    Rg = [Rl[0]]
    p = [rest[0].expand(rot.shape[:-3] + (3,))]
    for j in range(1, len(parents)):
        q = parents[j]
        if q >= j:
            raise ValueError("forward_kinematics_loop needs parents listed before children")
        Rg.append(Rg[q] @ Rl[j])
        p.append(p[q] + (Rg[q] @ bones[j, :, None])[..., 0])
    return torch.stack(Rg, -3), torch.stack(p, -2)


def rec_sqrt_moments(data: BodyData) -> np.ndarray:
    """L (96, 96) with L Lᵀ = Σ_v (w_v ⊗ u_v)(w_v ⊗ u_v)ᵀ, u_v = [v_template; 1] (float64)."""
    v = np.asarray(data.v_template, dtype=np.float64)
    u = np.concatenate([v, np.ones((len(v), 1))], 1)  # (V, 4)
    x = (np.asarray(data.weights, dtype=np.float64)[:, :, None] * u[:, None, :]).reshape(len(v), -1)
    M = x.T @ x
    lam, Q = np.linalg.eigh(M)
    return Q * np.sqrt(np.maximum(lam, 0.0))[None, :]


class PairPoser(nn.Module):
    """Poses C-relative pairs in torch: FK, skinning transforms, capsules, L_rec.

    PairPoser(data, rec_method="auto" | "moments" | "dense", rec_vertices=0, seed=0,
    dtype=torch.float32): buffers are built from the float64 body in `dtype`.
    """

    def __init__(
        self,
        data: BodyData,
        rec_method: str = "auto",
        rec_vertices: int = 0,
        seed: int = 0,
        dtype: torch.dtype = torch.float32,
    ):
        super().__init__()
        if rec_method == "auto":
            rec_method = "moments" if data.posedirs is None else "dense"
        if rec_method not in ("moments", "dense"):
            raise ValueError(f"rec_method must be 'auto', 'moments' or 'dense', got {rec_method!r}")
        if rec_method == "moments" and data.posedirs is not None:
            raise ValueError(
                "rec_method 'moments' is exact only without pose correctives; "
                "this body has posedirs: use 'dense'"
            )
        self.rec_method = rec_method
        self.parents = tuple(int(p) for p in data.parents)
        f32 = dict(dtype=dtype)
        rest = np.asarray(data.J_regressor, np.float64) @ np.asarray(data.v_template, np.float64)
        self.register_buffer("rest", torch.as_tensor(rest, **f32))
        self.register_buffer("p0", torch.as_tensor(rest[0], **f32))
        bones = rest - np.concatenate([np.zeros((1, 3)), rest[list(self.parents[1:])]])
        self.register_buffer("bones", torch.as_tensor(bones, **f32))
        caps = data.capsules
        if caps is None:
            from gnochi_core.collision.capsules import fit_capsules

            caps = fit_capsules(data)
        caps = np.array(caps, dtype=np.float64)
        self.register_buffer("cap_ends", torch.as_tensor(caps[:, :6].reshape(24, 2, 3), **f32))
        self.register_buffer("cap_radii", torch.as_tensor(caps[:, 6], **f32))
        self.num_vertices = data.num_vertices
        if rec_method == "moments":
            self.register_buffer("rec_L", torch.as_tensor(rec_sqrt_moments(data), **f32))
        else:
            n = data.num_vertices
            idx = np.arange(n)
            if 0 < rec_vertices < n:
                idx = np.sort(np.random.default_rng(seed).choice(n, rec_vertices, replace=False))
            self.register_buffer("vt", torch.as_tensor(np.array(data.v_template)[idx], **f32))
            self.register_buffer("w", torch.as_tensor(np.array(data.weights)[idx], **f32))
            pd = None if data.posedirs is None else np.asarray(data.posedirs)[idx]
            self.register_buffer("posedirs", None if pd is None else torch.as_tensor(pd, **f32))

    # ------------------------------------------------------------------ posing
    def rotations(self, theta_6d: torch.Tensor, root_6d: torch.Tensor | None) -> torch.Tensor:
        """theta (B, 23, 6), root (B, 6) or None (identity) -> (B, 24, 3, 3)."""
        R = rot6d_to_matrix(theta_6d)
        if root_6d is None:
            root = torch.eye(3, dtype=R.dtype).expand(R.shape[:-3] + (1, 3, 3))
        else:
            root = rot6d_to_matrix(root_6d)[..., None, :, :]
        return torch.cat([root, R], -3)

    def fk(self, rot: torch.Tensor, pelvis: torch.Tensor | None):
        """rot (B, 24, 3, 3), pelvis (B, 3) or None (origin) -> G (B, 24, 4, 4), joints (B, 24, 3).

        G's rotation is each joint's global rotation and its translation the posed joint.
        """
        Rg, joints = forward_kinematics_loop(rot, self.rest, self.bones, self.parents)
        shift = -self.p0 if pelvis is None else pelvis - self.p0
        joints = joints + shift[..., None, :]
        bottom = torch.zeros(rot.shape[:-2] + (1, 4), dtype=rot.dtype)
        bottom[..., 0, 3] = 1.0
        return torch.cat([torch.cat([Rg, joints[..., None]], -1), bottom], -2), joints

    def pose_c(self, theta_c: torch.Tensor):
        return self.fk(self.rotations(theta_c, None), None)

    def pose_r(self, theta_r: torch.Tensor, r_r: torch.Tensor, t_r: torch.Tensor):
        return self.fk(self.rotations(theta_r, r_r), t_r)

    def skin(self, G: torch.Tensor) -> torch.Tensor:
        """(B, 24, 4, 4) FK transforms -> (B, 24, 3, 4) skinning transforms A."""
        R, p = G[..., :3, :3], G[..., :3, 3]
        return torch.cat([R, (p - (R @ self.rest[:, :, None])[..., 0])[..., None]], -1)

    def capsules(self, G: torch.Tensor) -> torch.Tensor:
        """(B, 24, 4, 4) -> capsule segments (B, 24, 2, 3)."""
        R, t = G[..., :3, :3], G[..., :3, 3]
        return torch.einsum("bjkl,jml->bjmk", R, self.cap_ends) + t[..., None, :]

    def capsule_distance(self, G_c: torch.Tensor, G_r: torch.Tensor) -> torch.Tensor:
        return capsule_distance(
            self.capsules(G_c), self.cap_radii, self.capsules(G_r), self.cap_radii
        )

    # ------------------------------------------------------------------ L_rec
    def vertices(self, A: torch.Tensor, rot: torch.Tensor | None = None) -> torch.Tensor:
        """Dense path only: A (B, 24, 3, 4) -> vertices (B, V', 3)."""
        if self.rec_method != "dense":
            raise ValueError("vertices() needs rec_method='dense'")
        v = self.vt
        if self.posedirs is not None:
            v = v + KT.pose_correctives(rot, self.posedirs)
        bottom = torch.zeros(A.shape[:-2] + (1, 4), dtype=A.dtype)
        bottom[..., 0, 3] = 1.0
        return KT.lbs(v, self.w, torch.cat([A, bottom], -2))

    def rec_error(self, A_pred, A_gt, rot_pred=None, rot_gt=None) -> torch.Tensor:
        """(B,) mean over vertices and coordinates of the squared vertex error (m²)."""
        if self.rec_method == "moments":
            d = (A_pred - A_gt).transpose(-3, -2).flatten(-2)  # (B, 3, 96) rows c, index (j, m)
            return ((d @ self.rec_L) ** 2).sum((-2, -1)) / (3.0 * self.num_vertices)
        vp = self.vertices(A_pred, rot_pred)
        vg = self.vertices(A_gt, rot_gt)
        return ((vp - vg) ** 2).mean((-2, -1))


def reduction_scale(reduction: str, count: int, name: str) -> float:
    """Factor turning a mean of squared errors over `count` terms into the chosen reduction:
    "sum" -> count (a squared L2 norm), "mean" -> 1."""
    if reduction == "sum":
        return float(count)
    if reduction == "mean":
        return 1.0
    raise ValueError(f"{name} must be 'sum' or 'mean', got {reduction!r}")


def joints_loss(j_a: torch.Tensor, j_b: torch.Tensor) -> torch.Tensor:
    """(B,) mean squared joint-position difference (m²)."""
    return ((j_a - j_b) ** 2).mean((-2, -1))
