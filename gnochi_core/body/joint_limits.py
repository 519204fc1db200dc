"""Per-joint rotation limits for SMPL's 24 joints, from the shipped table
``gnochi_core/body/joint_limits.json`` (format ``gnochi-joint-limits/1``).

Each parent-local rotation is split into a *twist* about the joint's twist axis (the local
axis nearest its bone: x for arms, y for legs and spine, z for the feet) and a *swing* about
an axis perpendicular to it (the swing-twist decomposition, R = R_swing @ R_twist). A joint's
limits are a box on its three "limit components": the swing vector (axis * angle, which has
no twist-axis component) with the twist angle written on the twist axis. For small rotations
the components equal the axis-angle components, so the table reads like axis-angle bounds.

- `load_joint_limits(path=None) -> JointLimits` (cached; lo/hi in radians)
- `limit_components(axis_angle, twist_axis)` / `from_limit_components(c, twist_axis)`: numpy
- `project_to_limits(axis_angle, limits=None)`: clamp each joint into its box (numpy)
- `limit_violation(axis_angle, limits=None)`: (..., 24) radians outside the box
- `limit_penalty_torch(axis_angle, limits)`: differentiable, 0 inside the box
- `project_to_limits_torch(axis_angle, limits)`: the torch twin of `project_to_limits`

Every function takes ``axis_angle (..., 24, 3)`` radians, parent-local, any leading batch.
The pelvis (joint 0, the global orientation) is unlimited. numpy only at import; torch is
imported inside the torch functions.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gnochi_core.body.rotations import axis_angle_to_quat, quat_to_axis_angle
from gnochi_core.body.skeleton import JOINT_NAMES, NUM_JOINTS
from gnochi_core.util.files import read_versioned

__all__ = [
    "LIMITS_FORMAT",
    "JointLimits",
    "load_joint_limits",
    "default_limits_path",
    "limit_components",
    "from_limit_components",
    "project_to_limits",
    "limit_violation",
    "within_limits",
    "limit_penalty_torch",
    "project_to_limits_torch",
    "limit_components_torch",
]

LIMITS_FORMAT = "gnochi-joint-limits/1"
_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class JointLimits:
    """lo, hi: (24, 3) radians, bounds on the limit components (see the module docstring);
    unlimited joints hold -inf / +inf. twist_axis: (24,) int in {0, 1, 2}. limited: (24,) bool.
    """

    lo: np.ndarray
    hi: np.ndarray
    twist_axis: np.ndarray
    limited: np.ndarray
    source: str = ""

    def __post_init__(self):
        for name in ("lo", "hi"):
            a = getattr(self, name)
            if a.shape != (NUM_JOINTS, 3):
                raise ValueError(f"joint limits {name} must be (24, 3), got {a.shape}")
        if np.any(self.lo > self.hi):
            j = int(np.argwhere(self.lo > self.hi)[0, 0])
            raise ValueError(
                f"joint limits for {JOINT_NAMES[j]}: a lower bound exceeds its upper bound"
            )
        for a in (self.lo, self.hi, self.twist_axis, self.limited):
            a.flags.writeable = False

    def contains_rest(self) -> bool:
        """Whether the T-pose (all zeros) lies inside every box."""
        return bool(np.all(self.lo <= 0) and np.all(self.hi >= 0))


def default_limits_path() -> Path:
    return Path(__file__).resolve().parent / "joint_limits.json"


def load_joint_limits(path: str | Path | None = None) -> JointLimits:
    """Read a ``gnochi-joint-limits/1`` table (default: the shipped one). Cached per path."""
    p = Path(path) if path is not None else default_limits_path()
    if not p.is_file():
        raise FileNotFoundError(f"joint limits table not found: {p}")
    return _load_cached(str(p.resolve()), p.stat().st_mtime_ns)


@functools.lru_cache(maxsize=4)
def _load_cached(path: str, mtime_ns: int) -> JointLimits:
    del mtime_ns  # part of the cache key only
    obj = read_versioned(path, LIMITS_FORMAT, "joint limits table")
    unit = obj.get("unit", "deg")
    if unit not in ("deg", "rad"):
        raise ValueError(f"{path}: unit must be 'deg' or 'rad', got {unit!r}")
    scale = np.pi / 180.0 if unit == "deg" else 1.0
    joints = obj.get("joints")
    if not isinstance(joints, dict):
        raise ValueError(f"{path}: 'joints' must map SMPL joint names to limits")
    unknown = sorted(set(joints) - set(JOINT_NAMES))
    if unknown:
        raise ValueError(f"{path}: unknown joints {unknown}")
    lo = np.full((NUM_JOINTS, 3), -np.inf)
    hi = np.full((NUM_JOINTS, 3), np.inf)
    axis = np.zeros(NUM_JOINTS, dtype=np.int64)
    limited = np.zeros(NUM_JOINTS, dtype=bool)
    for j, name in enumerate(JOINT_NAMES):
        if name not in joints:
            raise ValueError(f"{path}: joint {name!r} is missing (use null for unlimited)")
        e = joints[name]
        if e is None:
            continue
        if e.get("twist_axis") not in _AXES:
            raise ValueError(f"{path}: {name}.twist_axis must be 'x', 'y' or 'z'")
        axis[j] = _AXES[e["twist_axis"]]
        for k, c in enumerate("xyz"):
            b = e.get(c)
            if not (isinstance(b, list) and len(b) == 2):
                raise ValueError(f"{path}: {name}.{c} must be [lo, hi]")
            lo[j, k], hi[j, k] = float(b[0]) * scale, float(b[1]) * scale
        limited[j] = True
    return JointLimits(lo, hi, axis, limited, source=path)


# ------------------------------------------------------------------------------- numpy
def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of XYZW quaternions (..., 4)."""
    av, aw = a[..., :3], a[..., 3:]
    bv, bw = b[..., :3], b[..., 3:]
    v = aw * bv + bw * av + np.cross(av, bv)
    w = aw * bw - np.sum(av * bv, axis=-1, keepdims=True)
    return np.concatenate([v, w], axis=-1)


