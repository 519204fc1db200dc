"""Real-pose mode of the synthesizer: person A is a captured (CMU) frame, B is synthesized.

Each attempt draws one frame of a real pose set (gnochi-real-poses/1, `io.real_poses`; by
default the training set `assets/poses_train/`, never the benchmark `assets/poses_real/`),
mirrors it left/right with probability `RealConfig.mirror`, and uses it as A: normalized to
face +Z, pelvis above the origin, lowest vertex on the floor, root pitch and roll as captured.
B's placement and hints are sampled from the archetype as in the normal mode (`_sample`,
relative to A's facing) and optimized with the same terms (`synth.optimize`), but A is held:

- A's root (orientation and translation) and every joint off a *needed* arm stay exactly as
  captured. An arm is needed when one of A's contact regions lies on its forearm or hand
  (`synthesizer._active_arms`: a hug needs both arms, a handshake the right one, back to
  back none). A needed arm's joints (collar, shoulder, elbow, wrist, hand) are free, pulled
  toward the captured frame (the hint terms with the captured arm as the hint, stiffness
  `RealConfig.pull` times the synthesizer's active-arm stiffness), or started from the
  archetype's hint for that arm (`RealConfig.limb_start = "hint"`).
- A gets no balance term (the capture is real) and no floor fit; A's joints are projected
  into the joint-limit boxes widened to contain the captured frame (captured elbows and hands
  are often outside the synthetic limits), so a free arm that does not need to move does not.
- The pair mirror flip of the archetype applies (the frame's own mirror is independent);
  A and B never swap roles, so A is always the captured person.

Acceptance (`check_real_pair`): B within the joint limits, A's free joints within the widened
boxes, then `check_pair_contacts` (B on the floor as its support says, A nowhere below it,
every declared contact within 2 cm, exact Inter <= 1 cm^3 and min distance <= 1 cm). Pairs
that fail on Inter go through the SDF penalty resolver with A fixed.

Meta: the normal mode's (`archetype` is the interaction label, group
"synth:<archetype>:<seed>:real") with ``support.a = "captured"``, ``swapped = False`` and
``real_pose: {name, mirrored}`` (mirrored: A is the left/right mirror of the stored frame),
``a_free_joints`` (the names of A's free joints) and ``a_moved_deg`` (mean rotation angle,
degrees, between A's and the frame's local rotations over the 23 non-root joints).

API: `run_synth_real(archetypes, n, seed, poses=None, ...) -> {name: SynthResult}`,
`synthesize_real(archetype, n, seed, ...) -> list[Pair]`, `load_pose_set(folder)`,
`check_real_pair(body, pair, ref)`, `a_moved_deg(aa, ref)`, `free_joints(prep, arch)`.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gnochi_core.body.joint_limits import (
    limit_components,
    limit_violation,
    project_to_limits,
)
from gnochi_core.body.kinematics import forward_kinematics
from gnochi_core.body.rotations import axis_angle_to_matrix
from gnochi_core.body.skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS
from gnochi_core.io.real_poses import REAL_POSES_DIR, load_real_poses
from gnochi_core.pose import Pair, Pose
from gnochi_core.synth.body_prep import BodyPrep, prepare_body
from gnochi_core.synth.synthesizer import (
    AcceptConfig,
    SynthResult,
    _active_arms,
    _finish,
    _problem,
    _sample,
    _sample_rng,
    attempt_rounds,
    check_pair_contacts,
    default_resolver,
    finish_results,
    get_archetype,
    mirror_pose_pair,
)

__all__ = [
    "TRAIN_POSES_DIR",
    "RealConfig",
    "load_pose_set",
    "free_joints",
    "a_moved_deg",
    "check_real_pair",
    "run_synth_real",
    "synthesize_real",
]

log = logging.getLogger(__name__)

#: The real poses the dataset trains on: CMU subjects disjoint from the benchmark set.
TRAIN_POSES_DIR = REAL_POSES_DIR.parent / "poses_train"
_ARM_JOINTS = ("collar", "shoulder", "elbow", "wrist", "hand")
_LIMIT_MARGIN = 1e-3  # rad: the widened boxes contain the captured frame by this much


@dataclass(frozen=True)
class RealConfig:
    """How A's captured frame is held (see the module docstring)."""

    mirror: float = 0.5  # probability that the frame is mirrored left/right
    # a needed arm starts from "real" (the frame), "hint" (the archetype's hint), or "auto":
    # the frame where its hand lies within auto_m of the hand the hint gives, else the hint
    limb_start: str = "real"
    auto_m: float = 0.2
    pull: float = 1.0  # multiplies the active-arm stiffness of A's free joints

    def __post_init__(self):
        if self.limb_start not in ("real", "hint", "auto"):
            raise ValueError(
                f"limb_start must be 'real', 'hint' or 'auto', got {self.limb_start!r}"
            )
        if not 0.0 <= self.mirror <= 1.0:
            raise ValueError(f"mirror must lie in [0, 1], got {self.mirror!r}")


