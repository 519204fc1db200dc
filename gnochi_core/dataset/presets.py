"""Dataset build presets: what `gnochi dataset build --preset NAME` makes.

A `BuildConfig` says which base pairs to take (procedural archetypes, BVH takes, Hi4D
sequences), how many augmented variants each gets, which stages run and how groups split.
It is saved in the manifest, so a dataset explains itself, and it is part of every shard's
plan key, so a resumed build never mixes two configurations.

- ``micro``: a few dozen pairs in seconds (tests of the builder itself).
- ``tiny``: >= 100 pairs, the smallest real build (tests, CI, smoke runs).
- ``default``: >= 20,000 pairs (the training set).

Build times depend on the stages' speed; `gnochi dataset build` reports seconds per item
and per stage, and docs/dataset.md keeps the measured figures.

Base sources:

- ``synth``: every archetype of `gnochi_core.synth.synthesizer` (or a list), in seed groups of
  ``pairs_per_group`` base pairs; one group = one (archetype, seed). A share
  ``real_fraction`` of the groups is made in real-pose mode (`gnochi_core.synth.real_base`:
  person A is a captured frame of the training pose set, ``real_poses``).
- ``bvh``: two-person BVH takes, when configured: ``bvh.takes`` in the config, or the
  environment variable ``GNOCHI_BVH_PAIRS`` (see `gnochi_core.dataset.sources`). One take =
  one group.
- ``hi4d``: Hi4D sequences under ``hi4d.root`` or ``GNOCHI_HI4D_ROOT``. One sequence = one group.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from gnochi_core.collision.metrics.check import CONTACT_M
from gnochi_core.dataset.augment import PROJECTIONS, FilterConfig

__all__ = ["BuildConfig", "PRESETS", "preset_names", "get_preset", "RESOLVERS", "CHECKS"]

#: `resolver` choices ("none" stores only pairs that pass the filter as they are).
RESOLVERS = ("penalty", "none")
#: `check` choices: "contact" (Inter + min distance, what the filter needs) or "exact" (the
#: full `check_pair`, with IoU and self-intersection, for `filter.max_self_inter_cm3`).
CHECKS = ("contact", "exact")


@dataclass(frozen=True)
class BuildConfig:
    """Everything that decides a dataset's content (with the code version and the seed)."""

    preset: str
    seed: int = 0
    body: str = "open"  # both people's body: "open", "smpl" or a body file (registry spec)
    variants: int = 10  # augmented variants per base pair (paper: 10)
    include_base: bool = True  # store the (resolved) base pair too, as variant 0 (paper 3.3)
    noise_scale: float = 1.0  # multiplies every alpha_M of the noise table
    noise_table: str | None = None  # a gnochi-augment-noise/1 file; None = the shipped table
    # a labelled (synthesized) pair's variants get no noise on the joints that carry its
    # declared contacts (`label_hold.contact_hold`), so they keep the interaction, not just
    # some contact
    hold_contacts: bool = True
    projection: str = "auto"  # "prior" | "limits" | "none" | "auto" (prior once weights exist)
    resolver: str = "penalty"
    resolver_options: dict = field(default_factory=dict)  # ResolverConfig overrides
    check: str = "contact"
    filter: FilterConfig = field(default_factory=FilterConfig)
    # base pairs farther apart than this (and not intersecting) are skipped with all their
    # variants: the paper's selection of Hi4D frames "at less than 1 cm"; None keeps them all
    base_max_distance_m: float | None = CONTACT_M
    test_fraction: float = 0.24  # paper: 24 of 100 sequence groups held out
    shard_base_pairs: int = 25  # at most this many base pairs (one group) per shard
    synth: dict | None = (
        None  # {"archetypes": "all" | [...], "groups_per_archetype", "pairs_per_group"}
    )
    bvh: dict | None = None  # {"takes": [...] | None (env), "stride", "max_pairs_per_take"}
    hi4d: dict | None = None  # {"root": None (env) | path, "stride", "max_frames_per_sequence"}

    def __post_init__(self):
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        if not isinstance(self.variants, int) or self.variants < 0:
            raise ValueError(f"variants must be an integer >= 0, got {self.variants!r}")
        if self.variants == 0 and not self.include_base:
            raise ValueError("variants = 0 and include_base = false leaves nothing to build")
        if not (math.isfinite(self.noise_scale) and self.noise_scale >= 0):
            raise ValueError(f"noise_scale must be >= 0, got {self.noise_scale!r}")
        if self.projection not in (*PROJECTIONS, "auto"):
            raise ValueError(
                f"projection must be one of {sorted(PROJECTIONS) + ['auto']}, "
                f"got {self.projection!r}"
            )
        if self.resolver not in RESOLVERS:
            raise ValueError(f"resolver must be one of {RESOLVERS}, got {self.resolver!r}")
        if self.check not in CHECKS:
            raise ValueError(f"check must be one of {CHECKS}, got {self.check!r}")
        if not 0.0 <= self.test_fraction < 1.0:
            raise ValueError(f"test_fraction must lie in [0, 1), got {self.test_fraction!r}")
        if not isinstance(self.shard_base_pairs, int) or self.shard_base_pairs < 1:
            raise ValueError(
                f"shard_base_pairs must be an integer >= 1, got {self.shard_base_pairs!r}"
            )
        if isinstance(self.filter, dict):
            object.__setattr__(self, "filter", FilterConfig(**self.filter))

    def replace(self, **changes) -> "BuildConfig":
        """A copy with some fields changed (None values are ignored, as from argparse)."""
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "BuildConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"build config: unknown keys {unknown}; known: {sorted(names)}")
        d = dict(d)
        if isinstance(d.get("filter"), dict):
            d["filter"] = FilterConfig(**d["filter"])
        return cls(**d)


