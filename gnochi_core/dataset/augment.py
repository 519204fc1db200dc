"""Close-contact augmentation of one base pair (GNOCHI paper 3.1-3.3).

One variant of a base pair goes through four stages:

1. **Per-joint noise** (3.1). For joint j with weights ``w = (w_x, w_y, w_z)`` and maximum
   angle ``alpha_M`` (the shipped table `augment_noise.json`)::

       r ~ U[-0.5, 0.5]^3,   v = (w_x r_x, w_y r_y, w_z r_z) / |(w_x r_x, w_y r_y, w_z r_z)|
       alpha = alpha_M * U[-1, 1],   noise_j = alpha * v          (axis-angle, radians)

   A joint whose weights are all zero (or whose alpha_M is 0) gets no noise.
   **Composition order:** ``R_new = R_joint @ R_noise``. The noise axis is expressed in the
   joint's own frame, the one that moves with the bone (at rest it is the SMPL frame: Y up,
   facing +Z, left = +X). The table's axes are anatomical and fixed to the bone, such as
   "twist about the arm's X" or "the knee hinge X", and in the joint's own frame they keep that
   meaning whatever the current pose. In the parent frame (``R_noise @ R_joint``) they would
   drift: after a 90° hip flexion, the parent's Y turns the thigh sideways instead of twisting it.
   For a joint already bent about its hinge, the two orders agree.
2. **Projection** onto plausible poses: the pose prior (``prior``, paper: VPoser) or the
   shipped joint limits (``limits``, used until prior weights exist). It applies to each
   person's body joints. The root (global orientation + translation) is the base pair's.
3. **Resolve** both bodies with the SDF penalty resolver (3.2). It is skipped when the
   exact check already finds no intersection (``inter_cm3 <= resolve_above_cm3``).
4. **Contact filter** (3.3): keep the pair when the exact check of the result has
   ``min_distance_m <= 0.01`` (contact) and ``inter_cm3 <= 1.0``.

Stages are plain callables (`Stages`) on `Pose` objects, so a test or a new solver plugs in
without touching this module. The defaults import their implementation lazily:
`check_contact` / `check_exact` -> `gnochi_core.collision.metrics.check` (the full `check_pair`, or
just its Inter and min distance), `resolve_penalty` ->
`gnochi_core.collision.resolver.solver.resolve_pair`, `project_limits` ->
`gnochi_core.body.joint_limits.project_to_limits`, `project_prior` ->
`gnochi_core.models.prior.project_pose`. All are module-level functions, so they pickle
by name into spawn workers and Ray tasks.

Randomness: every variant draws from its own generator,
``np.random.default_rng([seed, group_index, base_index, variant])`` (`item_rng`), so a
dataset does not depend on the number of workers or the order they run in.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gnochi_core.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from gnochi_core.body.skeleton import JOINT_NAMES, NUM_JOINTS
from gnochi_core.collision.metrics.check import CONTACT_M, in_contact
from gnochi_core.pose import Pose
from gnochi_core.util.arrays import cols_max, cols_min, in_box

__all__ = [
    "NOISE_FORMAT",
    "NOISE_TABLE_PATH",
    "NoiseTable",
    "load_noise_table",
    "sample_noise",
    "noise_axis_angle",
    "apply_noise",
    "perturb_pose",
    "item_rng",
    "Stages",
    "FilterConfig",
    "ItemResult",
    "augment_item",
    "is_apart",
    "check_exact",
    "check_contact",
    "screen_exact",
    "surface_gap_lower_bound",
    "resolve_penalty",
    "PenaltyResolve",
    "project_limits",
    "project_prior",
    "PROJECTIONS",
    "REJECT_REASONS",
]

NOISE_FORMAT = "gnochi-augment-noise/1"
NOISE_TABLE_PATH = Path(__file__).resolve().parent / "augment_noise.json"
#: Why a variant is not stored (keys of the build summary's "rejected").
REJECT_REASONS = (
    "no_contact",
    "intersecting",
    "self_intersecting",
    "projection_failed",
    "resolve_failed",
)


# ----------------------------------------------------------------------------- noise table
@dataclass(frozen=True, eq=False)
class NoiseTable:
    """Per-joint noise. weights: (24, 3) (w_x, w_y, w_z); max_angle: (24,) radians."""

    weights: np.ndarray
    max_angle: np.ndarray

    def __post_init__(self):
        w = np.array(self.weights, dtype=np.float64)
        a = np.array(self.max_angle, dtype=np.float64)
        if w.shape != (NUM_JOINTS, 3) or a.shape != (NUM_JOINTS,):
            raise ValueError(
                f"noise table: weights must be (24, 3) and max_angle (24,), got "
                f"{w.shape} and {a.shape}"
            )
        if (
            not (np.all(np.isfinite(w)) and np.all(np.isfinite(a)))
            or np.any(w < 0)
            or np.any(a < 0)
        ):
            raise ValueError("noise table: weights and angles must be finite and >= 0")
        w.flags.writeable = False
        a.flags.writeable = False
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "max_angle", a)

    @classmethod
    def from_dict(cls, obj: dict, source: str = "noise table") -> "NoiseTable":
        """Parse a ``gnochi-augment-noise/1`` dict; joints left out get no noise."""
        if obj.get("format") != NOISE_FORMAT:
            raise ValueError(f"{source}: format {obj.get('format')!r} is not {NOISE_FORMAT!r}")
        scale = {"degrees": math.pi / 180.0, "radians": 1.0}.get(obj.get("units", "degrees"))
        if scale is None:
            raise ValueError(
                f"{source}: units must be 'degrees' or 'radians', got {obj['units']!r}"
            )
        joints = obj.get("joints", {})
        unknown = sorted(set(joints) - set(JOINT_NAMES))
        if unknown:
            raise ValueError(
                f"{source}: unknown joints {unknown}; use SMPL names "
                f"({', '.join(JOINT_NAMES[:4])}, ...)"
            )
        w = np.zeros((NUM_JOINTS, 3))
        a = np.zeros(NUM_JOINTS)
        for j, name in enumerate(JOINT_NAMES):
            if name in joints:
                entry = joints[name]
                if len(entry.get("w", ())) != 3 or "max_deg" not in entry and "max" not in entry:
                    raise ValueError(
                        f'{source}: joint {name!r} needs "w": [wx, wy, wz] and "max_deg"'
                    )
                w[j] = entry["w"]
                a[j] = float(entry.get("max_deg", entry.get("max"))) * scale
        return cls(w, a)

    def to_dict(self) -> dict:
        return {
            "format": NOISE_FORMAT,
            "units": "degrees",
            "joints": {
                n: {
                    "w": [float(x) for x in self.weights[j]],
                    "max_deg": round(float(np.degrees(self.max_angle[j])), 9),
                }
                for j, n in enumerate(JOINT_NAMES)
            },
        }

    def scaled(self, factor: float) -> "NoiseTable":
        """The same axes with every maximum angle times `factor` (a preset's noise scale)."""
        if not (factor >= 0 and math.isfinite(factor)):
            raise ValueError(f"noise scale must be a finite number >= 0, got {factor!r}")
        return NoiseTable(self.weights, self.max_angle * factor)


def load_noise_table(path: str | Path | None = None) -> NoiseTable:
    """The shipped table (None) or a user's ``gnochi-augment-noise/1`` JSON file."""
    from gnochi_core.util.files import read_json

    path = NOISE_TABLE_PATH if path is None else Path(path)
    obj = read_json(path, "noise table")
    return NoiseTable.from_dict(obj, source=str(path))


# ---------------------------------------------------------------------------------- noise
def sample_noise(rng: np.random.Generator, table: NoiseTable, batch: tuple = ()):
    """Draw per-joint noise. Returns (axes (*batch, 24, 3) unit or zero, angles (*batch, 24)
    signed radians, alpha_M * U[-1, 1]). Draw order: r (batch, 24, 3), then w_alpha (batch, 24)."""
    batch = tuple(batch)
    r = rng.uniform(-0.5, 0.5, size=batch + (NUM_JOINTS, 3))
    w_alpha = rng.uniform(-1.0, 1.0, size=batch + (NUM_JOINTS,))
    v = table.weights * r
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    axes = np.divide(v, norm, out=np.zeros_like(v), where=norm > 0)
    angles = np.where(norm[..., 0] > 0, table.max_angle * w_alpha, 0.0)
    return axes, angles


def noise_axis_angle(rng: np.random.Generator, table: NoiseTable, batch: tuple = ()) -> np.ndarray:
    """(*batch, 24, 3) noise rotations alpha * v (axis-angle, radians, joint frame)."""
    axes, angles = sample_noise(rng, table, batch)
    return axes * angles[..., None]


def apply_noise(axis_angle, noise) -> np.ndarray:
    """Compose noise with a pose: R_new = R_joint @ R_noise per joint.

    axis_angle, noise: (..., 24, 3) radians, parent-local; returns (..., 24, 3). Joints with
    zero noise are returned bit for bit.
    """
    aa = np.asarray(axis_angle, dtype=np.float64)
    nz = np.asarray(noise, dtype=np.float64)
    out = matrix_to_axis_angle(axis_angle_to_matrix(aa) @ axis_angle_to_matrix(nz))
    still = np.all(nz == 0, axis=-1, keepdims=True)
    return np.where(still, aa, out)


def perturb_pose(axis_angle, rng: np.random.Generator, table: NoiseTable) -> np.ndarray:
    """(..., 24, 3) -> the same pose with the table's noise composed on every joint."""
    aa = np.asarray(axis_angle, dtype=np.float64)
    return apply_noise(aa, noise_axis_angle(rng, table, aa.shape[:-2]))


def item_rng(seed: int, group_index: int, base_index: int, variant: int) -> np.random.Generator:
    """The generator of one variant: independent of worker count and order."""
    return np.random.default_rng([int(seed), int(group_index), int(base_index), int(variant)])


# --------------------------------------------------------------------------- default stages
_CHECKERS: dict = {}


def _checker(body):
    """The body's `collision.metrics.PairChecker` (main skin, capsules), built once per body."""
    from gnochi_core.collision.metrics.check import PairChecker

    c = _CHECKERS.get(id(body))
    if c is None or c.body is not body:
        if len(_CHECKERS) > 4:
            _CHECKERS.clear()
        c = _CHECKERS[id(body)] = PairChecker(body)
        c.skin_vertices = np.unique(c.faces)
    return c


def check_exact(body, a: Pose, b: Pose) -> dict:
    """The full exact check, `collision.metrics.check_pair` (with IoU and self-intersection)."""
    return _checker(body)(a, b)


def check_contact(body, a: Pose, b: Pose, screened: dict | None = None) -> dict:
    """The part of `check_exact` that the contact filter and the shards need, with the same
    definitions (the main skin, the 5 mm lattice, min distance <= 0 when Inter > 0):
    {"inter_cm3", "min_distance_m", "contact"}. It skips IoU and self-intersection.
    screened: `screen_exact`'s answer for these very poses; its exact Inter is reused."""
    from gnochi_core.collision.metrics.distance import min_surface_distance
    from gnochi_core.collision.metrics.volume import intersection_volume

    c = _checker(body)
    V, _ = c.pose(a, b)
    if screened is not None:
        inter = float(screened["inter_cm3"])
    else:
        inter = float(intersection_volume(V[0], c.faces, V[1], c.faces, c.voxel)) * 1e6
    dmin = float(min_surface_distance(V[0], c.faces, V[1], c.faces))
    if inter > 0:
        dmin = min(dmin, 0.0)
    return {"inter_cm3": inter, "min_distance_m": dmin, "contact": in_contact(dmin, inter)}


check_contact.reuses_screen = True  # augment_item passes it the screen of the same poses


def surface_gap_lower_bound(va, vb, faces, within: float, used=None) -> float:
    """A lower bound on the surface-to-surface distance of two meshes, exact enough to decide
    whether it exceeds `within` (m): 0 when some vertex pair is within `within`; else the
    smallest ``|u - w| - r_u - r_w`` over vertex pairs (r = `volume.longest_edge_at`), capped just
    above `within` (all that is needed, and all that the pairs beyond reach prove).
    used: the vertex indices that `faces` uses (None: all of them)."""
    from scipy.spatial import cKDTree

    from gnochi_core.collision.metrics.distance import longest_edge_at

    used = np.arange(len(va)) if used is None else np.asarray(used)
    ra, rb = longest_edge_at(va, faces), longest_edge_at(vb, faces)
    reach = within + ra.max() + rb.max()
    pa, pb = va[used], vb[used]
    ia = used[in_box(pa, cols_min(pb) - reach, cols_max(pb) + reach)]
    ib = used[in_box(pb, cols_min(pa) - reach, cols_max(pa) + reach)]
    beyond = float(np.nextafter(within, np.inf))  # what a pair farther than `reach` proves
    if len(ia) == 0 or len(ib) == 0:
        return beyond
    ta, tb = cKDTree(va[ia]), cKDTree(vb[ib])
    d, _ = tb.query(va[ia], k=1, distance_upper_bound=within)
    if np.any(np.isfinite(d)):
        return 0.0
    m = ta.sparse_distance_matrix(tb, reach, output_type="coo_matrix")
    if m.nnz == 0:
        return beyond
    return float(np.clip(np.min(m.data - ra[ia[m.row]] - rb[ib[m.col]]), 0.0, beyond))


def screen_exact(body, a: Pose, b: Pose, within: float = CONTACT_M) -> dict:
    """The cheap first look at a pair, on the same main skin as the exact check:
    {"inter_cm3" (the exact lattice volume), "gap_lower_m" (`surface_gap_lower_bound`, 0 when
    intersecting)}."""
    from gnochi_core.collision.metrics.volume import intersection_volume

    c = _checker(body)
    V, _ = c.pose(a, b)
    inter = float(intersection_volume(V[0], c.faces, V[1], c.faces, c.voxel) * 1e6)
    if inter > 0:
        return {"inter_cm3": inter, "gap_lower_m": 0.0}
    return {
        "inter_cm3": inter,
        "gap_lower_m": surface_gap_lower_bound(V[0], V[1], c.faces, within, c.skin_vertices),
    }


def resolve_penalty(body, a: Pose, b: Pose, **options):
    """The SDF penalty resolver on both bodies: (a', b', info). options: `ResolverConfig`
    fields (e.g. ``max_steps=20``); none = the resolver's defaults."""
    from gnochi_core.collision.resolver.solver import resolve_poses

    r = resolve_poses(body, a.axis_angle, a.transl, b.axis_angle, b.transl, **options)
    info = {k: v for k, v in r.summary().items() if k != "history"}
    return Pose(r.axis_angle_a, r.transl_a, a.body), Pose(r.axis_angle_b, r.transl_b, b.body), info


@dataclass(frozen=True)
class PenaltyResolve:
    """`resolve_penalty` with fixed resolver options, as a picklable stage.
    options: ((name, value), ...) `ResolverConfig` overrides."""

    options: tuple = ()

    def __call__(self, body, a: Pose, b: Pose):
        return resolve_penalty(body, a, b, **dict(self.options))


def project_limits(axis_angle: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
    """(24, 3) -> (24, 3) clamped to the shipped joint-limit table, widened to contain the
    base pair's pose `base` (24, 3) when given: noise never clamps a captured joint (a real
    pose's elbow outside the table's box) back further than the capture itself."""
    from gnochi_core.body.joint_limits import load_joint_limits, project_to_limits, widened_limits

    lim = load_joint_limits()
    return project_to_limits(axis_angle, lim if base is None else widened_limits(lim, base))


def project_prior(axis_angle: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
    """(24, 3) -> (24, 3) through the pose prior's encode/decode (paper: VPoser); `base` is
    not used."""
    from gnochi_core.models.prior import project_pose

    return project_pose(axis_angle)


#: `--projection` choices -> the projection stage ("none" keeps the noisy pose).
PROJECTIONS: dict[str, Callable | None] = {
    "limits": project_limits,
    "prior": project_prior,
    "none": None,
}


# ---------------------------------------------------------------------------- the pipeline
#: Errors a stage may raise on a hopeless input: the variant is rejected, the build goes on.
_STAGE_ERRORS = (ValueError, RuntimeError, FloatingPointError, np.linalg.LinAlgError)


@dataclass(frozen=True)
class Stages:
    """The pipeline's pluggable stages (module-level callables, so they pickle by name).

    project(axis_angle (24, 3)) -> (24, 3), or None to skip;
    resolve(body, a: Pose, b: Pose) -> (a', b', info dict), or None to skip;
    check(body, a: Pose, b: Pose) -> {"inter_cm3", "min_distance_m", ...}: the exact check
    that decides what is stored;
    screen(body, a: Pose, b: Pose) -> {"inter_cm3", "gap_lower_m"}: a cheaper first look
    (None: use `check`). Its exact Inter decides whether to resolve; a pair that needs no
    resolve and whose gap lower bound exceeds the contact distance is rejected without the
    full check.
    """

    check: Callable = check_contact
    resolve: Callable | None = resolve_penalty
    project: Callable | None = project_limits
    screen: Callable | None = screen_exact


@dataclass(frozen=True)
class FilterConfig:
    """The contact filter (paper 3.3) and when to run the resolver."""

    max_min_distance_m: float = CONTACT_M
    max_inter_cm3: float = 1.0
    max_self_inter_cm3: float | None = None
    resolve_above_cm3: float = 0.0

    def reason(self, check: dict) -> str | None:
        """None when a checked pair passes, else its rejection reason."""
        inter = float(check["inter_cm3"])
        if not math.isfinite(inter) or inter > self.max_inter_cm3:
            return "intersecting"
        if not (inter > 0 or float(check["min_distance_m"]) <= self.max_min_distance_m):
            return "no_contact"
        if self.max_self_inter_cm3 is not None:
            if float(check.get("self_inter_cm3", 0.0)) > self.max_self_inter_cm3:
                return "self_intersecting"
        return None


@dataclass
class ItemResult:
    """One variant after the pipeline. `a`, `b` are None when it was rejected."""

    a: Pose | None
    b: Pose | None
    reason: str | None
    inter_before: float = float("nan")
    inter_after: float = float("nan")
    min_distance_m: float = float("nan")
    resolved: bool = False
    contact: bool = False  # in contact after resolve (before the Inter part of the filter)
    info: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)

    @property
    def kept(self) -> bool:
        return self.reason is None


def is_apart(check: dict, distance: float) -> bool:
    """Whether a screen (or check) shows the pair farther apart than `distance`, not touching."""
    if float(check["inter_cm3"]) > 0:
        return False
    if "gap_lower_m" in check:
        return float(check["gap_lower_m"]) > distance
    return float(check["min_distance_m"]) > distance


def _project(stage, aa: np.ndarray, base: np.ndarray) -> np.ndarray:
    out = np.array(stage(aa, base), dtype=np.float64).reshape(NUM_JOINTS, 3)
    out[0] = aa[0]  # the root stays the base pair's
    return out


def augment_item(
    body,
    a: Pose,
    b: Pose,
    rng: np.random.Generator | None,
    table: NoiseTable,
    stages: Stages,
    filt: FilterConfig = FilterConfig(),  # noqa: B008
    before: dict | None = None,
    hold: np.ndarray | None = None,
) -> ItemResult:
    """Noise (skipped when rng is None: the base pair itself), projection, resolve, filter.

    before: the screen (or check) of (a, b) when the caller has it already (only with rng None).
    hold: (2, 24) bool, the joints of a and of b that get no noise (`label_hold.contact_hold`);
    the noise is drawn for every joint either way, so holding changes no other joint's draw.
    `ItemResult.seconds` holds the CPU time of each stage ("perturb", "check", "resolve"):
    what a free core takes, whatever else runs on the machine."""
    if before is not None and rng is not None:
        raise ValueError("augment_item: `before` is the base pair's check; pass it with rng=None")
    sec = {"perturb": 0.0, "check": 0.0, "resolve": 0.0}
    t = time.process_time()
    if rng is not None:
        base = np.stack([a.axis_angle, b.axis_angle])
        noise = noise_axis_angle(rng, table, (2,))
        if hold is not None:
            noise = np.where(np.asarray(hold, bool)[..., None], 0.0, noise)
        noisy = apply_noise(base, noise)
        try:
            if stages.project is not None:
                noisy = np.stack([_project(stages.project, p, q) for p, q in zip(noisy, base)])
            a, b = Pose(noisy[0], a.transl, a.body), Pose(noisy[1], b.transl, b.body)
        except _STAGE_ERRORS as e:
            return ItemResult(
                None,
                None,
                "projection_failed",
                info={"error": str(e)},
                seconds=sec | {"perturb": time.process_time() - t},
            )
    sec["perturb"] = time.process_time() - t
    t = time.process_time()
    if before is None:
        before = (stages.screen or stages.check)(body, a, b)
        sec["check"] += time.process_time() - t
    inter0 = float(before["inter_cm3"])
    res = ItemResult(a, b, None, inter_before=inter0, inter_after=inter0, seconds=sec)
    if stages.resolve is not None and inter0 > filt.resolve_above_cm3:
        t = time.process_time()
        try:
            a2, b2, info = stages.resolve(body, a, b)
            ok = np.all(np.isfinite(a2.axis_angle)) and np.all(np.isfinite(b2.axis_angle))
        except _STAGE_ERRORS as e:
            a2 = b2 = None
            ok, info = False, {"error": str(e)}
        sec["resolve"] = time.process_time() - t
        if not ok:
            return ItemResult(
                None,
                None,
                "resolve_failed",
                inter_before=inter0,
                info=dict(info or {}),
                seconds=sec,
            )
        res.a, res.b, res.resolved, res.info = a2, b2, True, dict(info or {})
    elif inter0 > filt.max_inter_cm3:
        return ItemResult(
            None,
            None,
            "intersecting",
            inter_before=inter0,
            inter_after=inter0,
            min_distance_m=float(before.get("min_distance_m", 0.0)),
            contact=True,
            seconds=sec,
        )
    elif is_apart(before, filt.max_min_distance_m):
        res.inter_after = 0.0
        res.min_distance_m = float(before.get("gap_lower_m", before.get("min_distance_m", 0.0)))
        res.reason, res.a, res.b = "no_contact", None, None  # surely apart: no full check
        return res
    if res.resolved and stages.screen is not None:  # a failed resolve needs no full check
        t = time.process_time()
        post = stages.screen(body, res.a, res.b)
        sec["check"] += time.process_time() - t
        quick = (
            "intersecting"
            if float(post["inter_cm3"]) > filt.max_inter_cm3
            else "no_contact"
            if is_apart(post, filt.max_min_distance_m)
            else None
        )
        if quick is not None:
            return ItemResult(
                None,
                None,
                quick,
                inter_before=inter0,
                inter_after=float(post["inter_cm3"]),
                min_distance_m=float(post.get("gap_lower_m", 0.0)),
                resolved=True,
                contact=quick == "intersecting",
                info=res.info,
                seconds=sec,
            )
    if "min_distance_m" in before and not res.resolved:
        after = before  # `before` came from the full check
    else:
        t = time.process_time()
        # the screen of these very poses, when there is one: its exact Inter need not be redone
        screened = (post if res.resolved else before) if stages.screen is not None else None
        if screened is not None and getattr(stages.check, "reuses_screen", False):
            after = stages.check(body, res.a, res.b, screened=screened)
        else:
            after = stages.check(body, res.a, res.b)
        sec["check"] += time.process_time() - t
    res.inter_after = float(after["inter_cm3"])
    res.min_distance_m = float(after["min_distance_m"])
    res.contact = float(after["inter_cm3"]) > 0 or res.min_distance_m <= filt.max_min_distance_m
    res.reason = filt.reason(after)
    if res.reason is not None:
        res.a = res.b = None
    return res
