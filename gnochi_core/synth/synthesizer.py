"""Procedural close-contact pairs: the interaction synthesizer.

Each archetype (hug, handshake, ... see ``archetypes.toml``) is data: a placement
distribution, contact pairs between named surface regions (``regions.toml``), base pose hints
for both people and randomization ranges. A sample is made in four steps:

1. sample: B's placement relative to A, perturbed hints -> initial poses (`synth.hints`)
2. optimize: a batch of samples at once with torch on CPU (`synth.optimize`): contacts, no
   penetration (capsules + sampled surface), joint limits (hard), floor, balance, hints
3. vary: mirror left/right and swap the roles of A and B, as the archetype's odds say
4. check: joint limits, feet on the floor, every declared contact within 2 cm, then the
   exact mesh check (Inter <= 1 cm^3, min distance <= 1 cm). Pairs that interpenetrate go
   through the SDF penalty resolver (or any `resolve(body, pair)` given) and are checked
   again. Pairs that fail are rejected, with the reason counted.

API:

- `archetype_names() -> list[str]`
- `synthesize(archetype, n, seed=0, *, body=None, resolve="auto", ...) -> list[Pair]`
- `run_synth(...)`: the same, returning a `SynthResult` (pairs, attempts, rejection reasons,
  seconds, diversity); `run_synth_many(archetypes, n, seed)` batches several archetypes
- `pair_diversity(body, pairs) -> float`: mean pairwise joint distance (m), pair coordinates
- `check_pair_contacts(body, pair) -> dict`: the acceptance checks of step 4, on any pair
  whose meta names its contacts (as synthesized pairs do)

Pairs are in world coordinates (A near the origin facing +Z unless swapped) with meta
``{source: "synth", archetype, group: "synth:<archetype>:<seed>", seed, index, contacts:
[[region of a, region of b], ...], support: {a, b}, mirrored, swapped, check}``.
"""

from __future__ import annotations

import logging
import math
import time
import zlib
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from gnochi_core.body.joint_limits import project_to_limits, within_limits
from gnochi_core.body.regions import (
    mirror_region_name,
)
from gnochi_core.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from gnochi_core.body.skeleton import JOINT_NAMES, NUM_JOINTS
from gnochi_core.collision.metrics.check import CONTACT_M
from gnochi_core.pose import Pair, Pose
from gnochi_core.synth.body_prep import BodyPrep, prepare_body
from gnochi_core.synth.hints import hint_pose, perturb_hint
from gnochi_core.synth.spec import Archetype, load_archetypes

