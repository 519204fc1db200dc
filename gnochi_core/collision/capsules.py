"""Capsule proxies: 24 per body, one rigidly attached to each joint frame (paper 4.3).

A capsule is a segment [a, b] plus a radius. They are fitted once per body asset
(`fit_capsules`), stored in `BodyData.capsules` as (24, 7) rows `[a_xyz, b_xyz, radius]` in
the joint's frame (at rest the joint frame is world-aligned and sits on the rest joint), and
posed by the FK transforms G alone (`pose_capsules`; no skinning).

The distance matrix between bodies A and B is D (..., 24, 24): segment-to-segment distance
minus both radii; negative means overlap. Three implementations that agree:

- `capsule_distance_matrix`: the fast path. One batched float64 matmul gathers every dot
  product a pair of segments needs (b, c, f and the squared start-to-start distance, both
  bodies centred on a shared point), then one clamped closed-form step (Ericson, *Real-Time
  Collision Detection* 5.1.9) runs on preallocated, contiguous buffers, a cache-sized chunk
  of body pairs at a time. `dtype=np.float32` runs that elementwise part in float32 (about
  1.5x faster); as the dot products are formed in float64 and only then rounded, its error is
  ~10 µm on body pairs and at most ~0.3 mm at exact contact of metre-long segments.
- `capsule_distance_plain`: the plain vectorized version (explicit closest points,
  `np.where` branches), kept as the bench baseline.
- `capsule_distance_reference`: the slow, obvious one: dense samples on both axes.

The torch twin (differentiable) is `gnochi_core.collision.capsules_torch`.
"""

from __future__ import annotations

import numpy as np

from gnochi_core.body.skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS

__all__ = [
    "fit_capsules",
    "fit_capsules_vertices",
    "pose_capsules",
    "capsule_distance_matrix",
    "capsule_distance_plain",
    "capsule_distance_reference",
    "capsule_tolerance",
    "capsule_mesh",
    "capsule_meshes",
    "capsule_point_distance",
]

_EPS = 1e-12

# Limb joints whose capsule runs along the bone to this child; the others use the principal axis.
_LIMB_CHILD = {
    "left_hip": "left_knee",
    "right_hip": "right_knee",
    "left_knee": "left_ankle",
    "right_knee": "right_ankle",
    "left_ankle": "left_foot",
    "right_ankle": "right_foot",
    "left_shoulder": "left_elbow",
    "right_shoulder": "right_elbow",
    "left_elbow": "left_wrist",
    "right_elbow": "right_wrist",
    "left_wrist": "left_hand",
    "right_wrist": "right_hand",
    "neck": "head",
}


# ------------------------------------------------------------------------------ fitting
def _rest_joints(data) -> np.ndarray:
    return np.asarray(data.J_regressor) @ np.asarray(data.v_template)


def _capsule_iou_search(
    pts: np.ndarray, c: np.ndarray, u: np.ndarray, cell_volume: float, n_t: int = 64, n_r: int = 40
):
    """Best capsule along the line c + t u for the point set `pts` (voxel centres of a part).

    Searches the radius over quantiles of the points' distance to the line and both ends
    over a grid of t, maximising IoU = |C ∩ P| / (|C| + |P| - |C ∩ P|), with |C| the exact
    capsule volume in voxels. Returns (iou, t0, t1, r)."""
    d = pts - c
    t = d @ u
    rho = np.linalg.norm(d - t[:, None] * u, axis=1)
    n_p = len(pts)
    grid = np.linspace(t.min(), t.max(), n_t)
    step = max(float(grid[1] - grid[0]), 1e-12)
    best = (-1.0, 0.0, 0.0, 0.0)
    for r in np.quantile(rho, np.linspace(0.2, 0.995, n_r)):
        m = rho <= r
        delta = np.sqrt(r * r - rho[m] ** 2)
        hi, lo = t[m] + delta, t[m] - delta  # inside iff t0 <= hi and t1 >= lo
        # the grid is uniform: t0 = grid[i] is allowed for i < ia, t1 = grid[k] for k >= ib
        ia = np.clip(np.floor((hi - grid[0]) / step).astype(np.int64) + 1, 0, n_t)
        ib = np.clip(np.ceil((lo - grid[0]) / step).astype(np.int64), 0, n_t)
        H = np.bincount(ia * (n_t + 1) + ib, minlength=(n_t + 1) ** 2).reshape(n_t + 1, n_t + 1)
        # count[i, k] = sum over ia > i, ib <= k
        S = np.cumsum(np.cumsum(H[::-1], axis=0)[::-1], axis=1)
        inter = S[1:, :n_t]
        L = grid[None, :] - grid[:, None]  # [i, k]: segment from grid[i] to grid[k]
        cap = (np.pi * r * r * np.maximum(L, 0.0) + 4.0 / 3.0 * np.pi * r**3) / cell_volume
        iou = np.where(L >= 0, inter / (cap + n_p - inter), -1.0)
        i, k = divmod(int(np.argmax(iou)), n_t)
        if iou[i, k] > best[0]:
            best = (float(iou[i, k]), float(grid[i]), float(grid[k]), float(r))
    return best


