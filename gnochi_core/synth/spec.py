"""Archetype specs for the synthesizer: parse and validate ``archetypes.toml``.

`load_archetypes(path=None) -> dict[str, Archetype]` reads the table (format
``gnochi-archetypes/1``, documented at the top of the file) into frozen dataclasses. Nothing
here knows about any particular archetype: every interaction is declared in the table.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

from gnochi_core.body.regions import load_region_table
from gnochi_core.synth.hints import HINT_KEYS
from gnochi_core.util.files import read_versioned

__all__ = [
    "ARCHETYPES_FORMAT",
    "Archetype",
    "Contact",
    "PersonSpec",
    "Placement",
    "Randomization",
    "load_archetypes",
    "default_archetypes_path",
    "SUPPORTS",
]

ARCHETYPES_FORMAT = "gnochi-archetypes/1"
SUPPORTS = ("feet", "seated")
_TOP_KEYS = {"doc", "placement", "random", "contacts", "a", "b"}
_PERSON_KEYS = {"support", "balance"} | HINT_KEYS
_RANDOM_KEYS = {
    "arm_deg",
    "leg_deg",
    "spine_deg",
    "head_deg",
    "free_arm_deg",
    "stance_deg",
    "facing_deg",
    "mirror",
    "swap",
}


@dataclass(frozen=True)
class Placement:
    """B's root relative to A's, in A's facing frame: ranges (lo, hi) sampled uniformly."""

    forward: tuple[float, float]
    lateral: tuple[float, float]
    yaw_deg: tuple[float, float]


@dataclass(frozen=True)
class Contact:
    """Region `a` of person A must touch region `b` of person B."""

    a: str
    b: str
    weight: float = 1.0
    align: float = 1.0


@dataclass(frozen=True)
class PersonSpec:
    support: str = "feet"
    balance: float = 1.0
    hint: dict = field(default_factory=dict)

    @property
    def standing(self) -> bool:
        return self.support == "feet"


@dataclass(frozen=True)
class Randomization:
    """How much an attempt's initial pose departs from the hints (see archetypes.toml).

    head_deg None: the neck and head get spine_deg; free_arm_deg None: arms that make no
    declared contact get arm_deg like the others."""

    arm_deg: float = 8.0
    leg_deg: float = 3.0
    spine_deg: float = 3.0
    head_deg: float | None = None
    free_arm_deg: float | None = None
    stance_deg: float = 0.0
    facing_deg: float = 0.0
    mirror: float = 0.5
    swap: float = 0.5

    @property
    def head(self) -> float:
        return self.spine_deg if self.head_deg is None else self.head_deg

    @property
    def free_arm(self) -> float:
        return self.arm_deg if self.free_arm_deg is None else self.free_arm_deg


@dataclass(frozen=True)
class Archetype:
    name: str
    doc: str
    placement: Placement
    contacts: tuple[Contact, ...]
    a: PersonSpec
    b: PersonSpec
    random: Randomization

    def regions(self) -> tuple[set, set]:
        """Region names used on A and on B."""
        return {c.a for c in self.contacts}, {c.b for c in self.contacts}


def default_archetypes_path() -> Path:
    return Path(__file__).resolve().parent / "archetypes.toml"


def _range(x, where: str) -> tuple[float, float]:
    if not (isinstance(x, list) and len(x) == 2 and all(isinstance(v, (int, float)) for v in x)):
        raise ValueError(f"{where} must be [lo, hi], got {x!r}")
    lo, hi = float(x[0]), float(x[1])
    if lo > hi:
        raise ValueError(f"{where}: lo {lo} > hi {hi}")
    return lo, hi


def _person(raw: dict, where: str) -> PersonSpec:
    if not isinstance(raw, dict):
        raise ValueError(f"{where} must be a table")
    extra = sorted(set(raw) - _PERSON_KEYS)
    if extra:
        raise ValueError(f"{where}: unknown keys {extra}; expected some of {sorted(_PERSON_KEYS)}")
    support = raw.get("support", "feet")
    if support not in SUPPORTS:
        raise ValueError(f"{where}.support must be one of {SUPPORTS}, got {support!r}")
    hint = {k: v for k, v in raw.items() if k in HINT_KEYS}
    return PersonSpec(support=support, balance=float(raw.get("balance", 1.0)), hint=hint)


def parse_archetype(name: str, raw: dict, regions: set[str], where: str = "") -> Archetype:
    """One archetype from its TOML table; ValueError names the bad field."""
    w = f"{where}[{name}]"
    if not isinstance(raw, dict):
        raise ValueError(f"{w} must be a table")
    extra = sorted(set(raw) - _TOP_KEYS)
    if extra:
        raise ValueError(f"{w}: unknown keys {extra}; expected some of {sorted(_TOP_KEYS)}")
    for k in ("placement", "contacts", "a", "b"):
        if k not in raw:
            raise ValueError(f"{w}: missing {k!r}")
    pl = raw["placement"]
    placement = Placement(
        *(_range(pl.get(k), f"{w}.placement.{k}") for k in ("forward", "lateral", "yaw_deg"))
    )
    contacts = []
    for i, c in enumerate(raw["contacts"]):
        for side in ("a", "b"):
            if c.get(side) not in regions:
                raise ValueError(
                    f"{w}.contacts[{i}].{side} = {c.get(side)!r} is not a region; "
                    f"known: {', '.join(sorted(regions))}"
                )
        contacts.append(
            Contact(c["a"], c["b"], float(c.get("weight", 1.0)), float(c.get("align", 1.0)))
        )
    if not contacts:
        raise ValueError(f"{w}: needs at least one contact")
    rnd = raw.get("random", {})
    extra = sorted(set(rnd) - _RANDOM_KEYS)
    if extra:
        raise ValueError(f"{w}.random: unknown keys {extra}")
    for k, v in rnd.items():
        if not isinstance(v, (int, float)) or isinstance(v, bool) or v < 0:
            raise ValueError(f"{w}.random.{k} must be a number >= 0, got {v!r}")
    return Archetype(
        name=name,
        doc=str(raw.get("doc", "")),
        placement=placement,
        contacts=tuple(contacts),
        a=_person(raw["a"], f"{w}.a"),
        b=_person(raw["b"], f"{w}.b"),
        random=Randomization(**{k: float(v) for k, v in rnd.items()}),
    )


def load_archetypes(path: str | Path | None = None) -> dict[str, Archetype]:
    """{name: Archetype} from a ``gnochi-archetypes/1`` TOML file (default: the shipped one)."""
    p = Path(path) if path is not None else default_archetypes_path()
    if not p.is_file():
        raise FileNotFoundError(f"archetype table not found: {p}")
    return dict(_load_cached(str(p.resolve()), p.stat().st_mtime_ns))


@functools.lru_cache(maxsize=4)
def _load_cached(path: str, mtime_ns: int) -> tuple:
    del mtime_ns
    raw = read_versioned(path, ARCHETYPES_FORMAT, "archetype table")
    raw.pop("format")
    regions = set(load_region_table())
    return tuple((name, parse_archetype(name, v, regions, path)) for name, v in raw.items())