def _axis_onehot(twist_axis, shape_joints: int) -> np.ndarray:
    ax = np.broadcast_to(np.asarray(twist_axis, dtype=np.int64), (shape_joints,))
    return np.eye(3)[ax]  # (J, 3)


def limit_components(axis_angle, twist_axis) -> np.ndarray:
    """(..., J, 3) axis-angle -> (..., J, 3) limit components: the swing vector, with the twist
    angle (radians, in [-pi, pi]) on the twist axis. twist_axis: (J,) ints or one int."""
    aa = np.asarray(axis_angle, dtype=np.float64)
    e = _axis_onehot(twist_axis, aa.shape[-2])
    q = axis_angle_to_quat(aa)  # canonical w >= 0
    vk = np.sum(q[..., :3] * e, axis=-1)
    w = q[..., 3]
    twist = 2.0 * np.arctan2(vk, w)
    n = np.sqrt(vk * vk + w * w)
    n = np.where(n < 1e-12, 1.0, n)
    qt = np.concatenate([(vk / n)[..., None] * e, (w / n)[..., None]], axis=-1)
    qt_conj = qt * np.array([-1.0, -1.0, -1.0, 1.0])
    swing = quat_to_axis_angle(_qmul(q, qt_conj))
    swing = swing - np.sum(swing * e, axis=-1, keepdims=True) * e  # exactly perpendicular
    return swing + twist[..., None] * e


def from_limit_components(components, twist_axis) -> np.ndarray:
    """The inverse of `limit_components`: R = R_swing @ R_twist, returned as axis-angle."""
    c = np.asarray(components, dtype=np.float64)
    e = _axis_onehot(twist_axis, c.shape[-2])
    twist = np.sum(c * e, axis=-1, keepdims=True)
    swing = c - twist * e
    q = _qmul(axis_angle_to_quat(swing), axis_angle_to_quat(twist * e))
    return quat_to_axis_angle(q)


def widened_limits(limits: JointLimits, aa0: np.ndarray) -> JointLimits:
    """The limits widened, per component, to include the pose aa0 (24, 3): a joint already
    outside its box may stay where it is, but goes no further out."""
    c0 = limit_components(aa0, limits.twist_axis)
    lo = np.where(limits.limited[:, None], np.minimum(limits.lo, c0), limits.lo)
    hi = np.where(limits.limited[:, None], np.maximum(limits.hi, c0), limits.hi)
    return JointLimits(lo, hi, np.array(limits.twist_axis), np.array(limits.limited))


def project_to_limits(axis_angle, limits: JointLimits | None = None) -> np.ndarray:
    """Clamp every limited joint's components into its box; axis_angle (..., 24, 3) radians.

    Joints already inside are returned unchanged (bit for bit); the pelvis is never changed.
    """
    lim = limits or load_joint_limits()
    aa = np.array(axis_angle, dtype=np.float64)
    if aa.shape[-2:] != (NUM_JOINTS, 3):
        raise ValueError(f"axis_angle: expected (..., 24, 3), got {aa.shape}")
    c = limit_components(aa, lim.twist_axis)
    clipped = np.clip(c, lim.lo, lim.hi)
    outside = np.any(clipped != c, axis=-1) & lim.limited
    if np.any(outside):
        fixed = from_limit_components(clipped, lim.twist_axis)
        aa = np.where(outside[..., None], fixed, aa)
    return aa


