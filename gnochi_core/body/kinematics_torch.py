"""FK and LBS on torch tensors: the differentiable twin of `kinematics` (same names, shapes).

Pure functions; `model_torch.TorchBody` holds the buffers and chains them. Leading batch
dimensions broadcast; dtype and device follow the inputs.
"""

from __future__ import annotations

import torch

from gnochi_core.body.kinematics import tree_levels

__all__ = [
    "regress_joints",
    "forward_kinematics",
    "skinning_transforms",
    "lbs",
    "shape_blend",
    "pose_features",
    "pose_correctives",
]


def regress_joints(J_regressor: torch.Tensor, vertices: torch.Tensor) -> torch.Tensor:
    """J_regressor: (J, V); vertices: (..., V, 3). Returns (..., J, 3)."""
    return torch.matmul(J_regressor.to(vertices.dtype), vertices)


def forward_kinematics(rotmats: torch.Tensor, rest_joints: torch.Tensor, parents):
    """rotmats (..., J, 3, 3), rest_joints (..., J, 3), parents (J,).

    Returns ``(G (..., J, 4, 4), posed_joints (..., J, 3))``, as `kinematics.forward_kinematics`.
    One batched matmul per tree level; out-of-place `index_copy`, so autograd is exact.
    """
    shape = torch.broadcast_shapes(rotmats.shape[:-3], rest_joints.shape[:-2])
    nj = rotmats.shape[-3]
    dt = torch.promote_types(rotmats.dtype, rest_joints.dtype)
    R = rotmats.to(dt).expand(shape + (nj, 3, 3))
    J = rest_joints.to(dt).expand(shape + (nj, 3))
    d = len(shape)  # the joint axis
    # Skinning translation t_j = t_parent + Rg_parent (rest_j - R_j rest_j); see the numpy twin.
    Rg = R  # rows of joints not yet reached are overwritten level by level
    t = J - _apply(R, J)  # only the root row is kept
    for idx_np, par_np in tree_levels(parents):
        idx = torch.as_tensor(idx_np, device=R.device)
        par = torch.as_tensor(par_np, device=R.device)
        Rp, Rl, Jl = Rg.index_select(d, par), R.index_select(d, idx), J.index_select(d, idx)
        t = t.index_copy(d, idx, t.index_select(d, par) + _apply(Rp, Jl - _apply(Rl, Jl)))
        Rg = Rg.index_copy(d, idx, Rp @ Rl)
    p = _apply(Rg, J) + t
    top = torch.cat([Rg, p[..., None]], -1)
    bottom = torch.zeros(shape + (nj, 1, 4), dtype=dt, device=R.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], -2), p


def _apply(M: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return (M @ x[..., None])[..., 0]


def skinning_transforms(G: torch.Tensor, rest_joints: torch.Tensor) -> torch.Tensor:
    """A (..., J, 4, 4) mapping rest-pose points to posed points: A_j x = R_j (x - rest_j) + p_j."""
    t = G[..., :3, 3] - (G[..., :3, :3] @ rest_joints.to(G.dtype)[..., None])[..., 0]
    shape = torch.broadcast_shapes(G.shape[:-3], rest_joints.shape[:-2])
    top = torch.cat([G[..., :3, :3].expand(shape + G.shape[-3:-2] + (3, 3)), t[..., None]], -1)
    return torch.cat([top, G[..., 3:, :].expand(shape + G.shape[-3:-2] + (1, 4))], -2)


def lbs(v_shaped: torch.Tensor, weights: torch.Tensor, A: torch.Tensor) -> torch.Tensor:
    """v_shaped (..., V, 3), weights (V, J) rows summing to 1, A (..., J, 4, 4) -> (..., V, 3).

    Blends ``A_j - [I | 0]`` and adds it to v, as the numpy twin (exact at identity).
    """
    nj = A.shape[-3]
    eye34 = torch.eye(3, 4, dtype=A.dtype, device=A.device)
    delta = (A[..., :3, :] - eye34).reshape(A.shape[:-3] + (nj, 12))
    T = torch.matmul(weights.to(A.dtype), delta).unflatten(-1, (3, 4))  # (..., V, 3, 4)
    v = v_shaped.to(A.dtype)
    return v + ((T[..., :3] @ v[..., None])[..., 0] + T[..., 3])


def shape_blend(v_template: torch.Tensor, shapedirs: torch.Tensor | None, betas) -> torch.Tensor:
    """v_template (V, 3), shapedirs (V, 3, K) or None, betas (..., K'<=K) or None -> (..., V, 3)."""
    if betas is None:
        return v_template
    k = betas.shape[-1]
    if k == 0:
        return v_template.expand(betas.shape[:-1] + v_template.shape)
    have = 0 if shapedirs is None else shapedirs.shape[-1]
    if k > have:
        raise ValueError(f"betas: got {k} shape coefficients but the body has {have} shapedirs")
    nv = v_template.shape[0]
    dirs = shapedirs[..., :k].reshape(nv * 3, k).to(betas.dtype)
    return v_template.to(betas.dtype) + (betas @ dirs.T).unflatten(-1, (nv, 3))


def pose_features(rotmats: torch.Tensor) -> torch.Tensor:
    """(R_j - I) for joints 1..J-1, flattened row-major: (..., J, 3, 3) -> (..., (J-1)*9)."""
    eye = torch.eye(3, dtype=rotmats.dtype, device=rotmats.device)
    return (rotmats[..., 1:, :, :] - eye).flatten(-3)


def pose_correctives(rotmats: torch.Tensor, posedirs: torch.Tensor | None):
    """rotmats (..., J, 3, 3), posedirs (V, 3, (J-1)*9) or None -> offsets (..., V, 3) or 0.0."""
    if posedirs is None:
        return 0.0
    feat = pose_features(rotmats)
    nv, _, p = posedirs.shape
    if feat.shape[-1] != p:
        raise ValueError(f"posedirs has {p} pose features, rotmats give {feat.shape[-1]}")
    return (feat @ posedirs.reshape(nv * 3, p).to(feat.dtype).T).unflatten(-1, (nv, 3))