def fit_capsules(data, voxel: float = 0.005, method: str = "auto") -> np.ndarray:
    """(24, 7) capsules fitted to each part of the rest body.

    method "volume" (the default for a closed mesh, "auto"): each part's region is the set of
    interior voxel centres (exact winding number, `volume` lattice) whose nearest vertex is
    dominated by that joint; its capsule is the one of greatest IoU with the region, searched
    over axes (the bone to the child joint for limbs, the region's three principal axes), end
    points and radius. This gives the palm and the fingers capsules of their own size instead
    of the small spheres a surface-quantile fit gives flat parts.

    method "vertices" (used by "auto" when the mesh is not closed, and for a part with fewer
    than 16 interior voxels): `fit_capsules_vertices`. Deterministic; the open body's stored
    capsules are `fit_capsules(data)` (a test checks it).
    """
    if method not in ("auto", "volume", "vertices"):
        raise ValueError(f"method must be 'auto', 'volume' or 'vertices', got {method!r}")
    if method == "vertices":
        return fit_capsules_vertices(data)
    from gnochi_core.collision.metrics.volume import interior_points

    v = np.asarray(data.v_template, dtype=np.float64)
    try:
        pts = interior_points(v, data.faces, voxel)
    except ValueError:
        if method == "volume":
            raise
        return fit_capsules_vertices(data)
    if len(pts) < 16 * NUM_JOINTS:
        if method == "volume":
            raise ValueError(f"only {len(pts)} interior voxels at {voxel} m; use a smaller voxel")
        return fit_capsules_vertices(data)
    from scipy.spatial import cKDTree

    joints = _rest_joints(data)
    dom = np.asarray(data.weights).argmax(1)
    label = dom[cKDTree(v).query(pts)[1]]
    out = np.zeros((NUM_JOINTS, 7))
    for j in range(NUM_JOINTS):
        p = pts[label == j]
        if len(p) < 16:
            if method == "volume":
                raise ValueError(
                    f"joint {JOINT_NAMES[j]} owns only {len(p)} interior voxels; "
                    "cannot fit a capsule (try a smaller voxel)"
                )
            out[j] = fit_capsules_vertices(data)[j]  # a part too thin for the lattice
            continue
        c = p.mean(0)
        axes = list(np.linalg.svd(p - c, full_matrices=False)[2])
        child = _LIMB_CHILD.get(JOINT_NAMES[j])
        if child is not None:
            bone = joints[JOINT_INDEX[child]] - joints[j]
            axes.insert(0, bone / np.linalg.norm(bone))
        best = None
        for u in axes:
            res = _capsule_iou_search(p, c, u, voxel**3)
            if best is None or res[0] > best[0][0]:
                best = (res, u)
        (_, t0, t1, r), u = best
        out[j, :3], out[j, 3:6], out[j, 6] = c + t0 * u - joints[j], c + t1 * u - joints[j], r
    return out


