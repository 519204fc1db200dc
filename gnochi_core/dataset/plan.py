"""The plan of a dataset build: groups, train/test splits, shards and their keys.

    plan = make_plan(get_preset("tiny"))

The config's sources give groups: one archetype seed group, one BVH take, or one Hi4D
sequence. `assign_splits` sends each group to train or test (about 76/24, as in the
paper). The split is deterministic from the seed, and stratified by source and archetype.
Every variant follows its group, so nothing leaks between the splits. A group's base pairs
are cut into shards of at most ``shard_base_pairs`` pairs. A shard is one work unit, with a
plan key: the sha256 of the config, the code version and fingerprint, the noise table, the
stages, the sources and the shard's slice.

`code_fingerprint` hashes the code and tables that decide a shard's content (the packages
below the models, the dataset package, the prior's inference code), the body file and the
prior's weights. It is part of every plan key, so a resumed build rebuilds the shards that
other code made instead of mixing them in.

`WorkerSpec` is what every shard task needs besides its slice; `default_stages` gives the
stages a config names.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gnochi_core.collision.metrics.check import CONTACT_M
from gnochi_core.dataset.augment import (
    PROJECTIONS,
    FilterConfig,
    NoiseTable,
    PenaltyResolve,
    Stages,
    check_contact,
    check_exact,
    load_noise_table,
    screen_exact,
)
from gnochi_core.dataset.presets import BuildConfig
from gnochi_core.io.dataset_folder import file_sha256, shard_name

__all__ = [
    "PIPELINE_VERSION",
    "SOURCE_KEYS",
    "Plan",
    "WorkerSpec",
    "make_plan",
    "assign_splits",
    "default_stages",
    "code_version",
    "code_fingerprint",
    "resolve_projection",
]

#: Bump when the meaning of a shard changes (augmentation, filter, item order, RNG use).
PIPELINE_VERSION = 2
SOURCE_KEYS = ("synth", "bvh", "hi4d")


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
    base_max_distance_m: float | None = CONTACT_M
    hold_contacts: bool = False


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
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
        git = out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        pass
    return {"gnochi": pkg, "pipeline": PIPELINE_VERSION, "git": git}


_FINGERPRINT_DIRS = ("util", "body", "rig", "io", "collision", "synth", "dataset")
_FINGERPRINT_FILES = ("pose.py", "models/prior.py", "models/npnn.py", "models/weights_io.py")


def code_fingerprint(config: BuildConfig) -> str:
    """sha256 of what decides a shard's content besides the config: the source and tables of
    gnochi_core's packages below the models (util, body, rig, io, collision, synth) and of
    the dataset package, the value types, the prior's inference code, the body
    file and (with the prior projection) the prior's weights. Part of every plan key, so a
    resumed build never mixes shards made by different code or assets."""
    from gnochi_core.body.registry import resolve_body_path

    root = Path(__file__).resolve().parents[1]
    files = [
        p
        for d in _FINGERPRINT_DIRS
        for p in (root / d).rglob("*")
        if p.suffix in (".py", ".json", ".toml") and p.is_file()
    ]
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
    """ "auto" -> "prior" once prior weights load, else "limits"; other names unchanged."""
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


def make_plan(
    config: BuildConfig, sources: dict | None = None, stages: Stages | None = None
) -> Plan:
    """Groups, splits and shards of a build. `sources` replaces built-in sources by key
    ("synth", "bvh", "hi4d"); each still reads its section of the config. `stages` (default:
    the config's) and the sources' types are part of the plan key."""
    from gnochi_core.dataset.sources import SOURCES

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
        raise ValueError(
            "the plan has no base pairs: enable a source (synth archetypes, BVH "
            "takes in $GNOCHI_BVH_PAIRS, Hi4D in $GNOCHI_HI4D_ROOT)"
        )
    groups.sort(key=lambda g: g["name"])
    split = assign_splits(groups, config.test_fraction, config.seed)
    for i, g in enumerate(groups):
        g["index"] = i
        g["split"] = split[g["name"]]
    code = {**code_version(), "fingerprint": code_fingerprint(config)}
    st = stages or default_stages(config)
    base = {
        "config": config.to_dict(),
        "pipeline": code["pipeline"],
        "gnochi": code["gnochi"],
        "fingerprint": code["fingerprint"],
        "noise": noise.to_dict(),
        "body": config.body,
        "stages": {
            k: _callable_id(getattr(st, k)) for k in ("check", "resolve", "project", "screen")
        },
        "sources": {k: _callable_id(v.__class__) for k, v in sorted(srcs.items())},
    }
    shards = []
    for g in groups:
        for start in range(0, g["base_pairs"], config.shard_base_pairs):
            stop = min(start + config.shard_base_pairs, g["base_pairs"])
            k = len(shards)
            spec = {
                "group": g["name"],
                "group_index": g["index"],
                "identity": g["identity"],
                "params": g["params"],
                "start": start,
                "stop": stop,
            }
            shards.append(
                {
                    "index": k,
                    "file": shard_name(k),
                    "group": g["name"],
                    "start": start,
                    "stop": stop,
                    "key": _sha({**base, **spec}),
                }
            )
    key = _sha(
        {
            **base,
            "shards": [s["key"] for s in shards],
            "split": [(g["name"], g["split"]) for g in groups],
        }
    )
    return Plan(config=config, groups=groups, shards=shards, key=key, noise=noise, code=code)


def default_stages(config: BuildConfig) -> Stages:
    """The stages a config names (projection already resolved by `make_plan`)."""
    resolve = None
    if config.resolver == "penalty":
        resolve = PenaltyResolve(tuple(sorted(config.resolver_options.items())))
    check = check_exact if config.check == "exact" else check_contact
    return Stages(
        check=check,
        resolve=resolve,
        screen=screen_exact,
        project=PROJECTIONS[resolve_projection(config.projection)],
    )
