"""Forward kinematics and linear blend skinning on numpy arrays (pure functions, no I/O).

The steps of posing an SMPL-compatible body (`model.Body.forward` chains them):

1. ``v_shaped = shape_blend(v_template, shapedirs, betas)``          (..., V, 3)
2. ``rest = regress_joints(J_regressor, v_shaped)``                   (..., 24, 3)
3. ``v_posed = v_shaped + pose_correctives(rotmats, posedirs)``       (..., V, 3)
4. ``G, joints = forward_kinematics(rotmats, rest, parents)``         (..., 24, 4, 4)
5. ``A = skinning_transforms(G, rest)``; ``verts = lbs(v_posed, weights, A)``

Frame: SMPL's (metres, Y up, faces +Z, left = +X). Rotations are parent-local; joint 0 holds
the global orientation. Every fast path has a slow, obvious ``*_reference`` twin for tests.
Leading batch dimensions broadcast; float32 and float64 are kept.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = [
    "tree_levels",
    "regress_joints",
    "forward_kinematics",
    "forward_kinematics_reference",
    "skinning_transforms",
    "lbs",
    "lbs_reference",
    "shape_blend",
    "pose_features",
    "pose_correctives",
]


@lru_cache(maxsize=16)
def _levels(parents: tuple[int, ...]) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    n = len(parents)
    if n == 0 or parents[0] != -1:
        raise ValueError(f"parents[0] must be -1 (the root), got {parents[:1]}")
    depth = [-1] * n
    depth[0] = 0
    for j in range(n):
        chain, k = [], j
        while depth[k] < 0:
            chain.append(k)
            k = parents[k]
            if not 0 <= k < n or len(chain) > n:
                raise ValueError(f"parents do not form a tree rooted at joint 0: {list(parents)}")
        for c in reversed(chain):
            depth[c] = depth[parents[c]] + 1
    out = []
    for d in range(1, max(depth) + 1):
        idx = np.array([j for j in range(n) if depth[j] == d], dtype=np.int64)
        out.append((idx, np.array([parents[j] for j in idx], dtype=np.int64)))
    return tuple(out)


def tree_levels(parents) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Group joints by depth: ``((joints, their_parents), ...)`` for depth 1, 2, ...

    parents: (J,) ints with parents[0] = -1. Cached per parents tuple. Raises ValueError on a
    cycle or an out-of-range parent.
    """
    return _levels(tuple(int(p) for p in np.asarray(parents).reshape(-1)))