__all__ = [
    "archetype_names",
    "get_archetype",
    "synthesize",
    "run_synth",
    "run_synth_many",
    "SynthResult",
    "AcceptConfig",
    "pair_diversity",
    "check_pair_contacts",
    "mirror_pose_pair",
    "default_resolver",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AcceptConfig:
    """What an output pair must satisfy (the acceptance checks of step 4)."""

    max_inter_cm3: float = 1.0
    max_min_distance_m: float = CONTACT_M
    region_distance_m: float = 0.02  # every declared contact: its regions this close
    floor_tol_m: float = 0.01  # standing: each foot's lowest point within this of y = 0
    limit_tol_rad: float = 1e-4


@dataclass
class SynthResult:
    archetype: str
    seed: int
    pairs: list
    attempts: int
    rejected: Counter = field(default_factory=Counter)
    seconds: float = 0.0
    diversity_m: float = 0.0

    @property
    def rejection_rate(self) -> float:
        return 0.0 if self.attempts == 0 else 1.0 - len(self.pairs) / self.attempts

    def summary(self) -> dict:
        return {
            "archetype": self.archetype,
            "seed": self.seed,
            "pairs": len(self.pairs),
            "attempts": self.attempts,
            "rejection_rate": round(self.rejection_rate, 4),
            "rejected": dict(self.rejected),
            "seconds": round(self.seconds, 3),
            "diversity_m": round(self.diversity_m, 4),
        }


# ------------------------------------------------------------------------------ archetypes
def archetype_names() -> list[str]:
    """The shipped archetypes, in file order."""
    return list(load_archetypes())


def get_archetype(name: str) -> Archetype:
    table = load_archetypes()
    if name not in table:
        raise ValueError(f"unknown archetype {name!r}; known: {', '.join(table)} (or 'all')")
    return table[name]


# ------------------------------------------------------------------------------ sampling
def _yaw(deg: float) -> np.ndarray:
    return axis_angle_to_matrix(np.array([0.0, np.radians(deg), 0.0]))


def _initial_pose(prep: BodyPrep, hint: dict, yaw_deg: float) -> np.ndarray:
    aa = hint_pose(hint, prep.rest_joints)
    aa[0] = matrix_to_axis_angle(_yaw(yaw_deg) @ axis_angle_to_matrix(aa[0]))
    return aa


def _sample(prep: BodyPrep, arch: Archetype, rng: np.random.Generator):
    """One sample's initial poses aa0 (2, 24, 3), root translations t0 (2, 3) and its
    variation flips (mirrored, swapped)."""
    aa0 = np.zeros((2, NUM_JOINTS, 3))
    t0 = np.zeros((2, 3))
    rnd, pl = arch.random, arch.placement
    for p, (spec, regions) in enumerate(zip((arch.a, arch.b), arch.regions(), strict=True)):
        hint = perturb_hint(
            spec.hint,
            rng,
            rnd.arm_deg,
            rnd.leg_deg,
            rnd.spine_deg,
            head_deg=rnd.head,
            free_arms=tuple(sorted({"left", "right"} - set(_active_arms(prep, regions)))),
            free_arm_deg=rnd.free_arm,
            stance_deg=rnd.stance_deg if spec.standing else 0.0,
            rest_joints=prep.rest_joints,
        )
        yaw = 0.0 if p == 0 else rng.uniform(*pl.yaw_deg)
        if rnd.facing_deg > 0:
            yaw += rng.uniform(-rnd.facing_deg, rnd.facing_deg)
        aa0[p] = _initial_pose(prep, hint, yaw)
    t0[1, 0] = rng.uniform(*pl.lateral)
    t0[1, 2] = rng.uniform(*pl.forward)
    flips = rng.uniform(size=2) < [rnd.mirror, rnd.swap]
    return aa0, t0, (bool(flips[0]), bool(flips[1]))


def _sample_rng(seed: int, arch: Archetype, index: int) -> np.random.Generator:
    """The random stream of one attempt: a function of (seed, archetype, attempt index) only,
    so a pair does not depend on how attempts are batched."""
    return np.random.default_rng([int(seed), zlib.crc32(arch.name.encode()), int(index)])


_DISTAL = ("elbow", "wrist", "hand")
_ALWAYS = (
    "left_sole",
    "right_sole",
    "buttocks",
    "left_palm",
    "right_palm",
    "left_hand_back",
    "right_hand_back",
)


def _active_arms(prep: BodyPrep, regions) -> tuple:
    """Sides whose forearm or hand carries one of these regions (that arm reaches)."""
    out = set()
    for name in regions:
        for j in prep.region_table[name].joints:
            jn = JOINT_NAMES[j]
            if jn.endswith(_DISTAL):
                out.add(jn.split("_")[0])
    return tuple(sorted(out))


def _problem(prep: BodyPrep, items: list, cfg):
    """A `synth.optimize.Problem` for items [(archetype, aa0 (2, 24, 3), t0 (2, 3))]."""
    from gnochi_core.synth.optimize import Problem

    # the contact regions, the floor supports and both hands (the hands touch the partner
    # most, and the even surface sample has few points on them)
    names = sorted(
        {r for arch, _, _ in items for c in arch.contacts for r in (c.a, c.b)} | set(_ALWAYS)
    )
    lists = [prep.surface] + [prep.samples[n] for n in names]
    offsets = np.cumsum([0] + [len(x) for x in lists])
    pos = {n: np.arange(offsets[i + 1], offsets[i + 2]) for i, n in enumerate(names)}
    sub = np.concatenate(lists)
    nb = len(items)
    nc = max(len(arch.contacts) for arch, _, _ in items)
    k = prep.REGION
    ca = np.zeros((nb, nc, k), dtype=np.int64)
    cb = np.zeros((nb, nc, k), dtype=np.int64)
    cw = np.zeros((nb, nc))
    cal = np.zeros((nb, nc))
    seated = np.zeros((2, nb), dtype=bool)
    balance = np.zeros((2, nb))
    stiff = np.zeros((2, nb, 2, NUM_JOINTS))
    for i, (arch, _, _) in enumerate(items):
        for c, con in enumerate(arch.contacts):
            ca[i, c], cb[i, c] = pos[con.a], pos[con.b]
            cw[i, c], cal[i, c] = con.weight, con.align
        for p, (spec, regions) in enumerate(zip((arch.a, arch.b), arch.regions(), strict=True)):
            seated[p, i] = spec.support == "seated"
            balance[p, i] = spec.balance if spec.standing else 0.0
            stiff[p, i] = cfg.joint_stiffness(_active_arms(prep, regions))
    return Problem(
        aa0=np.stack([it[1] for it in items], axis=1),
        t0=np.stack([it[2] for it in items], axis=1),
        rest_joints=prep.rest_joints,
        sample_rest=prep.rest_vertices[sub],
        sample_weights=prep.data.weights[sub],
        sample_normals=prep.normals[sub],
        surface=np.arange(len(prep.surface)),
        contacts_a=ca,
        contacts_b=cb,
        contact_weight=cw,
        contact_align=cal,
        soles=np.stack([pos["left_sole"], pos["right_sole"]]),
        buttocks=pos["buttocks"],
        seated=seated,
        balance=balance,
        stiffness=stiff,
        capsules=prep.data.capsules,
    )


# ------------------------------------------------------------------------------ variation
def mirror_pose_pair(prep_or_body, aa: np.ndarray, transl: np.ndarray):
    """Left-right mirror (x -> -x) of poses aa (..., 24, 3), transl (..., 3) on a body."""
    prep = prep_or_body if isinstance(prep_or_body, BodyPrep) else prepare_body(prep_or_body)
    out = aa[..., prep.mirror, :] * np.array([1.0, -1.0, -1.0])
    p0 = prep.rest_joints[0]
    pelvis = transl + p0
    t = np.array(transl, dtype=np.float64)
    t[..., 0] = -pelvis[..., 0] - p0[0]
    return out, t


def _finish(prep, arch, aa, tr, mirrored, swapped, seed, index):
    contacts = [[c.a, c.b] for c in arch.contacts]
    support = {"a": arch.a.support, "b": arch.b.support}
    if mirrored:
        aa, tr = mirror_pose_pair(prep, aa, tr)
        contacts = [[mirror_region_name(a), mirror_region_name(b)] for a, b in contacts]
    if swapped:
        aa, tr = aa[::-1], tr[::-1]
        contacts = [[b, a] for a, b in contacts]
        support = {"a": support["b"], "b": support["a"]}
    meta = {
        "source": "synth",
        "archetype": arch.name,
        "group": f"synth:{arch.name}:{seed}",
        "seed": int(seed),
        "index": int(index),
        "attempt": int(index),
        "contacts": contacts,
        "support": support,
        "mirrored": bool(mirrored),
        "swapped": bool(swapped),
    }
    name = prep.body_name
    return Pair(Pose(aa[0], tr[0], name), Pose(aa[1], tr[1], name), name, meta)


# ------------------------------------------------------------------------------ checks
def _exact_check(prep: BodyPrep, pair: Pair, max_inter_cm3: float) -> dict:
    """{"inter_cm3", "min_distance_m"} as `collision.metrics.check_pair` computes them (main
    skin, 5 mm lattice, exact winding numbers; min distance <= 0 when Inter > 0), without the
    figures the synthesizer does not use. The min distance is skipped (None) when Inter
    already fails."""
    from gnochi_core.collision.metrics.distance import min_surface_distance
    from gnochi_core.collision.metrics.volume import intersection_volume

    f = prep.skin_faces
    out = prep.body.forward(
        np.stack([pair.a.axis_angle, pair.b.axis_angle]), np.stack([pair.a.transl, pair.b.transl])
    )
    va, vb = out.vertices[0], out.vertices[1]
    inter = float(intersection_volume(va, f, vb, f) * 1e6)
    if inter > max_inter_cm3:
        return {"inter_cm3": inter, "min_distance_m": None}
    dmin = float(min_surface_distance(va, f, vb, f))
    return {"inter_cm3": inter, "min_distance_m": min(dmin, 0.0) if inter > 0 else dmin}


def check_pair_contacts(
    body, pair: Pair, accept: AcceptConfig | None = None, exact: bool = True
) -> dict:
    """The synthesizer's acceptance checks on one pair whose meta lists `contacts` and
    `support`. Returns {"ok", "reason", "contact_distances_m", "foot_heights_m",
    "lowest_m", "limits_ok", "inter_cm3", "min_distance_m"} (the exact figures only when
    `exact` and the cheaper checks pass). reason: "" or the first failure ("limits",
    "floor", "region:<a>/<b>", "inter", "no_contact")."""
    acc = accept or AcceptConfig()
    prep = prepare_body(body.data if hasattr(body, "data") else body)
    out = {"ok": False, "reason": ""}
    aa = np.stack([pair.a.axis_angle, pair.b.axis_angle])
    out["limits_ok"] = bool(np.all(within_limits(aa, prep.limits, acc.limit_tol_rad)))
    if not out["limits_ok"]:
        out["reason"] = "limits"
        return out
    verts = [prep.body.forward(p.axis_angle, p.transl).vertices for p in (pair.a, pair.b)]
    support = pair.meta.get("support", {"a": "feet", "b": "feet"})
    heights, lowest = [], []
    floor_ok = True
    for key, v in zip(("a", "b"), verts, strict=True):
        lowest.append(float(v[:, 1].min()))
        floor_ok &= lowest[-1] >= -acc.floor_tol_m
        feet = [float(v[prep.regions[n], 1].min()) for n in ("left_sole", "right_sole")]
        heights.append(feet)
        if support.get(key, "feet") == "feet":
            floor_ok &= all(abs(h) <= acc.floor_tol_m for h in feet)
    out["foot_heights_m"], out["lowest_m"] = heights, lowest
    if not floor_ok:
        out["reason"] = "floor"
        return out
    dists = []
    for ra, rb in pair.meta.get("contacts", []):
        tree = prep.region_tree(rb, verts[1])
        dists.append(float(tree.query(verts[0][prep.regions[ra]])[0].min()))
    out["contact_distances_m"] = dists
    for (ra, rb), d in zip(pair.meta.get("contacts", []), dists, strict=True):
        if d > acc.region_distance_m:
            out["reason"] = f"region:{ra}/{rb}"
            return out
    if exact:
        out.update(_exact_check(prep, pair, acc.max_inter_cm3))
        if out["inter_cm3"] > acc.max_inter_cm3:
            out["reason"] = "inter"
            return out
        if out["min_distance_m"] > acc.max_min_distance_m:
            out["reason"] = "no_contact"
            return out
    out["ok"] = True
    return out


# ------------------------------------------------------------------------------ running
def pair_diversity(body, pairs) -> float:
    """Mean pairwise distance (m) between pairs: both people's 24 joints in A's root frame
    (pair coordinates), averaged over joints and over all pairs of samples. 0 for < 2 pairs."""
    if len(pairs) < 2:
        return 0.0
    prep = prepare_body(body.data if hasattr(body, "data") else body)
    feats = []
    for pr in pairs:
        ja = prep.body.forward(pr.a.axis_angle, pr.a.transl).joints
        jb = prep.body.forward(pr.b.axis_angle, pr.b.transl).joints
        R = axis_angle_to_matrix(pr.a.axis_angle[0])
        feats.append((np.concatenate([ja, jb]) - ja[0]) @ R)
    f = np.stack(feats)  # (N, 48, 3)
    d = np.linalg.norm(f[:, None] - f[None], axis=-1).mean(-1)
    n = len(f)
    return float(d.sum() / (n * (n - 1)))


def run_synth_many(
    archetypes,
    n: int,
    seed: int = 0,
    *,
    body=None,
    resolve="auto",
    batch: int = 32,
    max_attempts: int | None = None,
    accept: AcceptConfig | None = None,
    config=None,
    progress=None,
) -> dict[str, SynthResult]:
    """`n` accepted pairs of each archetype (names or `Archetype`s), optimized together in
    shared batches; {name: SynthResult}. See `run_synth` for the arguments."""
    from gnochi_core.synth.optimize import OptConfig, optimize_batch

    archs = [get_archetype(a) if isinstance(a, str) else a for a in archetypes]
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    prep = prepare_body(body)
    acc = accept or AcceptConfig()
    cfg = config or OptConfig()
    if isinstance(resolve, str):
        if resolve != "auto":
            raise ValueError(f"resolve must be 'auto', None or a callable, got {resolve!r}")
        resolve = default_resolver()
    results = {a.name: SynthResult(a.name, int(seed), [], 0) for a in archs}
    for todo in attempt_rounds(archs, results, n, max_attempts):
        for b0 in range(0, len(todo), batch):
            chunk = todo[b0 : b0 + batch]
            t0 = time.perf_counter()
            samples = [(a, i) + _sample(prep, a, _sample_rng(seed, a, i)) for a, i in chunk]
            aa, tr, _ = optimize_batch(
                _problem(prep, [(a, aa0, t0_) for a, _, aa0, t0_, _ in samples], cfg),
                cfg,
                prep.limits,
            )
            share = (time.perf_counter() - t0) / len(chunk)
            for j, (a, i, _, _, flips) in enumerate(samples):
                t1 = time.perf_counter()
                _accept_one(
                    prep, a, results[a.name], aa[:, j], tr[:, j], flips, seed, i, n, acc, resolve
                )
                results[a.name].seconds += share + time.perf_counter() - t1
        if progress is not None:
            progress(results)
    return finish_results(prep, results, n)


def attempt_rounds(archs, results: dict, n: int, max_attempts: int | None):
    """The attempt schedule of a synthesis run: yields, round by round, the attempts
    [(archetype, index), ...] to make, for each archetype still short of n accepted pairs (in
    `results`, which the caller fills between rounds) a quarter more than it still needs,
    within max_attempts per archetype (default 4 n + 8). Attempt indices run on per archetype
    from round to round, so attempt k of (archetype, seed) is the same in every run."""
    limit = max_attempts if max_attempts is not None else 4 * n + 8
    next_index = {a.name: 0 for a in archs}
    while True:
        todo = []
        for a in archs:
            need = n - len(results[a.name].pairs)
            if need <= 0 or next_index[a.name] >= limit:
                continue
            count = min(limit - next_index[a.name], max(1, math.ceil(need * 1.25)))
            todo += [(a, next_index[a.name] + j) for j in range(count)]
            next_index[a.name] += count
        if not todo:
            return
        yield todo


def finish_results(prep, results: dict, n: int, mode: str = "") -> dict:
    """Each archetype's accepted pairs in attempt order, indexed, with their diversity; a
    warning for an archetype that fell short of n. mode: a tag for the warning (" (real)")."""
    for r in results.values():
        r.pairs.sort(key=lambda p: p.meta["attempt"])
        for k, pr in enumerate(r.pairs):
            pr.meta["index"] = k
        r.diversity_m = pair_diversity(prep.body, r.pairs)
        if len(r.pairs) < n:
            log.warning(
                "%s%s: only %d of %d pairs passed in %d attempts (%s)",
                r.archetype,
                mode,
                len(r.pairs),
                n,
                r.attempts,
                dict(r.rejected),
            )
    return results


def _accept_one(prep, arch, res: SynthResult, aa, tr, flips, seed, index, n, acc, resolve):
    """Vary, check (and resolve) one optimized sample; append it to res if it passes."""
    if len(res.pairs) >= n:
        return  # enough already: the attempt is not counted
    res.attempts += 1
    pair = _finish(prep, arch, aa, tr, flips[0], flips[1], seed, index)
    chk = check_pair_contacts(prep.body, pair, acc)
    if not chk["ok"] and chk["reason"] == "inter" and resolve is not None:
        pair = _resolved(resolve, prep, pair)
        chk = check_pair_contacts(prep.body, pair, acc)
    if not chk["ok"]:
        res.rejected[chk["reason"].split(":")[0]] += 1
        log.debug("%s: rejected attempt %d (%s)", arch.name, index, chk["reason"])
        return
    pair.meta["check"] = {k: chk[k] for k in ("inter_cm3", "min_distance_m", "contact_distances_m")}
    res.pairs.append(pair)


def run_synth(
    archetype: str | Archetype,
    n: int,
    seed: int = 0,
    *,
    body=None,
    resolve="auto",
    batch: int = 32,
    max_attempts: int | None = None,
    accept: AcceptConfig | None = None,
    config=None,
    progress=None,
) -> SynthResult:
    """Synthesize `n` accepted pairs of one archetype; see the module docstring.

    body: None/"open", a body spec, a BodyData or a Body (it needs capsules). resolve: "auto"
    (the SDF penalty resolver, `default_resolver()`, when this checkout has it), None, or a
    callable ``resolve(body, pair) -> Pair`` (or ``-> (Pair, info)``); it runs on pairs that
    interpenetrate, before their final check (then the poses are projected back into the
    joint limits). batch: samples optimized together.
    max_attempts: give up after this many samples (default 4 n + 8). config: an
    `synth.optimize.OptConfig`. Deterministic for a given (archetype, n, seed, body); attempt k
    always starts from the same random sample, whatever the batching.
    """
    arch = get_archetype(archetype) if isinstance(archetype, str) else archetype
    return run_synth_many(
        [arch],
        n,
        seed,
        body=body,
        resolve=resolve,
        batch=batch,
        max_attempts=max_attempts,
        accept=accept,
        config=config,
        progress=progress,
    )[arch.name]


def _resolved(resolve, prep: BodyPrep, pair: Pair) -> Pair:
    """The resolver's pair, projected back into the joint limits (the resolver does not know
    them); meta gains "resolved": True."""
    out = resolve(prep.body, pair)
    if isinstance(out, tuple):
        out = out[0]
    if not isinstance(out, Pair):
        raise ValueError(f"resolve must return a Pair (or (Pair, info)), got {type(out).__name__}")
    a, b = (
        Pose(project_to_limits(p.axis_angle, prep.limits), p.transl, p.body) for p in (out.a, out.b)
    )
    return Pair(a, b, out.body, {**pair.meta, "resolved": True})


def default_resolver():
    """`collision.resolver.resolve_pair` (the SDF penalty resolver), or None where this
    checkout lacks it."""
    try:
        from gnochi_core.collision.resolver.solver import resolve_pair
    except ModuleNotFoundError as e:
        if e.name != "gnochi_core.collision.resolver.solver":
            raise
        return None
    return resolve_pair


def synthesize(archetype: str | Archetype, n: int, seed: int = 0, **kw) -> list[Pair]:
    """`n` accepted pairs of one archetype (fewer if too many are rejected); see `run_synth`."""
    return run_synth(archetype, n, seed, **kw).pairs
