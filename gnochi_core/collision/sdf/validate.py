"""Validate `collision.sdf.fast` against `collision.sdf.exact` on random plausible poses (tooling and tests).

`random_plausible_poses` draws SMPL-plausible poses: every body joint turns by an angle up to
``max_angle`` about a random axis, knees and elbows flex one way only (up to ``flex``) with a
little twist, and the root turns freely about the vertical. `sample_near_surface` draws points
within ``band`` of a posed surface: vertices offset along their normals and random surface
points offset along their face normals, by U[-band, band].
"""

from __future__ import annotations

import numpy as np

from gnochi_core.body.skeleton import JOINT_INDEX, NUM_JOINTS

__all__ = ["random_plausible_poses", "sample_near_surface", "vertex_normals", "validate_fast_sdf"]

_FLEX = {
    "left_knee": (0, 1.0),
    "right_knee": (0, 1.0),  # +X bends the shin back
    "left_elbow": (1, -1.0),
    "right_elbow": (1, 1.0),
}  # -/+Y bends the forearm forward


def random_plausible_poses(
    n: int, seed: int = 0, max_angle: float = 0.5, flex: float = 1.0
) -> np.ndarray:
    """(n, 24, 3) axis-angle poses (radians, parent-local), reproducible for a seed."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=(n, NUM_JOINTS, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    aa = axis * rng.uniform(0.0, max_angle, size=(n, NUM_JOINTS, 1))
    aa[:, 0] = 0.0
    aa[:, 0, 1] = rng.uniform(-np.pi, np.pi, size=n)
    for name, (ax, sign) in _FLEX.items():
        j = JOINT_INDEX[name]
        aa[:, j] = rng.uniform(-0.1, 0.1, size=(n, 3))
        aa[:, j, ax] = sign * rng.uniform(0.0, flex, size=n)
    return aa


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(area-weighted unit vertex normals (V, 3), unit face normals (F, 3))."""
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    vn = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-20)
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-20)
    return vn, fn


def sample_near_surface(
    vertices, faces, n: int, rng: np.random.Generator, band: float = 0.03
) -> np.ndarray:
    """(n, 3) points: half from vertices along normals, half from area-sampled surface points."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces)
    vn, fn = vertex_normals(V, F)
    na = n // 2
    i = rng.integers(0, len(V), na)
    a = V[i] + vn[i] * rng.uniform(-band, band, (na, 1))
    tri = V[F]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    f = rng.choice(len(F), n - na, p=area / area.sum())
    r = rng.uniform(size=(n - na, 2))
    flip = r.sum(1) > 1
    r[flip] = 1 - r[flip]
    t = tri[f]
    s = t[:, 0] + r[:, :1] * (t[:, 1] - t[:, 0]) + r[:, 1:] * (t[:, 2] - t[:, 0])
    b = s + fn[f] * rng.uniform(-band, band, (n - na, 1))
    return np.concatenate([a, b])


def validate_fast_sdf(
    sdf,
    body,
    n_poses: int = 10,
    n_points: int = 20000,
    seed: int = 0,
    max_angle: float = 0.5,
    flex: float = 1.0,
    band: float = 0.03,
    naive: bool = False,
) -> dict:
    """Error figures of the fast SDF against the exact SDF of the LBS-posed mesh (needs igl).

    Points where the posed mesh intersects itself are left out and counted (``excluded``):
    there the exact reference is no distance field (its winding-number sign and its
    pseudonormal sign disagree), and no surface-based answer can match it.
    With ``naive=True`` the same figures for `sdf_naive_min` (min of rigid part SDFs).
    """
    from gnochi_core.body.model import Body
    from gnochi_core.collision.sdf.exact import MeshSDF
    from gnochi_core.collision.sdf.fast import sdf_naive_min

    model = Body(body)
    poses = random_plausible_poses(n_poses, seed, max_angle, flex)
    rng = np.random.default_rng(seed + 1)
    errs, signs, errs_naive, signs_naive = [], [], [], []
    excluded = 0
    for aa in poses:
        out = model.forward(aa)
        P = sample_near_surface(out.vertices, body.faces, n_points, rng, band)
        e = MeshSDF(out.vertices, body.faces).query(P)
        e_pn = MeshSDF(out.vertices, body.faces, sign="pseudonormal").query(P)
        keep = np.sign(e) == np.sign(e_pn)
        excluded += int((~keep).sum())
        P, e = P[keep], e[keep]
        big = np.abs(e) > 0.005
        f = sdf.sdf(P, out.transforms).astype(np.float64)
        errs.append(np.abs(f - e))
        signs.append((np.sign(f) != np.sign(e)) & big)
        if naive:
            fn = sdf_naive_min(sdf, P, out.transforms).astype(np.float64)
            errs_naive.append(np.abs(fn - e))
            signs_naive.append((np.sign(fn) != np.sign(e)) & big)
    out = {"excluded": excluded, **_figures(np.concatenate(errs), np.concatenate(signs))}
    if naive:
        out["naive"] = _figures(np.concatenate(errs_naive), np.concatenate(signs_naive))
    return out


def _figures(err: np.ndarray, sign: np.ndarray) -> dict:
    return {
        "points": int(err.size),
        "max_mm": float(err.max() * 1e3),
        "p95_mm": float(np.percentile(err, 95) * 1e3),
        "p99_mm": float(np.percentile(err, 99) * 1e3),
        "p999_mm": float(np.percentile(err, 99.9) * 1e3),
        "over_5mm": int((err > 0.005).sum()),
        "sign_disagree_beyond_5mm": int(sign.sum()),
    }
