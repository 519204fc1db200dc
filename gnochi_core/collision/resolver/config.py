"""Settings and result of the SDF penalty resolver (see `resolver`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from gnochi_core.body.skeleton import JOINT_INDEX, NUM_JOINTS
from gnochi_core.collision.resolver.sdf import SDF_KINDS

__all__ = ["ResolverConfig", "ResolveResult", "default_joint_inertia"]


#: Extra rotational inertia (kg m²) per joint group, added to the kinetic metric.
_JOINT_INERTIA = {
    "pelvis": 2.0,
    "spine1": 6.0,
    "spine2": 6.0,
    "spine3": 6.0,
    "neck": 1.0,
    "head": 0.5,
    "left_hip": 4.0,
    "right_hip": 4.0,
    "left_knee": 3.0,
    "right_knee": 3.0,
    "left_ankle": 1.0,
    "right_ankle": 1.0,
    "left_foot": 0.3,
    "right_foot": 0.3,
    "left_collar": 0.3,
    "right_collar": 0.3,
    "left_shoulder": 0.1,
    "right_shoulder": 0.1,
    "left_elbow": 0.1,
    "right_elbow": 0.1,
    "left_wrist": 0.5,
    "right_wrist": 0.5,
    "left_hand": 0.5,
    "right_hand": 0.5,
}


def default_joint_inertia() -> tuple[float, ...]:
    """(24,) the default extra rotational inertia per joint (kg m²), SMPL order."""
    out = [0.0] * NUM_JOINTS
    for name, v in _JOINT_INERTIA.items():
        out[JOINT_INDEX[name]] = v
    return tuple(out)


@dataclass(frozen=True)
class ResolverConfig:
    """Resolver settings. Units: SI (N/m, kg, s, m, rad).

    Physics: stiffness k per penetrating vertex (N/m); mass (kg) of a body, spread over its
    vertices; time_step h (s); joint_inertia (24,) extra rotational inertia per joint
    (kg m²); clearance c (m), the gap a resolved vertex settles at; tolerance (m), the
    penetration depth below which a vertex counts as resolved.
    Solver: max_steps; newton_iters Gauss-Newton iterations per step; max_rotation /
    max_translation caps (rad, m) on any joint increment and on the root translation of one
    iteration (the step is scaled down as a whole); cg_tol, the CG's relative residual;
    normal_blend, the weight of the penetrating vertex's own inward normal in the push
    direction (0 = the closest-point normal alone); watch_band (m) beyond the clearance
    within which vertices are watched and held on the surface when a step would push them
    in; active_set_iters, re-solves per step that grow the active set that way.
    Queries: sdf "fast" (numpy grids), "rigid" (the same grids as rigid parts, no
    blend-zone walk: about 2x faster, cm off near bent joints; the dataset builder's choice,
    whose exact check decides what is kept), "exact" (libigl) or "auto" (fast when the grids exist
    for the body); band (m): capsule culling distance; cull: query only vertices near the
    other body (False queries every vertex: the bench baseline); max_queries: at most this
    many vertices per body and kind (other body, own parts) in one step, a shifting stride
    over the candidates, each weighted for those it stands for (0 = no cap); full_first:
    the first evaluation queries every candidate (exact "before" counts, a full first step).
    Self-intersection (fast SDF only): self_collision on/off; self_tolerance (m), the
    self-penetration depth still accepted (the grids blur thin folds); self_patience, steps
    without fewer self-penetrating vertices after which the resolve stops once the bodies
    are apart.
    """

    stiffness: float = 2.0e4
    mass: float = 70.0
    time_step: float = 1.0 / 30.0
    joint_inertia: tuple[float, ...] = field(default_factory=default_joint_inertia)
    clearance: float = 1.0e-3
    tolerance: float = 0.0
    max_steps: int = 40
    newton_iters: int = 1
    max_rotation: float = 0.25
    max_translation: float = 0.03
    band: float = 0.02
    sdf: str = "auto"
    self_collision: bool = True
    self_tolerance: float = 2.0e-3
    self_patience: int = 3
    cg_tol: float = 1e-6
    normal_blend: float = 1.0
    cull: bool = True
    watch_band: float = 3.0e-3
    max_queries: int = 600
    full_first: bool = False
    active_set_iters: int = 2

    def __post_init__(self):
        if self.sdf not in SDF_KINDS:
            raise ValueError(f"sdf must be one of {SDF_KINDS}, got {self.sdf!r}")
        for name in ("stiffness", "mass", "time_step", "max_rotation", "max_translation"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"ResolverConfig.{name} must be a positive number, got {v!r}")
        for name in ("clearance", "tolerance", "band", "self_tolerance", "watch_band"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"ResolverConfig.{name} must be >= 0, got {v!r}")
        if int(self.max_steps) < 0 or int(self.newton_iters) < 1 or int(self.active_set_iters) < 0:
            raise ValueError(
                "ResolverConfig: max_steps and active_set_iters must be >= 0, newton_iters >= 1"
            )
        ji = np.asarray(self.joint_inertia, dtype=np.float64)
        if ji.shape != (NUM_JOINTS,) or not np.all(np.isfinite(ji)) or np.any(ji < 0):
            raise ValueError("ResolverConfig.joint_inertia must be 24 finite values >= 0")


@dataclass
class ResolveResult:
    """Resolved poses (axis_angle (24, 3) radians parent-local, transl (3,) m) for a and b.

    steps: solver steps taken; converged: no vertex penetrates at the end; penetrating_before /
    _after: vertices of either body inside the other (by the back end; of the vertices
    queried, so a lower bound when ``max_queries`` capped that evaluation); max_depth_before /
    _after (m): the deepest of them; self_penetrating_before / _after: vertices inside a
    non-adjacent part of their own body (deeper than ``self_tolerance``); seconds: wall time;
    history: per step, those counts and the depth.
    """

    axis_angle_a: np.ndarray
    transl_a: np.ndarray
    axis_angle_b: np.ndarray
    transl_b: np.ndarray
    steps: int
    converged: bool
    penetrating_before: int
    penetrating_after: int
    max_depth_before: float
    max_depth_after: float
    self_penetrating_before: int
    self_penetrating_after: int
    seconds: float
    history: list = field(default_factory=list)

    def summary(self) -> dict:
        d = asdict(self)
        for k in ("axis_angle_a", "transl_a", "axis_angle_b", "transl_b"):
            d.pop(k)
        return d
