"""Build a close-contact dataset: plan, shards, workers, resume, summary (paper §3).

    plan = make_plan(get_preset("tiny"))
    summary = build_dataset("D", get_preset("tiny"), workers=2)    # or backend="ray"

**Plan.** The config's sources give groups: one archetype seed group, one BVH take, or one
Hi4D sequence. `assign_splits` sends each group to train or test (about 76/24, as in the
paper). The split is deterministic from the seed, and stratified by source and archetype.
Every variant follows its group, so nothing leaks between the splits. A group's base pairs
are cut into shards of at most ``shard_base_pairs`` pairs. A shard is one work unit, with a
plan key: the sha256 of the config, the code version, the noise table and the shard's slice.

**Work.** A worker loads the body once, loads its slice of base pairs from the source, and
runs `augment.augment_item` on each base pair (variant 0, if ``include_base``) and on each
of its ``variants`` augmented copies. Each item draws from its own generator (seeded by the
seed, the group name's CRC32, the base index and the variant). Shard content therefore does
not depend on the backend, the number of workers or the order they run in. Workers run
single-threaded (``OMP_NUM_THREADS=1`` and friends), so their floating point is the same
everywhere.

**Files** (`dataset_io` format). The driver writes ``shard-NNNNN.npz`` atomically, then
``progress/shard-NNNNN.json`` (plan key, manifest entry, stage statistics). It writes
``manifest.json`` last, once every shard is there. On resume, a shard whose progress record
matches the plan key and whose file matches the recorded sha256 is skipped. The plan key
covers `code_fingerprint` (the body, collision and data sources, the body file, the prior's
weights), so shards made by other code are rebuilt, never mixed in. An interrupted build
can therefore be restarted with the same command. A folder that holds a different build
is refused unless ``overwrite=True``.

Backends: ``local`` is a process pool with the spawn context. ``ray`` sends the same shard
tasks to a Ray cluster (`ray_backend`): ``RAY_ADDRESS`` if it is set, otherwise a local
instance with ``num_cpus=workers``. ``workers=0`` runs in this process (for debugging).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import shutil
import subprocess
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gnochi_core.data.augment import (
    PROJECTIONS,
    REJECT_REASONS,
    FilterConfig,
    NoiseTable,
    PenaltyResolve,
    Stages,
    augment_item,
    check_contact,
    check_exact,
    is_apart,
    item_rng,
    load_noise_table,
    screen_exact,
)
from gnochi_core.data.dataset_io import (
    SHARD_KEYS,
    file_sha256,
    read_manifest,
    shard_name,
    write_manifest,
    write_shard,
)
from gnochi_core.data.presets import BuildConfig
from gnochi_core.util import atomic_write_json

__all__ = ["PIPELINE_VERSION", "Plan", "WorkerSpec", "make_plan", "assign_splits",
           "default_stages", "build_shard", "build_dataset", "code_version", "THREAD_ENV",
           "BACKENDS", "SOURCE_KEYS", "summarize", "verify_complete", "resolve_projection",
    "code_fingerprint"]  # fmt: skip

log = logging.getLogger(__name__)

#: Bump when the meaning of a shard changes (augmentation, filter, item order, RNG use).
PIPELINE_VERSION = 1
BACKENDS = ("local", "ray")
SOURCE_KEYS = ("synth", "bvh", "hi4d")
PROGRESS_DIR = "progress"
#: Workers compute single-threaded: no oversubscription, and the same floating point everywhere.
THREAD_ENV = {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                               "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS",
                               "IGL_NUM_THREADS")}  # fmt: skip


# --------------------------------------------------------------------------------- plan
@dataclass(frozen=True)
class WorkerSpec:
    """What every shard task needs besides its slice (pickled once per worker / Ray task)."""

    body: str
    seed: int
    variants: int
    include_base: bool
    noise: NoiseTable
    filter: FilterConfig
    stages: Stages
    sources: dict
    base_max_distance_m: float | None = 0.01


@dataclass
class Plan:
    config: BuildConfig  # with projection resolved ("auto" -> "prior" | "limits")
    groups: list  # manifest order; each {"name", "source", "archetype", "base_pairs", "split", ...}
    shards: list  # each {"index", "file", "group", "start", "stop", "key"}
    key: str
    noise: NoiseTable
    code: dict = field(default_factory=dict)

    @property
    def base_pairs(self) -> int:
        return sum(g["base_pairs"] for g in self.groups)

    @property
    def items(self) -> int:
        per = self.config.variants + (1 if self.config.include_base else 0)
        return self.base_pairs * per


def code_version() -> dict:
    """{"gnochi": package version, "pipeline": PIPELINE_VERSION, "git": commit or None}."""
    try:
        from importlib.metadata import version

        pkg = version("gnochi")
    except Exception:  # noqa: BLE001 - not installed (a source checkout)
        pkg = "0+unknown"
    git = None
    try:
        root = Path(__file__).resolve().parents[2]
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=False)  # fmt: skip
        git = out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        pass
    return {"gnochi": pkg, "pipeline": PIPELINE_VERSION, "git": git}


_FINGERPRINT_DIRS = ("body", "collision", "data")
_FINGERPRINT_FILES = ("models/prior.py", "models/npnn.py", "models/weights_io.py")


def code_fingerprint(config: BuildConfig) -> str:
    """sha256 of what decides a shard's content besides the config: the source and tables of
    gnochi_core's body, collision and data packages, the prior's inference code, the body
    file and (with the prior projection) the prior's weights. Part of every plan key, so a
    resumed build never mixes shards made by different code or assets."""
    from gnochi_core.body.registry import resolve_body_path

    root = Path(__file__).resolve().parents[1]
    files = [p for d in _FINGERPRINT_DIRS for p in (root / d).rglob("*")
             if p.suffix in (".py", ".json", ".toml") and p.is_file()]  # fmt: skip
    files += [root / f for f in _FINGERPRINT_FILES if (root / f).is_file()]
    h = hashlib.sha256()
    for p in sorted(set(files)):
        h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    h.update(file_sha256(resolve_body_path(config.body)).encode())
    if config.projection == "prior":  # the weights `load_prior()` reads
        from gnochi_core.models.prior import VPOSER_ENV, default_prior_path

        w = Path(os.environ.get(VPOSER_ENV, "").strip() or default_prior_path())
        if w.is_file():
            h.update(file_sha256(w).encode())
    return h.hexdigest()


def _prior_available() -> bool:
    try:
        from gnochi_core.models.prior import load_prior

        load_prior()
        return True
    except (ImportError, FileNotFoundError, ValueError):
        return False


def resolve_projection(name: str) -> str:
    """"auto" -> "prior" once prior weights load, else "limits"; other names unchanged."""
    if name != "auto":
        return name
    return "prior" if _prior_available() else "limits"


def _sha(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def assign_splits(groups: list[dict], test_fraction: float, seed: int) -> dict[str, str]:
    """{group name: "train" | "test"}, deterministic from `seed`.

    Within each stratum (source, archetype), groups are shuffled by a generator seeded from
    (seed, stratum), and about ``test_fraction`` of them go to test (a systematic sample with a
    random offset, so the count is floor(n f + u)). A stratum's split does not change when
    other sources are added. With two or more groups, both splits get at least one group.
    """
    strata: dict[tuple, list[str]] = {}
    for g in groups:
        strata.setdefault((g["source"], g["archetype"]), []).append(g["name"])
    split = {}
    for key in sorted(strata):
        names = sorted(strata[key])
        rng = np.random.default_rng([int(seed), 0x5B117, zlib.crc32("/".join(key).encode())])
        order = [names[i] for i in rng.permutation(len(names))]
        u = rng.uniform()
        for i, n in enumerate(order):
            hit = math.floor((i + 1) * test_fraction + u) - math.floor(i * test_fraction + u)
            split[n] = "test" if hit else "train"
    if len(split) >= 2 and test_fraction > 0:
        vals = list(split.values())
        if "test" not in vals or "train" not in vals:
            missing = "test" if "test" not in vals else "train"
            largest = max(sorted(strata), key=lambda k: len(strata[k]))
            rng = np.random.default_rng([int(seed), 0x5B117, 1])
            names = sorted(strata[largest])
            split[names[int(rng.integers(len(names)))]] = missing
    return split


def _callable_id(f) -> str:
    if f is None:
        return "none"
    if hasattr(f, "__qualname__"):
        return f"{f.__module__}.{f.__qualname__}"
    return f"{type(f).__module__}.{type(f).__qualname__}:{f!r}"


def make_plan(config: BuildConfig, sources: dict | None = None, stages: Stages | None = None) -> Plan:
    """Groups, splits and shards of a build. `sources` replaces built-in sources by key
    ("synth", "bvh", "hi4d"); each still reads its section of the config. `stages` (default:
    the config's) and the sources' types are part of the plan key."""
    from gnochi_core.data.sources import SOURCES

    unknown = sorted(set(sources or {}) - set(SOURCE_KEYS))
    if unknown:
        raise ValueError(f"unknown source keys {unknown}; sources are {SOURCE_KEYS}")
    srcs = {**SOURCES, **(sources or {})}
    config = config.replace(projection=resolve_projection(config.projection))
    noise = load_noise_table(config.noise_table).scaled(config.noise_scale)
    groups = []
    for key in SOURCE_KEYS:
        options = getattr(config, key)
        if options is None and key == "synth":
            continue
        for g in srcs[key].groups(dict(options or {}), config.seed):  # bvh/hi4d None: env only
            if g["base_pairs"] > 0:
                groups.append({**g, "source": key})
    names = [g["name"] for g in groups]
    if len(set(names)) != len(names):
        raise ValueError("two groups share a name; give BVH takes distinct file names")
    if not groups:
        raise ValueError("the plan has no base pairs: enable a source (synth archetypes, BVH "
                         "takes in $GNOCHI_BVH_PAIRS, Hi4D in $GNOCHI_HI4D_ROOT)")  # fmt: skip
    groups.sort(key=lambda g: g["name"])
    split = assign_splits(groups, config.test_fraction, config.seed)
    for i, g in enumerate(groups):
        g["index"] = i
        g["split"] = split[g["name"]]
    code = {**code_version(), "fingerprint": code_fingerprint(config)}
    st = stages or default_stages(config)
    base = {"config": config.to_dict(), "pipeline": code["pipeline"], "gnochi": code["gnochi"],
            "fingerprint": code["fingerprint"], "noise": noise.to_dict(), "body": config.body,
            "stages": {k: _callable_id(getattr(st, k)) for k in ("check", "resolve", "project",
                                                                  "screen")},
            "sources": {k: _callable_id(v.__class__) for k, v in sorted(srcs.items())}}  # fmt: skip
    shards = []
    for g in groups:
        for start in range(0, g["base_pairs"], config.shard_base_pairs):
            stop = min(start + config.shard_base_pairs, g["base_pairs"])
            k = len(shards)
            spec = {"group": g["name"], "group_index": g["index"], "identity": g["identity"],
                    "params": g["params"], "start": start, "stop": stop}  # fmt: skip
            shards.append({"index": k, "file": shard_name(k), "group": g["name"],
                           "start": start, "stop": stop, "key": _sha({**base, **spec})})  # fmt: skip
    key = _sha({**base, "shards": [s["key"] for s in shards],
                "split": [(g["name"], g["split"]) for g in groups]})  # fmt: skip
    return Plan(config=config, groups=groups, shards=shards, key=key, noise=noise, code=code)


def default_stages(config: BuildConfig) -> Stages:
    """The stages a config names (projection already resolved by `make_plan`)."""
    resolve = None
    if config.resolver == "penalty":
        resolve = PenaltyResolve(tuple(sorted(config.resolver_options.items())))
    check = check_exact if config.check == "exact" else check_contact
    return Stages(check=check, resolve=resolve, screen=screen_exact,
                  project=PROJECTIONS[resolve_projection(config.projection)])  # fmt: skip


# ------------------------------------------------------------------------------ workers
_BODIES: dict = {}


def _body(spec: str):
    """The worker's body, loaded once per process."""
    if spec not in _BODIES:
        from gnochi_core.body.model import Body
        from gnochi_core.body.registry import load_body_data

        _BODIES[spec] = Body(load_body_data(spec))
    return _BODIES[spec]


def _new_stats() -> dict:
    def acc():
        return {"n": 0, "sum": 0.0, "max": 0.0, "positive": 0}

    return {"base_pairs": 0, "base_missing": 0, "base_no_contact": 0, "attempted": 0, "kept": 0,
            "resolved": 0,
            "contact": 0, "rejected": dict.fromkeys(REJECT_REASONS, 0), "inter_before_cm3": acc(),
            "inter_after_cm3": acc(), "inter_kept_cm3": acc(),
            "seconds": {"load": 0.0, "perturb": 0.0, "check": 0.0, "resolve": 0.0}}  # fmt: skip


def _acc(a: dict, x: float) -> None:
    if math.isfinite(x):
        a["n"] += 1
        a["sum"] += x
        a["max"] = max(a["max"], x)
        a["positive"] += x > 0


def build_shard(spec: WorkerSpec, group: dict, start: int, stop: int, report=None):
    """Run one shard. Returns (arrays: dict of SHARD_KEYS, stats: dict). Deterministic."""
    body = _body(spec.body)
    stats = _new_stats()
    t = time.process_time()
    base = spec.sources[group["source"]].load(group, start, stop, body)
    stats["seconds"]["load"] = time.process_time() - t
    if len(base) > stop - start:
        raise ValueError(f"source {group['source']!r} gave {len(base)} base pairs for "
                         f"{group['name']}[{start}:{stop}]")  # fmt: skip
    first = 0 if spec.include_base else 1
    stats["base_missing"] = (stop - start) - len(base)  # a synthesizer may give up on some
    if report is not None and stats["base_missing"]:
        report(stats["base_missing"] * (spec.variants + 1 - first))
    gkey = zlib.crc32(group["name"].encode())
    rows = {k: [] for k in SHARD_KEYS}
    for i, (a, b) in enumerate(base):
        stats["base_pairs"] += 1
        t = time.process_time()
        base_check = (spec.stages.screen or spec.stages.check)(body, a, b)
        stats["seconds"]["check"] += time.process_time() - t
        if spec.base_max_distance_m is not None and is_apart(base_check, spec.base_max_distance_m):
            stats["base_no_contact"] += 1
            if report is not None:
                report(spec.variants + 1 - first)
            continue
        for v in range(first, spec.variants + 1):
            rng = None if v == 0 else item_rng(spec.seed, gkey, start + i, v)
            res = augment_item(body, a, b, rng, spec.noise, spec.stages, spec.filter,
                               before=base_check if v == 0 else None)  # fmt: skip
            stats["attempted"] += 1
            for k, s in res.seconds.items():
                stats["seconds"][k] += s
            if res.reason in ("projection_failed", "resolve_failed"):
                stats["rejected"][res.reason] += 1
            else:
                _acc(stats["inter_before_cm3"], res.inter_before)
                _acc(stats["inter_after_cm3"], res.inter_after)
                stats["resolved"] += res.resolved
                stats["contact"] += res.contact
                if res.kept:
                    stats["kept"] += 1
                    _acc(stats["inter_kept_cm3"], res.inter_after)
                    for k, val in (("a_axis_angle", res.a.axis_angle), ("a_transl", res.a.transl),
                                   ("b_axis_angle", res.b.axis_angle), ("b_transl", res.b.transl),
                                   ("group", group["index"]), ("variant", v),
                                   ("inter_cm3", res.inter_after),
                                   ("min_distance_m", res.min_distance_m)):  # fmt: skip
                        rows[k].append(val)
                else:
                    stats["rejected"][res.reason] += 1
            if report is not None:
                report(1)
    shapes = {"a_axis_angle": (24, 3), "b_axis_angle": (24, 3), "a_transl": (3,), "b_transl": (3,)}
    arrays = {k: (np.asarray(v, dtype=np.float64) if v else np.zeros((0,) + shapes.get(k, ())))
              for k, v in rows.items()}  # fmt: skip
    for k in ("group", "variant"):
        arrays[k] = arrays[k].astype(np.int32)
    return arrays, stats


# ------------------------------------------------------------------------- local pool
_WORKER: dict = {}


def _init_worker(spec: WorkerSpec, queue) -> None:
    _WORKER["spec"] = spec
    _WORKER["queue"] = queue
    _body(spec.body)  # once per worker


def _pool_task(shard: dict, group: dict):
    q = _WORKER["queue"]
    report = None if q is None else q.put
    return shard["index"], build_shard(_WORKER["spec"], group, shard["start"], shard["stop"], report)


def _run_local(spec: WorkerSpec, todo: list, groups: dict, workers: int, on_done, bar) -> None:
    if workers == 0:
        for s in todo:
            on_done(s["index"], build_shard(spec, groups[s["group"]], s["start"], s["stop"],
                                            bar.update))  # fmt: skip
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    os.environ.update(THREAD_ENV)  # inherited by the spawned workers only
    try:
        with ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx,
                                 initializer=_init_worker, initargs=(spec, queue)) as ex:  # fmt: skip
            pending = {ex.submit(_pool_task, s, groups[s["group"]]) for s in todo}
            for k, v in saved.items():  # the workers have the environment now
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
            try:
                while pending:
                    done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                    _drain(queue, bar)
                    for f in done:
                        on_done(*f.result())
                _drain(queue, bar)
            except BaseException:
                for f in pending:
                    f.cancel()
                raise
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _drain(queue, bar) -> None:
    import queue as q

    n = 0
    while True:
        try:
            n += queue.get_nowait()
        except q.Empty:
            break
    if n:
        bar.update(n)