def fit_capsules_vertices(
    data, min_weight: float = 0.5, radius_quantile: float = 0.75
) -> np.ndarray:
    """(24, 7) capsules from each joint's dominant-weight vertices at rest (any mesh).

    The axis is the bone for limbs, else the principal direction of the part's vertices; the
    segment spans their extent along it, shortened by the radius at each end; the radius is a
    quantile of the vertices' distance to the axis (a capsule a little inside the surface).
    """
    v = np.asarray(data.v_template)
    joints = _rest_joints(data)
    dom = np.asarray(data.weights).argmax(1)
    out = np.zeros((NUM_JOINTS, 7))
    for j in range(NUM_JOINTS):
        sel = (dom == j) & (data.weights[:, j] >= min_weight)
        pts = v[sel] if sel.sum() >= 8 else v[dom == j]
        if len(pts) < 4:
            raise ValueError(
                f"joint {j} has only {len(pts)} dominant vertices; cannot fit a capsule"
            )
        c = pts.mean(0)
        child = _LIMB_CHILD.get(JOINT_NAMES[j])
        if child is not None:
            u = joints[JOINT_INDEX[child]] - joints[j]
            u = u / np.linalg.norm(u)
        else:
            u = np.linalg.svd(pts - c, full_matrices=False)[2][0]
        t = (pts - c) @ u
        radial = np.linalg.norm((pts - c) - t[:, None] * u, axis=1)
        r = float(np.quantile(radial, radius_quantile))
        lo, hi = np.quantile(t, 0.02), np.quantile(t, 0.98)
        if hi - lo > 2 * r:
            a, b = c + (lo + r) * u, c + (hi - r) * u
        else:
            a = b = c + 0.5 * (lo + hi) * u
        out[j, :3], out[j, 3:6], out[j, 6] = a - joints[j], b - joints[j], r
    return out


