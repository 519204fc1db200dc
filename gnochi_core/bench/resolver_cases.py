"""Interpenetrating test pairs for the resolver (tests and `gnochi bench collision`), numpy only.

Two kinds, fixed seeds:

- ``push``: two people facing each other, B moved 3-10 cm into A from just touching;
- ``arms``: A reaching out (example poses ``reach_forward``, ``handshake``), B placed so
  that A's hands and forearms sink 5-15 cm into B's torso; or A in ``hug_open`` with the shoulders turned 0.3-0.6 rad inwards, B 0-4 cm into
  A's chest, so the forearms cut through B's flanks and back.

Both get small random pose noise on every body joint (N(0, 0.04 rad) per component) and a
little yaw. "Just touching" is found with depth maps: each body's vertices splatted on a 1 cm
grid in the (x, y) plane (2 cm, so vertex splats cover the skin), the gap along z the largest front-to-back overlap of the columns.
"""

from __future__ import annotations

import numpy as np

from gnochi_core.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle

__all__ = ["make_resolve_cases", "ARM_POSES", "PUSH_POSES"]

ARM_POSES = ("reach_forward", "hug_open", "handshake")
_SHOULDERS = (16, 17)
PUSH_POSES = ("standing", "hand_on_shoulder", "handshake", "dance_frame", "arms_crossed_back")
_ARM_JOINTS = (18, 19, 20, 21, 22, 23)  # elbows (their forearm weight), wrists, hands
_CELL = 0.02


def _depth_gap(front: np.ndarray, back: np.ndarray) -> float:
    """How far (m, along +z) `front` reaches past `back`'s rear surface, column by column.

    front faces +z and back faces -z: back must move to z + gap to just touch front (vertex
    resolution). Only columns both cover count; returns -inf when none overlap."""

    def cells(p):
        return np.floor(p[:, :2] / _CELL).astype(np.int64)

    cf, cb = cells(front), cells(back)
    lo = np.minimum(cf.min(0), cb.min(0))
    shape = np.maximum(cf.max(0), cb.max(0)) - lo + 1
    kf = (cf[:, 0] - lo[0]) * shape[1] + (cf[:, 1] - lo[1])
    kb = (cb[:, 0] - lo[0]) * shape[1] + (cb[:, 1] - lo[1])
    zf = np.full(shape[0] * shape[1], -np.inf)
    np.maximum.at(zf, kf, front[:, 2])
    zb = np.full(shape[0] * shape[1], np.inf)
    np.minimum.at(zb, kb, back[:, 2])
    both = np.isfinite(zf) & np.isfinite(zb)
    return float((zf[both] - zb[both]).max()) if both.any() else -np.inf


def _noisy(aa: np.ndarray, rng, sigma: float) -> np.ndarray:
    out = np.array(aa, dtype=np.float64)
    R = axis_angle_to_matrix(rng.normal(0.0, sigma, (21, 3))) @ axis_angle_to_matrix(out[1:22])
    out[1:22] = matrix_to_axis_angle(R)
    return out


def _yawed(aa: np.ndarray, yaw: float) -> np.ndarray:
    out = np.array(aa, dtype=np.float64)
    out[0] = matrix_to_axis_angle(
        axis_angle_to_matrix(np.array([0.0, yaw, 0.0])) @ axis_angle_to_matrix(out[0])
    )
    return out


def make_resolve_cases(body, n: int = 24, seed: int = 0, sigma: float = 0.04):
    """`n` interpenetrating pairs: a list of ``(name, Pair)``, half ``push`` and half ``arms``.

    body: a `Body` (the open body). Deterministic for a given seed."""
    from gnochi_core.io.examples import resolve_pose
    from gnochi_core.pose import Pair, Pose

    rng = np.random.default_rng(seed)
    weights = np.asarray(body.weights)
    arm_mask = weights[:, list(_ARM_JOINTS)].sum(1) > 0.5
    out = []
    for i in range(n):
        kind = "push" if i % 2 == 0 else "arms"
        names = PUSH_POSES if kind == "push" else ARM_POSES
        pose_a = resolve_pose(names[(i // 2) % len(names)])
        pose_b = resolve_pose(PUSH_POSES[int(rng.integers(len(PUSH_POSES)))])
        aa_a = np.array(pose_a.axis_angle)
        hug = kind == "arms" and names[(i // 2) % len(names)] == "hug_open"
        if hug:  # turn both upper arms inwards (about the vertical) so they close through B
            for j, sgn in zip(_SHOULDERS, (-1.0, 1.0)):
                turn = np.array([0.0, sgn * rng.uniform(0.3, 0.6), 0.0])
                aa_a[j] = matrix_to_axis_angle(
                    axis_angle_to_matrix(turn) @ axis_angle_to_matrix(aa_a[j])
                )
        aa_a = _yawed(_noisy(aa_a, rng, sigma), rng.normal(0.0, 0.08))
        aa_b = _yawed(_noisy(pose_b.axis_angle, rng, sigma), np.pi + rng.normal(0.0, 0.08))
        x_off = rng.normal(0.0, 0.03)
        va = body.forward(aa_a).vertices
        vb = body.forward(aa_b, np.array([x_off, 0.0, 0.0])).vertices
        if kind == "push":
            depth = rng.uniform(0.03, 0.10)
            gap = _depth_gap(va, vb)
        elif hug:
            depth = rng.uniform(0.0, 0.04)
            gap = _depth_gap(va, vb)
        else:
            depth = rng.uniform(0.05, 0.15)
            gap = _depth_gap(va[arm_mask], vb)
        z = gap - depth
        pair = Pair(
            Pose(aa_a, np.zeros(3)),
            Pose(aa_b, np.array([x_off, 0.0, z])),
            meta={"case": kind, "index": i, "depth_m": float(depth), "seed": int(seed)},
        )
        out.append((f"{kind}_{i:02d}", pair))
    return out