# --------------------------------------------------------------------------- the build
def _progress_path(out: Path, index: int) -> Path:
    return out / PROGRESS_DIR / f"{Path(shard_name(index)).stem}.json"


def _shard_done(out: Path, shard: dict) -> dict | None:
    """The progress record of a finished shard that matches the plan, else None."""
    p = _progress_path(out, shard["index"])
    f = out / shard["file"]
    if not (p.is_file() and f.is_file()):
        return None
    try:
        rec = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    if rec.get("key") != shard["key"] or rec.get("entry", {}).get("sha256") != file_sha256(f):
        return None
    return rec


def _check_folder(out: Path, plan: Plan, overwrite: bool) -> None:
    """Refuse (or, with overwrite, clear) a folder that holds a different build."""
    other = None
    for p in (out / "manifest.json", out / PROGRESS_DIR / "plan.json"):
        if p.is_file():
            try:
                m = json.loads(p.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError):
                m = {}
            if m.get("plan_key") != plan.key:
                other = m
                break
    if other is None:
        return
    if not overwrite:
        raise FileExistsError(
            f"{out} holds a different build (preset {other.get('preset')!r}, seed "
            f"{other.get('seed')!r}); choose another --out, or pass --overwrite to replace it")
    for p in sorted(out.glob("shard-*.npz")):
        p.unlink()
    (out / "manifest.json").unlink(missing_ok=True)
    shutil.rmtree(out / PROGRESS_DIR, ignore_errors=True)