def _bvh_default() -> dict:
    # takes=None: read GNOCHI_BVH_PAIRS if set, else no BVH source
    return {"takes": None, "stride": 10, "max_pairs_per_take": 200}


def _hi4d_default() -> dict:
    # root=None: read GNOCHI_HI4D_ROOT if set, else no Hi4D source
    return {"root": None, "stride": 5, "max_frames_per_sequence": 60}


PRESETS: dict[str, BuildConfig] = {
    # The builder's own tests: 2 archetypes x 2 groups x 2 base pairs x (1 + 2 variants).
    "micro": BuildConfig(
        preset="micro",
        variants=2,
        shard_base_pairs=2,
        synth={
            "archetypes": "all",
            "max_archetypes": 2,
            "groups_per_archetype": 2,
            "pairs_per_group": 2,
        },
        bvh={"takes": [], "stride": 10, "max_pairs_per_take": 4},
        hi4d={"root": "", "stride": 5, "max_frames_per_sequence": 4},
    ),
    # >= 100 pairs, quickly: the three archetypes that keep contact best under noise (body
    # contact, not hand contact), 3 archetypes x 2 groups x 3 base pairs x (1 + 7 variants);
    # one group of each archetype in real-pose mode (A a captured frame of the training set).
    "tiny": BuildConfig(
        preset="tiny",
        variants=7,
        shard_base_pairs=3,
        resolver_options={"max_steps": 20},
        synth={
            "archetypes": ["hug", "side_hug", "back_to_back"],
            "groups_per_archetype": 2,
            "pairs_per_group": 3,
            "real_fraction": 0.5,
        },
        bvh={"takes": [], "stride": 10, "max_pairs_per_take": 4},
        hi4d={"root": "", "stride": 5, "max_frames_per_sequence": 4},
    ),
    # >= 20,000 pairs: 100 seed groups x 32 base pairs x (1 + 10) = 35,200 items; 61.5% of
    # them were kept over all 12 archetypes (docs/dataset.md), so about 21,600 pairs, plus the
    # user's BVH takes and Hi4D sequences when configured. The projection is the joint limits:
    # the open prior is trained on this dataset, so the dataset cannot depend on it (the
    # paper's VPoser comes from other data). 15 resolver steps kept as many pairs as 25 on a
    # 132-item sample of all archetypes (82 each) at 0.64x the resolve time; doubling the
    # per-iteration caps (0.5 rad, 6 cm) kept the same 21 of 22 intersecting hug, side-hug,
    # dance and back-to-back variants at 0.75x the CPU time; the rigid-part SDF (no
    # blend-zone walk) kept 20 of those 22 at 0.45x the resolve time (the exact check still
    # decides what is kept).
    "default": BuildConfig(
        preset="default",
        variants=10,
        shard_base_pairs=32,
        projection="limits",
        resolver_options={
            "max_steps": 15,
            "max_rotation": 0.5,
            "max_translation": 0.06,
            "sdf": "rigid",
        },
        # 35 of the 100 groups in real-pose mode: A is a captured CMU frame of the training
        # set (subjects disjoint from the benchmark), so the conditioning poses are real
        synth={
            "archetypes": "all",
            "total_groups": 100,
            "pairs_per_group": 32,
            "real_fraction": 0.35,
        },
        bvh=_bvh_default(),
        hi4d=_hi4d_default(),
    ),
}


def preset_names() -> list[str]:
    return list(PRESETS)


def get_preset(name: str) -> BuildConfig:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}") from None