def regress_joints(J_regressor: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """J_regressor: (J, V); vertices: (..., V, 3). Returns joints (..., J, 3)."""
    return np.matmul(J_regressor.astype(vertices.dtype, copy=False), vertices)


def _batch(rotmats: np.ndarray, rest_joints: np.ndarray):
    dt = np.result_type(rotmats, rest_joints)
    shape = np.broadcast_shapes(rotmats.shape[:-3], rest_joints.shape[:-2])
    nj = rotmats.shape[-3]
    R = np.broadcast_to(rotmats.astype(dt, copy=False), shape + (nj, 3, 3))
    J = np.broadcast_to(rest_joints.astype(dt, copy=False), shape + (nj, 3))
    return R, J, shape


def _compose(Rg: np.ndarray, p: np.ndarray) -> np.ndarray:
    G = np.zeros(Rg.shape[:-2] + (4, 4), dtype=Rg.dtype)
    G[..., :3, :3] = Rg
    G[..., :3, 3] = p
    G[..., 3, 3] = 1.0
    return G


def forward_kinematics(rotmats: np.ndarray, rest_joints: np.ndarray, parents):
    """Vectorized by tree depth (one batched matmul per level, 8 for SMPL).

    rotmats: (..., J, 3, 3) parent-local rotations; rest_joints: (..., J, 3) rest positions;
    parents: (J,). Returns ``(G, posed_joints)``: G (..., J, 4, 4) is the world transform of each
    joint frame (rotation = accumulated global rotation, translation = posed joint position),
    posed_joints (..., J, 3). The root stays at its rest position (add transl afterwards).

    It accumulates the skinning translation ``t_j = t_parent + Rg_parent (rest_j - R_j rest_j)``
    (joint j turning about its rest position) and returns ``posed_j = Rg_j rest_j + t_j``, so
    identity rotations give ``posed_joints == rest_joints`` bit for bit.
    """
    R, J, _ = _batch(rotmats, rest_joints)
    Rg = np.empty_like(R)
    t = np.empty_like(J)
    Rg[..., 0, :, :] = R[..., 0, :, :]
    t[..., 0, :] = J[..., 0, :] - _apply(R[..., 0, :, :], J[..., 0, :])
    for idx, par in tree_levels(parents):
        Rp, Rl, Jl = Rg[..., par, :, :], R[..., idx, :, :], J[..., idx, :]
        Rg[..., idx, :, :] = Rp @ Rl
        t[..., idx, :] = t[..., par, :] + _apply(Rp, Jl - _apply(Rl, Jl))
    p = _apply(Rg, J) + t
    return _compose(Rg, p), p


def _apply(M: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(..., 3, 3) @ (..., 3) -> (..., 3)."""
    return (M @ x[..., None])[..., 0]


def forward_kinematics_reference(rotmats: np.ndarray, rest_joints: np.ndarray, parents):
    """Slow, obvious twin of `forward_kinematics`: one 4x4 product per joint, in index order."""
    R, J, shape = _batch(rotmats, rest_joints)
    parents = [int(p) for p in np.asarray(parents)]
    G = [None] * len(parents)
    order = sorted(range(len(parents)), key=lambda j: _depth(parents, j))
    for j in order:
        local = np.zeros(shape + (4, 4), dtype=R.dtype)
        local[..., :3, :3] = R[..., j, :, :]
        local[..., 3, 3] = 1.0
        if parents[j] < 0:
            local[..., :3, 3] = J[..., j, :]
            G[j] = local
        else:
            local[..., :3, 3] = J[..., j, :] - J[..., parents[j], :]
            G[j] = G[parents[j]] @ local
    G = np.stack(G, axis=-3)
    return G, G[..., :3, 3].copy()


def _depth(parents: list[int], j: int) -> int:
    d = 0
    while parents[j] >= 0:
        j, d = parents[j], d + 1
    return d


def skinning_transforms(G: np.ndarray, rest_joints: np.ndarray) -> np.ndarray:
    """Remove the rest joint offset: A (..., J, 4, 4) maps rest-pose points to posed points.

    G: (..., J, 4, 4) from `forward_kinematics`; rest_joints: (..., J, 3).
    ``A_j x = R_j (x - rest_j) + posed_j``.
    """
    shape = np.broadcast_shapes(G.shape[:-3], rest_joints.shape[:-2])
    A = np.array(np.broadcast_to(G, shape + G.shape[-3:]))
    A[..., :3, 3] -= (G[..., :3, :3] @ rest_joints.astype(G.dtype, copy=False)[..., None])[..., 0]
    return A


def lbs(v_shaped: np.ndarray, weights: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Linear blend skinning: blend the 3x4 transforms with one matmul, then apply them.

    v_shaped: (..., V, 3) rest-pose vertices (with any pose correctives); weights: (V, J), rows
    summing to 1; A: (..., J, 4, 4) from `skinning_transforms`. Returns (..., V, 3).

    It blends ``A_j - [I | 0]`` and adds the result to v, which equals ``sum_j w_j A_j v`` when
    the weights sum to 1 and keeps identity transforms exact (the rest pose is reproduced bit
    for bit even where a row of weights sums to 1 only up to rounding).
    """
    dt = np.result_type(v_shaped, A)
    nj = A.shape[-3]
    delta = A[..., :3, :].astype(dt, copy=True)
    delta[..., :, :3] -= np.eye(3, dtype=dt)
    delta = delta.reshape(A.shape[:-3] + (nj, 12))
    # Vertex-last layout keeps the elementwise work on long contiguous rows: T (..., 12, V)
    # holds, per vertex, the blended row-major 3x4 block.
    T = np.swapaxes(delta, -1, -2) @ weights.astype(dt, copy=False).T
    vT = np.swapaxes(v_shaped.astype(dt, copy=False), -1, -2)  # (..., 3, V)
    x, y, z = vT[..., 0:1, :], vT[..., 1:2, :], vT[..., 2:3, :]
    off = T[..., 0::4, :] * x + T[..., 1::4, :] * y + T[..., 2::4, :] * z + T[..., 3::4, :]
    return v_shaped + np.swapaxes(off, -1, -2)


def lbs_reference(v_shaped: np.ndarray, weights: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Slow twin of `lbs`: move every vertex by every joint, then blend the points."""
    out = 0.0
    for j in range(A.shape[-3]):
        moved = (A[..., j, None, :3, :3] @ v_shaped[..., None])[..., 0] + A[..., j, None, :3, 3]
        out = out + weights[:, j, None] * moved
    return out


def shape_blend(v_template: np.ndarray, shapedirs: np.ndarray | None, betas) -> np.ndarray:
    """v_template: (V, 3); shapedirs: (V, 3, K) or None; betas: (..., K') with K' <= K, or None.

    Returns v_shaped (..., V, 3) = v_template + shapedirs[..., :K'] @ betas (SMPL's first
    K' directions). None betas, or K' = 0, give v_template itself.
    """
    if betas is None:
        return v_template
    betas = np.asarray(betas)
    k = betas.shape[-1]
    if k == 0:
        return np.broadcast_to(v_template, betas.shape[:-1] + v_template.shape)
    have = 0 if shapedirs is None else shapedirs.shape[-1]
    if k > have:
        raise ValueError(f"betas: got {k} shape coefficients but the body has {have} shapedirs")
    dt = np.result_type(v_template, betas)
    nv = v_template.shape[0]
    dirs = shapedirs[..., :k].astype(dt, copy=False).reshape(nv * 3, k)
    offsets = (betas.astype(dt, copy=False) @ dirs.T).reshape(betas.shape[:-1] + (nv, 3))
    return v_template.astype(dt, copy=False) + offsets


def pose_features(rotmats: np.ndarray) -> np.ndarray:
    """SMPL pose-corrective features: (R_j - I) for joints 1..J-1, flattened row-major.

    rotmats: (..., J, 3, 3). Returns (..., (J-1)*9), 207 for SMPL.
    """
    f = rotmats[..., 1:, :, :] - np.eye(3, dtype=rotmats.dtype)
    return f.reshape(rotmats.shape[:-3] + (-1,))


def pose_correctives(rotmats: np.ndarray, posedirs: np.ndarray | None) -> np.ndarray | float:
    """rotmats: (..., J, 3, 3); posedirs: (V, 3, (J-1)*9) or None.

    Returns the vertex offsets (..., V, 3), or 0.0 when posedirs is None.
    """
    if posedirs is None:
        return 0.0
    feat = pose_features(rotmats)
    nv, _, p = posedirs.shape
    if feat.shape[-1] != p:
        raise ValueError(f"posedirs has {p} pose features, rotmats give {feat.shape[-1]}")
    flat = posedirs.astype(feat.dtype, copy=False).reshape(nv * 3, p)
    return (feat @ flat.T).reshape(feat.shape[:-1] + (nv, 3))