def build_dataset(out, config: BuildConfig, *, workers: int = 1, backend: str = "local",
                  stages: Stages | None = None, sources: dict | None = None,
                  progress: bool = True, overwrite: bool = False) -> dict:
    """Build (or resume) the dataset `config` describes in folder `out`; returns the summary.

    stages / sources: override the config's stages and the built-in sources (tests, new
    solvers); they must be picklable (module-level functions and objects) for workers >= 1.
    """
    from tqdm import tqdm

    from gnochi_core.data.sources import SOURCES

    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if not isinstance(workers, int) or workers < 0:
        raise ValueError(f"workers must be an integer >= 0, got {workers!r}")
    t0 = time.perf_counter()
    out = Path(out)
    plan = make_plan(config, sources, stages)
    cfg = plan.config
    spec = WorkerSpec(body=cfg.body, seed=cfg.seed, variants=cfg.variants,
                      include_base=cfg.include_base, noise=plan.noise, filter=cfg.filter,
                      stages=stages or default_stages(cfg), sources={**SOURCES, **(sources or {})},
                      base_max_distance_m=cfg.base_max_distance_m)  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    _check_folder(out, plan, overwrite)
    atomic_write_json(out / PROGRESS_DIR / "plan.json", {
        "plan_key": plan.key, "preset": cfg.preset, "seed": cfg.seed, "code_version": plan.code,
        "shards": plan.shards})  # fmt: skip
    records: dict[int, dict] = {}
    for s in plan.shards:
        rec = _shard_done(out, s)
        if rec is not None:
            records[s["index"]] = rec
    todo = [s for s in plan.shards if s["index"] not in records]
    groups = {g["name"]: g for g in plan.groups}
    per_shard = cfg.variants + (1 if cfg.include_base else 0)
    log.info("dataset %s: preset %s, %d groups, %d base pairs, %d items in %d shards (%d to do, "
             "%d resumed)", out, cfg.preset, len(plan.groups), plan.base_pairs, plan.items,
             len(plan.shards), len(todo), len(records))  # fmt: skip
    done_items = sum((s["stop"] - s["start"]) * per_shard for s in plan.shards
                     if s["index"] in records)  # fmt: skip
    bar = tqdm(total=plan.items, initial=done_items, desc=f"dataset {cfg.preset}", unit="pair",
               disable=not progress, dynamic_ncols=True, file=None)  # fmt: skip
    shards_by_index = {s["index"]: s for s in plan.shards}

    def on_done(index: int, result) -> None:
        arrays, stats = result
        s = shards_by_index[index]
        entry = write_shard(out / s["file"], arrays)
        rec = {"key": s["key"], "group": s["group"], "start": s["start"], "stop": s["stop"],
               "entry": entry, "stats": stats}  # fmt: skip
        atomic_write_json(_progress_path(out, index), rec)
        records[index] = rec
        bar.set_postfix(kept=sum(r["stats"]["kept"] for r in records.values()), refresh=False)

    try:
        if todo:
            if backend == "ray":
                from gnochi_core.data.ray_backend import run_ray

                run_ray(spec, todo, groups, workers, on_done, bar)
            else:
                _run_local(spec, todo, groups, workers, on_done, bar)
    finally:
        bar.close()
    summary = summarize(plan, records)
    summary.update({"out": str(out), "backend": backend, "workers": workers,
                    "resumed_shards": len(plan.shards) - len(todo),
                    "wall_seconds": time.perf_counter() - t0})  # fmt: skip
    write_manifest(out, _manifest(plan, records, summary))
    return summary