# ------------------------------------------------------------------------------ poses
def load_pose_set(folder: str | Path | None = None) -> tuple[tuple[str, Pose], ...]:
    """((name, Pose), ...) of a real pose folder (default: the training set), cached."""
    p = Path(folder) if folder is not None else TRAIN_POSES_DIR
    if not p.is_dir():
        raise FileNotFoundError(
            f"real pose set {p} not found (pass a gnochi-real-poses/1 folder as `poses`)"
        )
    return _load_cached(str(p.resolve()))


@functools.lru_cache(maxsize=4)
def _load_cached(folder: str) -> tuple:
    return tuple(load_real_poses(folder))


def _placed(prep: BodyPrep, pose: Pose, mirrored: bool) -> tuple[np.ndarray, np.ndarray]:
    aa, tr = np.array(pose.axis_angle, dtype=np.float64), np.array(pose.transl, dtype=np.float64)
    return mirror_pose_pair(prep, aa, tr) if mirrored else (aa, tr)


# ------------------------------------------------------------------------------ A's joints
def free_joints(prep: BodyPrep, arch) -> np.ndarray:
    """(24,) bool: A's joints on the arms its contact regions need (the rest stay captured)."""
    sides = _active_arms(prep, arch.regions()[0])
    return np.array(
        [n.partition("_")[0] in sides and n.partition("_")[2] in _ARM_JOINTS for n in JOINT_NAMES]
    )


