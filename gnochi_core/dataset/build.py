"""Build a close-contact dataset: plan, shards, workers, resume, summary (paper 3).

    summary = build_dataset("D", get_preset("tiny"), workers=2)    # or backend="ray"

The plan (groups, splits, shards and their keys) is `plan.make_plan`; one shard's work is
`shard.build_shard`.

**Files** (the `gnochi_core.io.dataset_folder` format). The driver writes
``shard-NNNNN.npz`` atomically, then ``progress/shard-NNNNN.json`` (plan key, manifest
entry, stage statistics). It writes ``manifest.json`` last, once every shard is there. On
resume, a shard whose progress record matches the plan key and whose file matches the
recorded sha256 is skipped. The plan key covers `plan.code_fingerprint`, so shards made by
other code are rebuilt, never mixed in. An interrupted build can therefore be restarted
with the same command. A folder that holds a different build is refused unless
``overwrite=True``.

Backends: ``local`` is a process pool with the spawn context (`local_runner`). ``ray``
sends the same shard tasks to a Ray cluster (`ray_runner`): ``RAY_ADDRESS`` if it is set,
otherwise a local instance with ``num_cpus=workers``. ``workers=0`` runs in this process
(for debugging).
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from pathlib import Path

from gnochi_core.dataset.augment import Stages
from gnochi_core.dataset.local_runner import run_local
from gnochi_core.dataset.plan import Plan, WorkerSpec, default_stages, make_plan
from gnochi_core.dataset.presets import BuildConfig
from gnochi_core.dataset.shard import new_stats
from gnochi_core.io.dataset_folder import (
    file_sha256,
    read_manifest,
    shard_name,
    write_manifest,
    write_shard,
)
from gnochi_core.util.files import atomic_write_json

__all__ = ["BACKENDS", "build_dataset", "summarize", "verify_complete"]

log = logging.getLogger(__name__)

BACKENDS = ("local", "ray")
PROGRESS_DIR = "progress"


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
            f"{other.get('seed')!r}); choose another --out, or pass --overwrite to replace it"
        )
    for p in sorted(out.glob("shard-*.npz")):
        p.unlink()
    (out / "manifest.json").unlink(missing_ok=True)
    shutil.rmtree(out / PROGRESS_DIR, ignore_errors=True)


def build_dataset(
    out,
    config: BuildConfig,
    *,
    workers: int = 1,
    backend: str = "local",
    stages: Stages | None = None,
    sources: dict | None = None,
    progress: bool = True,
    overwrite: bool = False,
) -> dict:
    """Build (or resume) the dataset `config` describes in folder `out`; returns the summary.

    stages / sources: override the config's stages and the built-in sources (tests, new
    solvers); they must be picklable (module-level functions and objects) for workers >= 1.
    """
    from tqdm import tqdm

    from gnochi_core.dataset.sources import SOURCES

    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if not isinstance(workers, int) or workers < 0:
        raise ValueError(f"workers must be an integer >= 0, got {workers!r}")
    t0 = time.perf_counter()
    out = Path(out)
    plan = make_plan(config, sources, stages)
    cfg = plan.config
    spec = WorkerSpec(
        body=cfg.body,
        seed=cfg.seed,
        variants=cfg.variants,
        include_base=cfg.include_base,
        noise=plan.noise,
        filter=cfg.filter,
        stages=stages or default_stages(cfg),
        sources={**SOURCES, **(sources or {})},
        base_max_distance_m=cfg.base_max_distance_m,
        hold_contacts=cfg.hold_contacts,
    )
    out.mkdir(parents=True, exist_ok=True)
    _check_folder(out, plan, overwrite)
    atomic_write_json(
        out / PROGRESS_DIR / "plan.json",
        {
            "plan_key": plan.key,
            "preset": cfg.preset,
            "seed": cfg.seed,
            "code_version": plan.code,
            "shards": plan.shards,
        },
    )
    records: dict[int, dict] = {}
    for s in plan.shards:
        rec = _shard_done(out, s)
        if rec is not None:
            records[s["index"]] = rec
    todo = [s for s in plan.shards if s["index"] not in records]
    groups = {g["name"]: g for g in plan.groups}
    per_shard = cfg.variants + (1 if cfg.include_base else 0)
    log.info(
        "dataset %s: preset %s, %d groups, %d base pairs, %d items in %d shards (%d to do, "
        "%d resumed)",
        out,
        cfg.preset,
        len(plan.groups),
        plan.base_pairs,
        plan.items,
        len(plan.shards),
        len(todo),
        len(records),
    )
    done_items = sum(
        (s["stop"] - s["start"]) * per_shard for s in plan.shards if s["index"] in records
    )
    bar = tqdm(
        total=plan.items,
        initial=done_items,
        desc=f"dataset {cfg.preset}",
        unit="pair",
        disable=not progress,
        dynamic_ncols=True,
        file=None,
    )
    shards_by_index = {s["index"]: s for s in plan.shards}

    def on_done(index: int, result) -> None:
        arrays, stats = result
        s = shards_by_index[index]
        entry = write_shard(out / s["file"], arrays)
        rec = {
            "key": s["key"],
            "group": s["group"],
            "start": s["start"],
            "stop": s["stop"],
            "entry": entry,
            "stats": stats,
        }
        atomic_write_json(_progress_path(out, index), rec)
        records[index] = rec
        bar.set_postfix(kept=sum(r["stats"]["kept"] for r in records.values()), refresh=False)

    try:
        if todo:
            if backend == "ray":
                from gnochi_core.dataset.ray_runner import run_ray

                run_ray(spec, todo, groups, workers, on_done, bar)
            else:
                run_local(spec, todo, groups, workers, on_done, bar)
    finally:
        bar.close()
    summary = summarize(plan, records)
    summary.update(
        {
            "out": str(out),
            "backend": backend,
            "workers": workers,
            "resumed_shards": len(plan.shards) - len(todo),
            "wall_seconds": time.perf_counter() - t0,
        }
    )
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
    total = new_stats()
    per_source: dict = {}
    for rec in records.values():
        st = rec["stats"]
        g = groups[rec["group"]]
        _merge(total, st)
        ps = per_source.setdefault(
            g["source"],
            {
                "groups": set(),
                "base_pairs": 0,
                "attempted": 0,
                "pairs": 0,
                "train_pairs": 0,
                "test_pairs": 0,
                "per_archetype": {},
            },
        )
        ps["groups"].add(g["name"])
        pa = ps["per_archetype"].setdefault(
            g["archetype"], {"groups": set(), "base_pairs": 0, "attempted": 0, "pairs": 0}
        )
        pa["groups"].add(g["name"])
        for d in (ps, pa):
            d["base_pairs"] += st["base_pairs"]
            d["attempted"] += st["attempted"]
            d["pairs"] += st["kept"]
            if g["source"] == "synth":  # labelled: how many stored pairs make their contacts
                for k in ("label_checked", "label_realized"):
                    _merge(d.setdefault(k, {}), st.get(k, {"base": 0, "variants": 0}))
        if g["params"].get("real"):  # real-pose synth groups: A's captured frame, how far moved
            moved = st.get("a_moved_deg", {"n": 0, "sum": 0.0})
            for d in (ps, pa):
                d["real_base_pairs"] = d.get("real_base_pairs", 0) + st["base_pairs"]
                m = d.setdefault("a_moved_deg", {"n": 0, "sum": 0.0})
                m["n"] += moved["n"]
                m["sum"] += moved["sum"]
        ps[f"{g['split']}_pairs"] += st["kept"]
    for ps in per_source.values():
        ps["groups"] = len(ps["groups"])
        for pa in ps["per_archetype"].values():
            pa["groups"] = len(pa["groups"])
        for d in (ps, *ps["per_archetype"].values()):
            if "label_checked" in d:  # the share of stored pairs that realize their label
                c, r = d.pop("label_checked"), d.pop("label_realized")
                d["label_realized"] = {
                    k: (r[k] / c[k] if c[k] else None) for k in ("base", "variants")
                }
            if "a_moved_deg" in d:  # the mean over real-mode base pairs
                d["a_moved_deg"] = _mean(d["a_moved_deg"]) if d["a_moved_deg"]["n"] else None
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
        "preset": plan.config.preset,
        "seed": plan.config.seed,
        "pairs": total["kept"],
        "train_pairs": split_pairs["train"],
        "test_pairs": split_pairs["test"],
        "groups": len(split_groups["train"]) + len(split_groups["test"]),
        "train_groups": len(split_groups["train"]),
        "test_groups": len(split_groups["test"]),
        "planned_groups": len(plan.groups),
        "base_pairs": total["base_pairs"],
        "base_no_contact": total["base_no_contact"],
        "base_missing": total["base_missing"],
        "attempted": total["attempted"],
        "kept_rate": total["kept"] / max(total["attempted"], 1),
        "rejected": total["rejected"],
        "resolved": total["resolved"],
        "contact_rate_after_resolve": total["contact"] / max(checked, 1),
        "contact_rate": 1.0 if total["kept"] else 0.0,
        "inter_before_cm3": {
            "mean": _mean(total["inter_before_cm3"]),
            "max": total["inter_before_cm3"]["max"],
            "positive_rate": total["inter_before_cm3"]["positive"] / max(checked, 1),
        },
        "inter_after_cm3": {
            "mean": _mean(total["inter_after_cm3"]),
            "max": total["inter_after_cm3"]["max"],
            "positive_rate": total["inter_after_cm3"]["positive"] / max(checked, 1),
        },
        "inter_kept_cm3": {
            "mean": _mean(total["inter_kept_cm3"]),
            "max": total["inter_kept_cm3"]["max"],
        },
        "per_source": per_source,
        "stage_cpu_seconds": {k: float(v) for k, v in sec.items()},
        "cpu_seconds_per_item": {k: float(v) / max(total["attempted"], 1) for k, v in sec.items()},
        "stages": {
            "projection": plan.config.projection,
            "resolver": plan.config.resolver,
            "check": plan.config.check,
        },
    }


def _manifest(plan: Plan, records: dict, summary: dict) -> dict:
    cfg = plan.config
    shards = []
    for s in plan.shards:
        rec = records[s["index"]]
        shards.append(
            {
                **rec["entry"],
                "key": s["key"],
                "group": s["group"],
                "start": s["start"],
                "stop": s["stop"],
            }
        )
    groups = {
        g["name"]: {
            k: g[k] for k in ("split", "source", "archetype", "identity", "base_pairs", "params")
        }
        for g in plan.groups
    }
    sources = {}
    for g in plan.groups:
        s = sources.setdefault(g["source"], {"groups": 0, "base_pairs": 0, "archetypes": []})
        s["groups"] += 1
        s["base_pairs"] += g["base_pairs"]
        if g["archetype"] not in s["archetypes"]:
            s["archetypes"].append(g["archetype"])
    return {
        "body": cfg.body,
        "preset": cfg.preset,
        "seed": cfg.seed,
        "plan_key": plan.key,
        "code_version": plan.code,
        "config": cfg.to_dict(),
        "noise_table": plan.noise.to_dict(),
        "sources": sources,
        "counts": {
            k: summary[k]
            for k in (
                "pairs",
                "train_pairs",
                "test_pairs",
                "groups",
                "train_groups",
                "test_groups",
                "base_pairs",
                "attempted",
            )
        },
        "groups": groups,
        "shards": shards,
        "summary": summary,
        "built_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def verify_complete(out) -> dict:
    """Raise ValueError unless `out` holds a complete build (manifest + every shard's sha256)."""
    out = Path(out)
    m = read_manifest(out)
    for e in m["shards"]:
        f = out / e["file"]
        if not f.is_file() or file_sha256(f) != e["sha256"]:
            raise ValueError(
                f"{out}: shard {e['file']} is missing or does not match the manifest; "
                "resume the build with the same command"
            )
    return m