# ------------------------------------------------------------------------------ summary
def _mean(a: dict) -> float:
    return a["sum"] / a["n"] if a["n"] else 0.0


def _merge(dst: dict, src: dict) -> None:
    for k, v in src.items():
        if isinstance(v, dict):
            _merge(dst.setdefault(k, {}), v)
        elif k == "max":
            dst[k] = max(dst.get(k, 0.0), v)
        else:
            dst[k] = dst.get(k, 0) + v


def summarize(plan: Plan, records: dict) -> dict:
    """Counts per source / archetype, rejection reasons, contact rate, Inter before/after."""
    groups = {g["name"]: g for g in plan.groups}
    total = _new_stats()
    per_source: dict = {}
    for rec in records.values():
        st = rec["stats"]
        g = groups[rec["group"]]
        _merge(total, st)
        ps = per_source.setdefault(g["source"], {"groups": set(), "base_pairs": 0, "attempted": 0,
                                                 "pairs": 0, "train_pairs": 0, "test_pairs": 0,
                                                 "per_archetype": {}})  # fmt: skip
        ps["groups"].add(g["name"])
        pa = ps["per_archetype"].setdefault(g["archetype"], {"groups": set(), "base_pairs": 0,
                                                             "attempted": 0, "pairs": 0})  # fmt: skip
        pa["groups"].add(g["name"])
        for d in (ps, pa):
            d["base_pairs"] += st["base_pairs"]
            d["attempted"] += st["attempted"]
            d["pairs"] += st["kept"]
        ps[f"{g['split']}_pairs"] += st["kept"]
    for ps in per_source.values():
        ps["groups"] = len(ps["groups"])
        for pa in ps["per_archetype"].values():
            pa["groups"] = len(pa["groups"])
    checked = total["inter_after_cm3"]["n"]
    split_pairs = {"train": 0, "test": 0}
    split_groups = {"train": set(), "test": set()}
    for rec in records.values():
        g = groups[rec["group"]]
        split_pairs[g["split"]] += rec["stats"]["kept"]
        if rec["stats"]["kept"]:
            split_groups[g["split"]].add(g["name"])
    sec = total["seconds"]
    return {
        "preset": plan.config.preset, "seed": plan.config.seed, "pairs": total["kept"],
        "train_pairs": split_pairs["train"], "test_pairs": split_pairs["test"],
        "groups": len(split_groups["train"]) + len(split_groups["test"]),
        "train_groups": len(split_groups["train"]), "test_groups": len(split_groups["test"]),
        "planned_groups": len(plan.groups), "base_pairs": total["base_pairs"],
        "base_no_contact": total["base_no_contact"], "base_missing": total["base_missing"],
        "attempted": total["attempted"], "kept_rate": total["kept"] / max(total["attempted"], 1),
        "rejected": total["rejected"], "resolved": total["resolved"],
        "contact_rate_after_resolve": total["contact"] / max(checked, 1),
        "contact_rate": 1.0 if total["kept"] else 0.0,
        "inter_before_cm3": {"mean": _mean(total["inter_before_cm3"]),
                             "max": total["inter_before_cm3"]["max"],
                             "positive_rate": total["inter_before_cm3"]["positive"] / max(checked, 1)},
        "inter_after_cm3": {"mean": _mean(total["inter_after_cm3"]),
                            "max": total["inter_after_cm3"]["max"],
                            "positive_rate": total["inter_after_cm3"]["positive"] / max(checked, 1)},
        "inter_kept_cm3": {"mean": _mean(total["inter_kept_cm3"]), "max": total["inter_kept_cm3"]["max"]},
        "per_source": per_source,
        "stage_cpu_seconds": {k: float(v) for k, v in sec.items()},
        "cpu_seconds_per_item": {k: float(v) / max(total["attempted"], 1) for k, v in sec.items()},
        "stages": {"projection": plan.config.projection, "resolver": plan.config.resolver,
                   "check": plan.config.check},
    }  # fmt: skip


