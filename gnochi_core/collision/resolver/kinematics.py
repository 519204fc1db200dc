"""Articulated degrees of freedom for the penalty resolver (pure numpy, no I/O).

A body has ``DOF = 24 * 3 + 3 = 75`` degrees of freedom per solver step:

- ``ω_k`` (3 per joint k, entries ``3k:3k+3``): a world-frame rotation increment of joint k's
  subtree about joint k's posed position ``p_k``;
- ``Δt`` (entries ``72:75``): the root translation increment.

Rotations only, so bone lengths never change. For a vertex v skinned by LBS,
``x_v = Σ_j w_vj x_vj`` with ``x_vj = A_j v̄`` (the vertex carried by joint j alone), and

    ∂x_v/∂ω_k · ω = ω × a_vk,   a_vk = Σ_{j ∈ subtree(k)} w_vj (x_vj − p_k),
    ∂x_v/∂Δt = I.

`vertex_arms` computes ``a_vk`` exactly (per-joint positions) and `point_arms` with the rigid
approximation ``x_vj ≈ x_v`` (for closest points on the other body, whose rest position is
unknown). A scalar constraint along a unit normal n has the Jacobian row
``[a_v0 × n, ..., a_v23 × n, n]`` (`normal_rows`).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from gnochi_core.body.rotations import axis_angle_to_matrix
from gnochi_core.util.arrays import cross3

__all__ = [
    "DOF",
    "subtree_matrix",
    "joint_points",
    "vertex_arms",
    "point_arms",
    "normal_rows",
    "point_jacobians",
    "apply_increment",
    "kinetic_metric",
]

DOF = 75


@lru_cache(maxsize=8)
def _subtree(parents: tuple[int, ...]) -> np.ndarray:
    n = len(parents)
    sub = np.eye(n)
    for j in range(n):
        k = parents[j]
        while k >= 0:
            sub[k, j] = 1.0
            k = parents[k]
    sub.setflags(write=False)
    return sub


def subtree_matrix(parents) -> np.ndarray:
    """(J, J) with ``S[k, j] = 1`` when joint j is k or below it. Cached, read-only."""
    return _subtree(tuple(int(p) for p in np.asarray(parents).reshape(-1)))


def joint_points(A: np.ndarray, rest_points: np.ndarray) -> np.ndarray:
    """Each rest point moved by each joint alone: ``x_vj = A_j v̄``.

    A: (J, 4, 4) skinning transforms (FK G minus the rest offset); rest_points: (n, 3).
    Returns (n, J, 3).
    """
    moved = rest_points[None] @ np.swapaxes(A[:, :3, :3], -1, -2) + A[:, None, :3, 3]  # (J, n, 3)
    return np.swapaxes(moved, 0, 1)


def vertex_arms(
    xj: np.ndarray, weights: np.ndarray, joints: np.ndarray, sub: np.ndarray
) -> np.ndarray:
    """Exact lever arms ``a_vk`` (n, J, 3).

    xj: (n, J, 3) from `joint_points`; weights: (n, J) LBS weights; joints: (J, 3) posed joint
    positions p_k; sub: (J, J) from `subtree_matrix`.
    """
    wx = weights[:, :, None] * xj  # (n, J, 3)
    y = sub @ wx  # (n, J, 3): y_vk = sum_j sub[k, j] w_vj x_vj
    s = weights @ sub.T  # (n, J): S_vk, the weight of v carried by k's subtree
    return y - s[:, :, None] * joints[None]


def point_arms(
    points: np.ndarray, weights: np.ndarray, joints: np.ndarray, sub: np.ndarray
) -> np.ndarray:
    """Rigid lever arms ``S_vk (x_v − p_k)`` (n, J, 3) for points (n, 3) with weights (n, J)."""
    s = weights @ sub.T
    return s[:, :, None] * (points[:, None, :] - joints[None])


def normal_rows(arms: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Jacobian rows (n, 75) of ``n · x`` for arms (n, 24, 3) and unit normals (n, 3)."""
    n, nj, _ = arms.shape
    out = np.empty((n, nj * 3 + 3), dtype=np.result_type(arms, normals))
    cross3(
        arms, normals[:, None, :], out=out[:, : nj * 3].reshape(n, nj, 3)
    )  # ω · (a × n) = n · (ω × a)
    out[:, nj * 3 :] = normals
    return out


def point_jacobians(arms: np.ndarray) -> np.ndarray:
    """Full Jacobians (n, 3, 75) of point positions: ``−[a_vk]×`` per joint, then I."""
    n, nj, _ = arms.shape
    ax, ay, az = arms[..., 0], arms[..., 1], arms[..., 2]
    zero = np.zeros_like(ax)
    # -[a]x = [[0, az, -ay], [-az, 0, ax], [ay, -ax, 0]]
    neg_skew = np.stack([zero, az, -ay, -az, zero, ax, ay, -ax, zero], axis=-1).reshape(n, nj, 3, 3)
    jac = np.empty((n, 3, nj * 3 + 3))
    jac[:, :, : nj * 3] = neg_skew.transpose(0, 2, 1, 3).reshape(n, 3, nj * 3)
    jac[:, :, nj * 3 :] = np.eye(3)
    return jac


def apply_increment(
    rot_local: np.ndarray, rot_world: np.ndarray, transl: np.ndarray, dq: np.ndarray, parents
) -> tuple[np.ndarray, np.ndarray]:
    """Apply a step dq (75,) and return the new ``(rot_local (J,3,3), transl (3,))``.

    rot_local: (J, 3, 3) parent-local rotations; rot_world: (J, 3, 3) their accumulated world
    rotations (FK G[:, :3, :3]); transl: (3,). Each link turns by the sum of the increments of
    its ancestors and itself, ``Ω_j = Σ_{k ∋ j} ω_k``, through the exponential map:
    ``R'_w,j = exp([Ω_j]×) R_w,j``, and ``R'_local,j = R'_w,parent(j)ᵀ R'_w,j``. The root turns
    about its posed position, which therefore moves only by Δt.
    """
    nj = rot_local.shape[0]
    sub = subtree_matrix(parents)
    omega = dq[: nj * 3].reshape(nj, 3)
    big_omega = sub.T @ omega  # (J, 3)
    rw = axis_angle_to_matrix(big_omega) @ rot_world
    par = np.asarray(parents)
    out = np.empty_like(rot_local)
    out[0] = rw[0]
    out[1:] = np.swapaxes(rw[par[1:]], -1, -2) @ rw[1:]
    return out, transl + dq[nj * 3 :]


def kinetic_metric(arms: np.ndarray) -> np.ndarray:
    """Mean of ``J_vᵀ J_v`` over the given points (75, 75): the squared vertex displacement a
    step causes, ``Δqᵀ M Δq = mean_v |J_v Δq|²``. arms: (n, 24, 3)."""
    jac = point_jacobians(arms).reshape(-1, arms.shape[1] * 3 + 3)
    return jac.T @ jac / arms.shape[0]