def _widened(prep: BodyPrep, aa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (24, 3): the joint-limit boxes grown to contain the pose aa (24, 3)."""
    lim = prep.limits
    c = limit_components(aa, lim.twist_axis)
    return np.minimum(lim.lo, c - _LIMIT_MARGIN), np.maximum(lim.hi, c + _LIMIT_MARGIN)


@dataclass(frozen=True)
class _BatchLimits:
    """Joint limits per body of a batch, lo / hi (2B, 24, 3) (A's rows widened): what
    `project_to_limits_torch` reads of a `JointLimits`, broadcast over the batch."""

    lo: np.ndarray
    hi: np.ndarray
    twist_axis: np.ndarray
    limited: np.ndarray


def a_moved_deg(aa, ref) -> float:
    """Mean rotation angle (degrees) between two poses' local rotations, joints 1..23."""
    Ra = axis_angle_to_matrix(np.asarray(aa)[1:])
    Rr = axis_angle_to_matrix(np.asarray(ref)[1:])
    cos = (np.einsum("jik,jik->j", Ra, Rr) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).mean())


# ------------------------------------------------------------------------------ checks
def check_real_pair(
    body,
    pair: Pair,
    ref: Pose,
    free: np.ndarray | None = None,
    accept: AcceptConfig | None = None,
    exact: bool = True,
) -> dict:
    """The acceptance checks of a real-mode pair; ref: the captured frame as A holds it
    (mirrored when meta real_pose.mirrored), free: A's free joints (default: meta
    a_free_joints). Same result keys and reasons as `check_pair_contacts`."""
    acc = accept or AcceptConfig()
    prep = prepare_body(body.data if hasattr(body, "data") else body)
    if free is None:
        names = set(pair.meta.get("a_free_joints", ()))
        free = np.array([n in names for n in JOINT_NAMES])
    lo, hi = _widened(prep, ref.axis_angle)
    c = limit_components(pair.a.axis_angle, prep.limits.twist_axis)
    over_a = (np.maximum(c - hi, 0.0) + np.maximum(lo - c, 0.0)).max(-1)
    held = ~np.asarray(free, dtype=bool)
    ok = bool(
        np.all(over_a[free & prep.limits.limited] <= acc.limit_tol_rad)
        and np.array_equal(pair.a.axis_angle[held], np.asarray(ref.axis_angle)[held])
        and np.array_equal(pair.a.transl, ref.transl)
        and np.all(limit_violation(pair.b.axis_angle, prep.limits) <= acc.limit_tol_rad)
    )
    if not ok:
        return {"ok": False, "reason": "limits", "limits_ok": False}
    out = check_pair_contacts(body, pair, dataclasses.replace(acc, limit_tol_rad=math.inf), exact)
    out["limits_ok"] = True
    return out


# ------------------------------------------------------------------------------ running
def _real_rng(seed: int, arch, index: int) -> np.random.Generator:
    """The frame draw of one attempt (B's sample uses the normal mode's stream)."""
    return np.random.default_rng([int(seed), zlib.crc32(arch.name.encode()), int(index), 0x4EA1])


def _real_sample(prep, arch, poses, seed, index, real: RealConfig):
    aa0, t0, (pair_mirror, _) = _sample(prep, arch, _sample_rng(seed, arch, index))
    rng = _real_rng(seed, arch, index)
    k = int(rng.integers(len(poses)))
    frame_mirror = bool(rng.uniform() < real.mirror)
    name, pose = poses[k]
    ref_aa, ref_t = _placed(prep, pose, frame_mirror)
    free = free_joints(prep, arch)
    anchor = aa0.copy()
    anchor[0] = ref_aa
    start = free & _hint_arms(prep, aa0[0], ref_aa, free, real)
    aa0[0] = np.where(start[:, None], aa0[0], ref_aa)  # the hint on these arms, else the frame
    t0[0] = ref_t
    return {
        "aa0": aa0,
        "t0": t0,
        "anchor": anchor,
        "free": free,
        "pair_mirror": bool(pair_mirror),
        "frame": (name, frame_mirror, ref_aa, pose),
    }


def _hint_arms(prep, hint_aa, ref_aa, free, real: RealConfig) -> np.ndarray:
    """(24,) bool: the free joints whose arm starts from the hint (see `RealConfig`)."""
    if real.limb_start != "auto":
        return np.full(NUM_JOINTS, real.limb_start == "hint")
    mixed = np.where(free[:, None], hint_aa, ref_aa)
    R = axis_angle_to_matrix(np.stack([ref_aa, mixed]))
    joints = forward_kinematics(R, prep.rest_joints, PARENTS)[1]
    out = np.zeros(NUM_JOINTS, dtype=bool)
    for side in ("left", "right"):
        arm = np.array([n.startswith(side + "_") for n in JOINT_NAMES]) & free
        h = JOINT_INDEX[f"{side}_hand"]
        if arm.any() and np.linalg.norm(joints[0, h] - joints[1, h]) > real.auto_m:
            out |= arm
    return out


def _real_problem(prep, samples, archs, cfg, real: RealConfig):
    prob = _problem(prep, [(a, s["aa0"], s["t0"]) for a, s in zip(archs, samples)], cfg)
    nb = len(samples)
    free = np.ones((2, nb, NUM_JOINTS), dtype=bool)
    for i, s in enumerate(samples):
        free[0, i] = s["free"]
        prob.balance[0, i] = 0.0
        prob.stiffness[0, i, 0] *= np.where(s["free"], real.pull, 1.0)
    prob.free = free
    prob.anchor = np.stack([s["anchor"] for s in samples], axis=1)
    lim = prep.limits
    lo = np.broadcast_to(lim.lo, (2, nb, NUM_JOINTS, 3)).copy()
    hi = np.broadcast_to(lim.hi, (2, nb, NUM_JOINTS, 3)).copy()
    for i, s in enumerate(samples):
        lo[0, i], hi[0, i] = _widened(prep, s["frame"][2])
    box = _BatchLimits(
        lo.reshape(2 * nb, NUM_JOINTS, 3),
        hi.reshape(2 * nb, NUM_JOINTS, 3),
        lim.twist_axis,
        lim.limited,
    )
    return prob, box


def _real_pair(prep, arch, aa, tr, s, seed, index) -> tuple[Pair, Pose, np.ndarray]:
    """The optimized sample as a pair (the pair mirror applied), A's held joints and root
    set to the frame's exact values; returns (pair, the frame as A holds it, A's free mask)."""
    name, frame_mirror, _, pose = s["frame"]
    pm = s["pair_mirror"]
    pair = _finish(prep, arch, aa, tr, pm, False, seed, index)
    free = s["free"][prep.mirror] if pm else s["free"]
    ref = Pose(*_placed(prep, pose, frame_mirror != pm), prep.body_name)  # the frame as A is
    a = Pose(np.where(free[:, None], pair.a.axis_angle, ref.axis_angle), ref.transl, pair.a.body)
    meta = dict(pair.meta)
    meta["group"] = f"{meta['group']}:real"
    meta["support"] = {**meta["support"], "a": "captured"}
    meta["real_pose"] = {"name": name, "mirrored": bool(frame_mirror != pm)}
    meta["a_free_joints"] = [JOINT_NAMES[j] for j in np.flatnonzero(free)]
    meta["a_moved_deg"] = round(a_moved_deg(a.axis_angle, ref.axis_angle), 4)
    return Pair(a, pair.b, pair.body, meta), ref, free


def _resolve_b(resolve, prep, pair: Pair) -> Pair:
    """The resolver's pair with A fixed; B projected back into the joint limits."""
    out = resolve(prep.body, pair, fixed=("a",))
    out = out[0] if isinstance(out, tuple) else out
    b = Pose(project_to_limits(out.b.axis_angle, prep.limits), out.b.transl, out.b.body)
    return Pair(pair.a, b, pair.body, {**pair.meta, "resolved": True})


def run_synth_real(
    archetypes,
    n: int,
    seed: int = 0,
    *,
    poses=None,
    body=None,
    resolve="auto",
    batch: int = 32,
    max_attempts: int | None = None,
    accept: AcceptConfig | None = None,
    config=None,
    real: RealConfig | None = None,
    progress=None,
) -> dict:
    """`n` accepted real-mode pairs of each archetype; {name: SynthResult}. poses: a folder
    (default `TRAIN_POSES_DIR`) or a sequence of (name, Pose). resolve: "auto", None, or a
    callable ``resolve(body, pair, fixed=("a",))``. The rest as `synthesizer.run_synth_many`;
    attempt k of (archetype, seed) always starts from the same frame and sample."""
    from gnochi_core.synth.optimize import OptConfig, optimize_batch

    archs = [get_archetype(a) if isinstance(a, str) else a for a in archetypes]
    if n < 0 or batch < 1:
        raise ValueError(f"need n >= 0 and batch >= 1, got n={n}, batch={batch}")
    pose_set = load_pose_set(poses) if poses is None or isinstance(poses, (str, Path)) else poses
    if not pose_set:
        raise ValueError("run_synth_real: the real pose set is empty")
    prep = prepare_body(body)
    acc = accept or AcceptConfig()
    cfg = config or OptConfig()
    real = real or RealConfig()
    if resolve == "auto":
        resolve = default_resolver()
    results = {a.name: SynthResult(a.name, int(seed), [], 0) for a in archs}
    for todo in attempt_rounds(archs, results, n, max_attempts):
        for b0 in range(0, len(todo), batch):
            chunk = todo[b0 : b0 + batch]
            t_start = time.perf_counter()
            samples = [_real_sample(prep, a, pose_set, seed, i, real) for a, i in chunk]
            prob, box = _real_problem(prep, samples, [a for a, _ in chunk], cfg, real)
            aa, tr, _ = optimize_batch(prob, cfg, box)
            share = (time.perf_counter() - t_start) / len(chunk)
            for j, ((a, i), s) in enumerate(zip(chunk, samples, strict=True)):
                t1 = time.perf_counter()
                res = results[a.name]
                if len(res.pairs) < n:
                    _accept_real(prep, a, res, aa[:, j], tr[:, j], s, seed, i, acc, resolve)
                res.seconds += share + time.perf_counter() - t1
        if progress is not None:
            progress(results)
    return finish_results(prep, results, n, " (real)")


def _accept_real(prep, arch, res: SynthResult, aa, tr, s, seed, index, acc, resolve) -> None:
    res.attempts += 1
    pair, ref, free = _real_pair(prep, arch, aa, tr, s, seed, index)
    chk = check_real_pair(prep.body, pair, ref, free, acc)
    if not chk["ok"] and chk["reason"] == "inter" and resolve is not None:
        pair = _resolve_b(resolve, prep, pair)
        chk = check_real_pair(prep.body, pair, ref, free, acc)
    if not chk["ok"]:
        res.rejected[chk["reason"].split(":")[0]] += 1
        return
    pair.meta["check"] = {k: chk[k] for k in ("inter_cm3", "min_distance_m", "contact_distances_m")}
    res.pairs.append(pair)


def synthesize_real(archetype, n: int, seed: int = 0, **kw) -> list[Pair]:
    """`n` accepted real-mode pairs of one archetype (fewer if too many fail)."""
    arch = get_archetype(archetype) if isinstance(archetype, str) else archetype
    return run_synth_real([arch], n, seed, **kw)[arch.name].pairs