def _manifest(plan: Plan, records: dict, summary: dict) -> dict:
    cfg = plan.config
    shards = []
    for s in plan.shards:
        rec = records[s["index"]]
        shards.append({**rec["entry"], "key": s["key"], "group": s["group"], "start": s["start"],
                       "stop": s["stop"]})  # fmt: skip
    groups = {g["name"]: {k: g[k] for k in ("split", "source", "archetype", "identity",
                                            "base_pairs", "params")} for g in plan.groups}  # fmt: skip
    sources = {}
    for g in plan.groups:
        s = sources.setdefault(g["source"], {"groups": 0, "base_pairs": 0, "archetypes": []})
        s["groups"] += 1
        s["base_pairs"] += g["base_pairs"]
        if g["archetype"] not in s["archetypes"]:
            s["archetypes"].append(g["archetype"])
    return {
        "body": cfg.body, "preset": cfg.preset, "seed": cfg.seed, "plan_key": plan.key,
        "code_version": plan.code, "config": cfg.to_dict(), "noise_table": plan.noise.to_dict(),
        "sources": sources,
        "counts": {k: summary[k] for k in ("pairs", "train_pairs", "test_pairs", "groups",
                                           "train_groups", "test_groups", "base_pairs",
                                           "attempted")},
        "groups": groups, "shards": shards, "summary": summary,
        "built_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }  # fmt: skip


def verify_complete(out) -> dict:
    """Raise ValueError unless `out` holds a complete build (manifest + every shard's sha256)."""
    out = Path(out)
    m = read_manifest(out)
    for e in m["shards"]:
        f = out / e["file"]
        if not f.is_file() or file_sha256(f) != e["sha256"]:
            raise ValueError(f"{out}: shard {e['file']} is missing or does not match the manifest; "
                             "resume the build with the same command")  # fmt: skip
    return m