def limit_violation(axis_angle, limits: JointLimits | None = None) -> np.ndarray:
    """(..., 24) radians: the largest distance of any component outside its bound (0 inside)."""
    lim = limits or load_joint_limits()
    c = limit_components(np.asarray(axis_angle, dtype=np.float64), lim.twist_axis)
    over = np.maximum(c - lim.hi, 0.0) + np.maximum(lim.lo - c, 0.0)
    return np.where(lim.limited, over.max(-1), 0.0)


def within_limits(axis_angle, limits: JointLimits | None = None, tol: float = 1e-6) -> np.ndarray:
    """(...,) bool: every joint inside its box, up to `tol` radians."""
    return np.all(limit_violation(axis_angle, limits) <= tol, axis=-1)


# ------------------------------------------------------------------------------- torch
def _torch_consts(lim: JointLimits, like):
    import torch

    kw = {"dtype": like.dtype, "device": like.device}
    e = torch.as_tensor(np.eye(3)[lim.twist_axis], **kw)
    big = 1e3  # finite stand-ins for the unlimited pelvis keep the arithmetic NaN-free
    lo = torch.as_tensor(np.where(np.isfinite(lim.lo), lim.lo, -big), **kw)
    hi = torch.as_tensor(np.where(np.isfinite(lim.hi), lim.hi, big), **kw)
    limited = torch.as_tensor(np.array(lim.limited), device=like.device)
    return e, lo, hi, limited


def _qmul_t(a, b):
    import torch

    av, aw = a[..., :3], a[..., 3:]
    bv, bw = b[..., :3], b[..., 3:]
    v = aw * bv + bw * av + torch.linalg.cross(av, bv, dim=-1)
    w = aw * bw - (av * bv).sum(-1, keepdim=True)
    return torch.cat([v, w], -1)


def limit_components_torch(axis_angle, limits: JointLimits):
    """Torch twin of `limit_components` (differentiable; finite gradients at the rest pose)."""
    import torch

    from gnochi_core.body.rotations_torch import axis_angle_to_quat as aa2q
    from gnochi_core.body.rotations_torch import quat_to_axis_angle as q2aa

    e, _, _, _ = _torch_consts(limits, axis_angle)
    q = aa2q(axis_angle)
    vk = (q[..., :3] * e).sum(-1)
    w = q[..., 3]
    twist = 2.0 * torch.atan2(vk, w)
    n = torch.sqrt((vk * vk + w * w).clamp(min=1e-24))
    qt = torch.cat([(vk / n)[..., None] * e, (w / n)[..., None]], -1)
    sign = torch.tensor([-1.0, -1.0, -1.0, 1.0], dtype=q.dtype, device=q.device)
    swing = q2aa(_qmul_t(q, qt * sign))
    swing = swing - (swing * e).sum(-1, keepdim=True) * e
    return swing + twist[..., None] * e


def limit_penalty_torch(axis_angle, limits: JointLimits | None = None):
    """(...,) sum over joints of the squared distance (rad^2) of each component outside its
    bound; axis_angle (..., 24, 3) tensor. Zero (with zero gradient) inside the limits."""
    import torch

    lim = limits or load_joint_limits()
    _, lo, hi, limited = _torch_consts(lim, axis_angle)
    c = limit_components_torch(axis_angle, lim)
    over = torch.relu(c - hi) + torch.relu(lo - c)
    over = torch.where(limited[:, None], over, torch.zeros_like(over))
    return (over * over).sum((-1, -2))


def project_to_limits_torch(axis_angle, limits: JointLimits | None = None):
    """Torch twin of `project_to_limits` (not meant for gradients: use it under no_grad)."""
    import torch

    from gnochi_core.body.rotations_torch import axis_angle_to_quat as aa2q
    from gnochi_core.body.rotations_torch import quat_to_axis_angle as q2aa

    lim = limits or load_joint_limits()
    e, lo, hi, limited = _torch_consts(lim, axis_angle)
    c = limit_components_torch(axis_angle, lim)
    clipped = torch.maximum(torch.minimum(c, hi), lo)
    outside = (clipped != c).any(-1) & limited
    twist = (clipped * e).sum(-1, keepdim=True)
    swing = clipped - twist * e
    fixed = q2aa(_qmul_t(aa2q(swing), aa2q(twist * e)))
    return torch.where(outside[..., None], fixed, axis_angle)