# ------------------------------------------------------------------------------ posing
def pose_capsules(capsules: np.ndarray, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World segments (..., 24, 2, 3) and radii (24,) from capsules (24, 7) and FK G (..., 24, 4, 4).

    FK only, no skinning. One batched matmul per joint over the whole batch (the end points
    in homogeneous coordinates); the segments take G's dtype."""
    caps = np.asarray(capsules)
    G = np.asarray(G)
    if caps.shape != (NUM_JOINTS, 7):
        raise ValueError(f"capsules must be (24, 7), got {caps.shape}")
    if G.shape[-3:] != (NUM_JOINTS, 4, 4):
        raise ValueError(f"G must be (..., 24, 4, 4), got {G.shape}")
    batch = G.shape[:-3]
    n = int(np.prod(batch, dtype=np.int64))
    E = np.ones((NUM_JOINTS, 4, 2), dtype=G.dtype)  # homogeneous ends as columns
    E[:, :3, :] = caps[:, :6].reshape(NUM_JOINTS, 2, 3).transpose(0, 2, 1)
    Gj = np.ascontiguousarray(G.reshape(n, NUM_JOINTS, 4, 4).transpose(1, 0, 2, 3))
    out = np.matmul(Gj.reshape(NUM_JOINTS, n * 4, 4), E).reshape(NUM_JOINTS, n, 4, 2)
    seg = np.ascontiguousarray(out[:, :, :3, :].transpose(1, 0, 3, 2))
    return seg.reshape(batch + (NUM_JOINTS, 2, 3)), caps[:, 6].astype(G.dtype, copy=False)


# ----------------------------------------------------------------------- distance: fast
def _radii(rad, batch: tuple, n: int, dt) -> np.ndarray:
    r = np.asarray(rad, dtype=dt)
    if r.shape[-1:] != (n,):
        raise ValueError(f"radii must be (N,) or (..., N) with N = {n}, got {r.shape}")
    return np.broadcast_to(r, batch + (n,))


def _check_segments(name: str, seg) -> np.ndarray:
    s = np.asarray(seg)
    if s.ndim < 3 or s.shape[-2:] != (2, 3):
        raise ValueError(f"{name} must be (..., N, 2, 3) segments, got {s.shape}")
    return s


def capsule_distance_matrix(seg_a, rad_a, seg_b, rad_b, dtype=None, chunk: int = 64) -> np.ndarray:
    """D (..., Na, Nb): segment distance minus radii; negative means overlap.

    seg_*: (..., N, 2, 3) world segments (from `pose_capsules`); rad_*: (N,) or (..., N).
    Leading batch shapes broadcast; inputs must be finite (not checked, for speed). dtype:
    result dtype and that of the elementwise step (default: the inputs'; float32 is ~1.5x
    faster, see the module docstring for its error). chunk: body pairs per block.
    Robust for parallel, crossing, touching and zero-length segments.
    """
    sa, sb = _check_segments("seg_a", seg_a), _check_segments("seg_b", seg_b)
    dt = np.dtype(dtype) if dtype is not None else np.result_type(sa, sb, np.float32)
    na, nb = sa.shape[-3], sb.shape[-3]
    batch = np.broadcast_shapes(
        sa.shape[:-3], sb.shape[:-3], np.shape(rad_a)[:-1], np.shape(rad_b)[:-1]
    )
    sa = np.broadcast_to(sa, batch + sa.shape[-3:]).reshape(-1, na, 2, 3)
    sb = np.broadcast_to(sb, batch + sb.shape[-3:]).reshape(-1, nb, 2, 3)
    ra = np.ascontiguousarray(_radii(rad_a, batch, na, dt).reshape(-1, na))
    rb = np.ascontiguousarray(_radii(rad_b, batch, nb, dt).reshape(-1, nb))
    n = sa.shape[0]
    out = np.empty((n, na, nb), dtype=dt)
    k = max(1, int(chunk))
    work = _Work(min(k, n), na, nb, dt)
    for s in range(0, n, k):
        e = min(s + k, n)
        _distance_block(sa[s:e], ra[s:e], sb[s:e], rb[s:e], out[s:e], work)
    return out.reshape(batch + (na, nb))


class _Work:
    """Preallocated buffers for one block, so the inner loop makes no temporaries.

    U (4, n, na, 9) holds, per block q in (b, c, f, rr), the A-side coefficients of capsule
    i against the B-side features V (n, 9, nb) = [d2 (3), p2 (3), 1, d2.p2, |p2|^2] of
    capsule j; M = U @ V (4, n, na, nb) then holds each quantity as one contiguous array.
    U, V and M are float64 whatever the result dtype: the expanded dot products cancel, and
    only their float64 results are precise enough to round to float32."""

    def __init__(self, n: int, na: int, nb: int, dt):
        self.n = n
        self.U = np.zeros((4, n, na, 9))
        self.U[2, :, :, 7] = -1.0  # f = p1.d2 - d2.p2
        self.U[3, :, :, 8] = 1.0  # rr = |p1|^2 - 2 p1.p2 + |p2|^2
        self.V = np.zeros((n, 9, nb))
        self.V[:, 6, :] = 1.0
        self.M = np.empty((4, n, na, nb))
        self.blocks = self.M if dt == np.float64 else np.empty((4, n, na, nb), dt)
        self.bufs = [np.empty((n, na, nb), dt) for _ in range(6)]


def _distance_block(sa, ra, sb, rb, out, w: _Work) -> None:
    """One block of body pairs: sa (n, na, 2, 3), ra (n, na), sb, rb likewise -> out (n, na, nb)."""
    n, na, nb = sa.shape[0], sa.shape[1], sb.shape[1]
    dt = out.dtype
    if n != w.n:
        w = _Work(n, na, nb, dt)
    # 1. Centre both bodies on one point near both (the mean of their first capsules' starts).
    o = 0.5 * (sa[:, :1, 0] + sb[:, :1, 0])
    p1 = sa[:, :, 0] - o
    d1 = sa[:, :, 1] - sa[:, :, 0]
    p2 = sb[:, :, 0] - o
    d2 = sb[:, :, 1] - sb[:, :, 0]
    # 2. One matmul gathers b = d1.d2, c = d1.(p1-p2), f = d2.(p1-p2), rr = |p1-p2|^2.
    U, V = w.U, w.V
    U[0, :, :, 0:3] = d1
    U[1, :, :, 3:6] = -d1
    U[1, :, :, 6] = np.einsum("nik,nik->ni", d1, p1)
    U[2, :, :, 0:3] = p1
    U[3, :, :, 3:6] = -2.0 * p1
    U[3, :, :, 6] = np.einsum("nik,nik->ni", p1, p1)
    V[:, 0:3] = np.swapaxes(d2, 1, 2)
    V[:, 3:6] = np.swapaxes(p2, 1, 2)
    V[:, 7] = np.einsum("nik,nik->ni", d2, p2)
    V[:, 8] = np.einsum("nik,nik->ni", p2, p2)
    np.matmul(U, V, out=w.M)
    if w.blocks is not w.M:
        np.copyto(w.blocks, w.M)  # the cast to float32
    b, c, f, rr = w.blocks
    a = np.einsum("nik,nik->ni", d1, d1).astype(dt)[:, :, None]
    e = np.einsum("nik,nik->ni", d2, d2).astype(dt)[:, None, :]
    tiny, zero, one = dt.type(_EPS), dt.type(0.0), dt.type(1.0)
    inv_a = 1.0 / np.maximum(a, tiny)
    inv_e = 1.0 / np.maximum(e, tiny)
    x, y, s, t, u, den = w.bufs
    mul, sub, mx, mn = np.multiply, np.subtract, np.maximum, np.minimum
    # 3. s on the infinite lines, clamped. Parallel segments (den ~ 0) may take any s in
    #    [0, 1]: the two steps below then still reach the closest pair.
    mul(b, b, out=den)
    sub(mul(a, e, out=x), den, out=den)
    mx(den, dt.type(1e-30), out=den)
    mul(b, f, out=s)
    s -= mul(c, e, out=x)
    s /= den
    mn(mx(s, zero, out=s), one, out=s)
    # 4. t closest to s's point, clamped; then s closest to t's point, clamped
    mul(b, s, out=t)
    t += f
    t *= inv_e
    mn(mx(t, zero, out=t), one, out=t)
    mul(b, t, out=s)
    s -= c
    s *= inv_a
    mn(mx(s, zero, out=s), one, out=s)
    # 5. |p1 + s d1 - p2 - t d2|^2 = rr + s (a s + 2 (c - t b)) + t (e t - 2 f)
    mul(t, b, out=x)
    sub(c, x, out=x)
    mul(a, s, out=u)
    u += x
    u += x
    u *= s
    mul(e, t, out=y)
    y -= f
    y -= f
    y *= t
    u += y
    u += rr
    mx(u, zero, out=u)
    np.sqrt(u, out=u)
    u -= ra[:, :, None]
    sub(u, rb[:, None, :], out=out)


# ---------------------------------------------------------------------- distance: plain
def capsule_distance_plain(seg_a, rad_a, seg_b, rad_b) -> np.ndarray:
    """Plain vectorized twin of `capsule_distance_matrix` (float64, explicit closest points,
    Ericson's branches as `np.where`); the bench baseline. Shapes as there."""
    sa, sb = np.asarray(seg_a, np.float64), np.asarray(seg_b, np.float64)
    p1, q1 = sa[..., :, None, 0, :], sa[..., :, None, 1, :]
    p2, q2 = sb[..., None, :, 0, :], sb[..., None, :, 1, :]
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.sum(d1 * d1, -1)
    e = np.sum(d2 * d2, -1)
    b = np.sum(d1 * d2, -1)
    c = np.sum(d1 * r, -1)
    f = np.sum(d2 * r, -1)
    # Ericson 5.1.9, branch by branch: both, one or neither segment degenerate
    pa, pe = a > _EPS, e > _EPS
    sa_ = np.where(pa, a, 1.0)
    se_ = np.where(pe, e, 1.0)
    den = a * e - b * b
    s = np.where(den > _EPS, np.clip((b * f - c * e) / np.where(den > _EPS, den, 1.0), 0, 1), 0.0)
    t = (b * s + f) / se_
    s = np.where(t < 0, np.clip(-c / sa_, 0, 1), np.where(t > 1, np.clip((b - c) / sa_, 0, 1), s))
    t = np.clip(t, 0, 1)
    # one degenerate segment: the other's closest point to it; both: their start points
    s = np.where(pa & ~pe, np.clip(-c / sa_, 0, 1), s)
    t = np.where(pa & ~pe, 0.0, t)
    t = np.where(~pa & pe, np.clip(f / se_, 0, 1), t)
    s = np.where(~pa, 0.0, s)
    t = np.where(~pa & ~pe, 0.0, t)
    diff = r + s[..., None] * d1 - t[..., None] * d2
    dist = np.sqrt(np.sum(diff * diff, -1))
    return dist - np.asarray(rad_a)[..., :, None] - np.asarray(rad_b)[..., None, :]


# ------------------------------------------------------------------ distance: reference
def capsule_distance_reference(seg_a, rad_a, seg_b, rad_b, spacing: float = 2e-4) -> np.ndarray:
    """Slow reference (Na, Nb): dense samples (every `spacing` m) on both axes, the nearest
    sample pair, minus radii. Its error is at most `spacing` / sqrt(2) above the truth."""
    sa, sb = np.asarray(seg_a, np.float64), np.asarray(seg_b, np.float64)
    ra, rb = np.broadcast_to(rad_a, sa.shape[:1]), np.broadcast_to(rad_b, sb.shape[:1])

    def samples(s):
        n = max(2, int(np.ceil(np.linalg.norm(s[1] - s[0]) / spacing)) + 1)
        u = np.linspace(0.0, 1.0, n)[:, None]
        return s[0] + u * (s[1] - s[0])

    out = np.empty((len(sa), len(sb)))
    for i in range(len(sa)):
        pa = samples(sa[i])
        for j in range(len(sb)):
            pb = samples(sb[j])
            best = np.inf
            for k in range(0, len(pa), 256):
                d2 = ((pa[k : k + 256, None, :] - pb[None]) ** 2).sum(-1)
                best = min(best, float(d2.min()))
            out[i, j] = np.sqrt(best) - ra[i] - rb[j]
    return out


def capsule_point_distance(points, seg, rad) -> np.ndarray:
    """(..., P, N) distance of points (..., P, 3) to the capsule surfaces seg (..., N, 2, 3)."""
    p = np.asarray(points)[..., :, None, :]
    s = np.asarray(seg)
    a, ab = s[..., None, :, 0, :], (s[..., 1, :] - s[..., 0, :])[..., None, :, :]
    t = np.clip(np.sum((p - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), _EPS), 0.0, 1.0)
    diff = p - a - t[..., None] * ab
    return np.sqrt(np.sum(diff * diff, -1)) - np.asarray(rad)[..., None, :]


# ------------------------------------------------------------------------- tolerance
def capsule_tolerance(distances, quantile: float = 5.0) -> np.ndarray:
    """D_T (24, 24): per capsule pair, the value below which `quantile`% of real distances fall.

    distances: (N, 24, 24) D matrices of collision-free training pairs (the paper's "95th
    percentile" of penetration). D_T is clipped to <= 0: a pair that real data never brings
    into overlap gets tolerance 0, so CapFix never penalises a positive clearance. The loss is
    ``|| min(D - D_T, 0) ||`` (paper eq. 5).
    """
    d = np.asarray(distances, dtype=np.float64)
    if d.ndim != 3 or d.shape[1:] != (NUM_JOINTS, NUM_JOINTS):
        raise ValueError(f"distances must be (N, 24, 24), got {d.shape}")
    if len(d) == 0:
        raise ValueError("capsule_tolerance needs at least one pair")
    if not np.all(np.isfinite(d)):
        raise ValueError("distances contain NaN or inf")
    if not 0.0 <= quantile <= 100.0:
        raise ValueError(f"quantile is a percentage in [0, 100], got {quantile}")
    return np.minimum(np.percentile(d, quantile, axis=0), 0.0)


# ------------------------------------------------------------------------- pictures
def capsule_mesh(a, b, r: float, n: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A closed triangle mesh of the capsule [a, b] with radius r: (V, 3), (F, 3), outward."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    L = float(np.linalg.norm(axis))
    w = axis / L if L > 1e-12 else np.array([0.0, 1.0, 0.0])
    tmp = np.array([1.0, 0.0, 0.0]) if abs(w[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(w, tmp)
    u /= np.linalg.norm(u)
    v = np.cross(w, u)
    m = n // 2  # latitude steps per hemisphere
    rings = []
    for half, base in ((0, a), (1, b)):
        for i in range(m + 1):
            phi = -0.5 * np.pi + 0.5 * np.pi * i / m if half == 0 else 0.5 * np.pi * i / m
            rings.append((base, phi))
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    verts = []
    for base, phi in rings:
        ring = base + r * (
            np.cos(phi) * (np.cos(th)[:, None] * u + np.sin(th)[:, None] * v) + np.sin(phi) * w
        )
        verts.append(ring)
    V = np.concatenate(verts)
    F = []
    for i in range(len(rings) - 1):
        for j in range(n):
            p, q = i * n + j, i * n + (j + 1) % n
            F += [(p, q, q + n), (p, q + n, p + n)]
    return V, np.asarray(F, dtype=np.int64)


def capsule_meshes(seg, rad, n: int = 24, color=(0.85, 0.55, 0.25, 1.0)) -> list[dict]:
    """Render-ready meshes (dicts for gnochi_core.render) of posed capsules seg (N, 2, 3)."""
    out = []
    for i, (s, r) in enumerate(zip(np.asarray(seg), np.asarray(rad), strict=True)):
        V, F = capsule_mesh(s[0], s[1], float(r), n)
        out.append({"vertices": V, "faces": F, "color": color, "name": f"capsule_{i}"})
    return out
