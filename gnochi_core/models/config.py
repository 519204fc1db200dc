"""Model and training configs: frozen dataclasses, saved as JSON inside every weights file.

nanoGPT-style: a weights file or a checkpoint carries the config that built it, so it explains
itself, and loading rebuilds the exact architecture from it (never from strings naming classes).

Model configs (architecture; paper 4):

- `PriorConfig`: the VPoser-v2-shaped pose prior over the 21 body joints (512 hidden, latent 32).
- `CVAEConfig`: the cVAE of 4.2. Encoder input {θ_C, θ_R, t_R, r_R} = 138+138+3+6 = 285,
  latent 128; decoder input θ_C ⊕ z = 138+128 = 266; shared trunk D_S ending in a
  `shared_out`-wide representation (128 in the paper), heads D_θ (138), D_r (6), D_t (3).
  With an interaction vocabulary (`labels`, variant e) both networks also take the label as
  a one-hot over the labels plus "any" (after θ_C in the decoder, last in the encoder), and a
  classifier head p(label | θ_C) (`label_net`) samples a label for "any".
- `CapFixConfig`: the CapFix MLP of 4.3, (θ_C, θ̂_R, r̂_R, t̂_R) = 285 -> Δθ (138).

Training configs carry the paper's loss weights and optimiser settings plus a time budget.
`preset(stage, name)` gives the `tiny` (tests, <= 1 min a stage) and `default` presets.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

N_REL_JOINTS = 23  # SMPL joints 1..23 (joint 0 is the global orientation)
THETA_DIM = N_REL_JOINTS * 6  # 138
PRIOR_JOINTS = 21  # SMPL body joints 1..21 (no hands)
#: the cVAE variants that train a network (d is b's cVAE + CapFix; e is label-conditioned)
CVAE_TRAIN_VARIANTS = ("a", "b", "c", "e")
#: the label one-hot slot of "any" is the last one; the name is reserved
ANY_LABEL = "any"


# ----------------------------------------------------------------------------- models
@dataclass(frozen=True)
class PriorConfig:
    """VPoser v2 layout: BN, Linear(63,H), LReLU, BN, Dropout, Linear(H,H), Linear(H,H), heads
    mu/logvar (H->latent; the scale is softplus(logvar-head), as VPoser v2); decoder
    Linear(latent,H), LReLU, Dropout, Linear(H,H), LReLU, Linear(H, 21*6) -> Gram-Schmidt."""

    num_joints: int = PRIOR_JOINTS
    hidden: int = 512
    latent: int = 32
    dropout: float = 0.1
    leaky_slope: float = 0.01
    bn_eps: float = 1e-5
    source: str = "open"  # "open" (trained here) or "vposer-v2" (official checkpoint)


@dataclass(frozen=True)
class CVAEConfig:
    latent: int = 128
    enc_hidden: tuple[int, ...] = (512, 512)
    dec_shared_hidden: tuple[int, ...] = (512, 512)
    shared_out: int = 128
    theta_hidden: tuple[int, ...] = (256,)
    rot_hidden: tuple[int, ...] = (64,)
    transl_hidden: tuple[int, ...] = (64,)
    leaky_slope: float = 0.01
    # the interaction vocabulary (archetype names; empty: not label-conditioned); the
    # one-hot has one more slot, "any", the label dropped in training
    labels: tuple[str, ...] = ()
    label_hidden: tuple[int, ...] = (256, 256)  # p(label | θ_C), when labels are set

    @property
    def label_dim(self) -> int:
        """Width of the label one-hot: the labels plus "any" (0 without labels)."""
        return len(self.labels) + 1 if self.labels else 0

    @property
    def enc_in(self) -> int:
        return 2 * THETA_DIM + 3 + 6 + self.label_dim  # θ_C, θ_R, t_R, r_R (, label)

    @property
    def dec_in(self) -> int:
        return THETA_DIM + self.label_dim + self.latent  # θ_C (⊕ label) ⊕ z: 266 unlabelled


@dataclass(frozen=True)
class CapFixConfig:
    hidden: tuple[int, ...] = (512, 512)
    leaky_slope: float = 0.01

    @property
    def net_in(self) -> int:
        return 2 * THETA_DIM + 6 + 3  # θ_C, θ̂_R, r̂_R, t̂_R


# ----------------------------------------------------------------------------- training
@dataclass(frozen=True)
class PriorTrainConfig:
    model: PriorConfig = field(default_factory=PriorConfig)
    batch: int = 128
    lr: float = 1e-3
    weight_decay: float = 1e-5
    rot_weight: float = 1.0  # Σ_joints ||R̂ - R||_F^2 per pose
    joint_weight: float = 100.0  # Σ_joints ||ĵ - j||^2 (m^2) per pose, FK positions
    kl_weight: float = 5e-3  # KL summed over latent dims, per pose
    kl_warmup_frac: float = 0.1  # linear KL warm-up over this fraction of the budget
    mirror: bool = True  # add left/right mirrored poses
    max_steps: int = 200_000
    max_minutes: float = 14.0
    seed: int = 0
    threads: int = 2
    log_every_s: float = 10.0
    checkpoint_every_s: float = 60.0


@dataclass(frozen=True)
class CVAETrainConfig:
    model: CVAEConfig = field(default_factory=CVAEConfig)
    variant: str = "b"  # a: base pairs only; b: augmented; c: augmented + L_col; e: b + labels
    batch: int = 50
    lr: float = 1e-4
    kl_weight: float = 1e-3  # λ_KL (KL summed over the 128 dims, mean over the batch)
    rec_weight: float = 7.5  # λ_rec
    # how L_rec reduces the squared vertex errors: "mean" (the vertex MSE in m², the metric
    # L_rec of Table 1) or "sum" over every vertex and coordinate (3V times the weight of the
    # mean). docs/results.md ("Choosing the L_rec reduction") measured both on `default`: the
    # sum leaves KL ~740 nats and z ~ N(0, I) decodes R deep inside C; the mean lands at the
    # paper's L_rec magnitude with KL ~10 nats
    rec_reduction: str = "mean"
    col_weight: float = 0.0  # λ_col for variant c (30, as CapFix)
    tolerance_quantile: float = 5.0  # D_T percentile of collision-free capsule distances
    rec_method: str = "auto"  # "moments" (exact, full mesh), "dense", or "auto"
    rec_vertices: int = 0  # dense only: 0 = the full mesh, else a fixed random subset
    both_roles: bool = True  # every pair twice: A conditions B, and B conditions A
    max_steps: int = 2_000_000
    max_minutes: float = 28.0
    seed: int = 0
    threads: int = 2
    log_every_s: float = 10.0
    checkpoint_every_s: float = 60.0
    val_pairs: int = 500  # test-split pairs for the validation curve (0 = none)
    # variant e: the share of labelled pairs trained with the label dropped to "any", and
    # the weight of the label classifier's cross-entropy (nats, mean over labelled pairs)
    label_dropout: float = 0.2
    label_weight: float = 1.0


@dataclass(frozen=True)
class CapFixTrainConfig:
    model: CapFixConfig = field(default_factory=CapFixConfig)
    batch: int = 50
    lr: float = 1e-4
    col_weight: float = 30.0  # λ_col
    joints_weight: float = 0.5  # λ_joints
    # L_joints over the 24 FK joint positions: "sum" of squared errors (||J - Ĵ||²₂, as the
    # paper's L_Δ = ||Δθ||²₂ is a sum) or "mean" (m²)
    joints_reduction: str = "sum"
    delta_weight: float = 0.1  # λ_Δ (||Δθ||^2 summed over 138, mean over the batch)
    # L_col's norm: "squared" (||min(D - D_T, 0)||², the default) or "l2" (the paper's
    # ||.|| read literally). docs/results.md ("Choosing CapFix's L_col norm") measured both on
    # `default`: l2 cut ID Inter 62% but raised L_rec 5.2x and left 36% in contact; squared
    # cut it 49% with L_rec +45% and 67% in contact
    col_norm: str = "squared"
    tolerance_quantile: float = 5.0  # D_T percentile (capsule_tolerance)
    max_steps: int = 2_000_000
    max_minutes: float = 14.0
    seed: int = 0
    threads: int = 2
    log_every_s: float = 10.0
    checkpoint_every_s: float = 60.0


_TINY_PRIOR = PriorConfig(hidden=64)
_TINY_CVAE = CVAEConfig(
    enc_hidden=(64,),
    dec_shared_hidden=(64,),
    shared_out=32,
    theta_hidden=(32,),
    rot_hidden=(16,),
    transl_hidden=(16,),
    label_hidden=(32,),
)
_TINY_CAPFIX = CapFixConfig(hidden=(64,))


def preset(stage: str, name: str = "default", **overrides):
    """The training config of `stage` ('prior' | 'cvae' | 'capfix') for preset `name`.

    'tiny': small widths (latent sizes kept), a few hundred steps, one thread, <= 1 min a stage.
    'default': the paper's architecture and hyper-parameters within the 2-core time budgets
    (prior 15 min, cVAE 30 min, CapFix 15 min). `overrides` replace fields (e.g. variant='c').
    """
    if name not in ("tiny", "default"):
        raise ValueError(f"unknown preset {name!r}; choose 'tiny' or 'default'")
    tiny = name == "tiny"
    if stage == "prior":
        base = (
            PriorTrainConfig(
                model=_TINY_PRIOR,
                max_steps=300,
                max_minutes=0.75,
                threads=1,
                log_every_s=2.0,
                checkpoint_every_s=10.0,
            )
            if tiny
            else PriorTrainConfig()
        )
    elif stage == "cvae":
        base = (
            CVAETrainConfig(
                model=_TINY_CVAE,
                lr=1e-3,
                max_steps=300,
                max_minutes=0.75,
                threads=1,
                log_every_s=2.0,
                checkpoint_every_s=10.0,
                val_pairs=50,
            )
            if tiny
            else CVAETrainConfig()
        )
    elif stage == "capfix":
        base = (
            CapFixTrainConfig(
                model=_TINY_CAPFIX,
                lr=1e-3,
                max_steps=200,
                max_minutes=0.75,
                threads=1,
                log_every_s=2.0,
                checkpoint_every_s=10.0,
            )
            if tiny
            else CapFixTrainConfig()
        )
    else:
        raise ValueError(f"unknown training stage {stage!r}; choose prior, cvae or capfix")
    if "variant" in overrides and stage == "cvae":
        v = overrides["variant"]
        if v not in CVAE_TRAIN_VARIANTS:
            raise ValueError(f"cVAE variant must be a, b, c or e (d = b + CapFix), got {v!r}")
        if v == "c" and "col_weight" not in overrides:
            overrides["col_weight"] = 30.0
    return dataclasses.replace(base, **overrides)


# ----------------------------------------------------------------------------- (de)serialise
def config_to_dict(cfg) -> dict:
    """A dataclass config as a JSON-able dict (nested configs included)."""
    return dataclasses.asdict(cfg)


def config_to_json(cfg) -> str:
    return json.dumps(config_to_dict(cfg), sort_keys=True)


def config_from_dict(cls, d: dict, where: str = "config"):
    """Rebuild `cls` from a dict, refusing unknown or ill-typed fields with a clear error.

    Missing fields take their defaults (a file written by an older minor version still loads).
    """
    if not isinstance(d, dict):
        raise ValueError(
            f"{where}: expected a JSON object for {cls.__name__}, got {type(d).__name__}"
        )
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - set(fields))
    if unknown:
        raise ValueError(
            f"{where}: unknown {cls.__name__} fields {unknown}; "
            f"expected a subset of {sorted(fields)}"
        )
    kwargs = {}
    for name, value in d.items():
        default = getattr(cls(), name)
        if dataclasses.is_dataclass(default):
            kwargs[name] = config_from_dict(type(default), value, f"{where}.{name}")
        elif isinstance(default, tuple) and "str" in str(fields[name].type):
            if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
                raise ValueError(f"{where}.{name}: expected a list of strings, got {value!r}")
            kwargs[name] = tuple(value)
        elif isinstance(default, tuple):
            if not isinstance(value, (list, tuple)) or not all(
                isinstance(v, int) and not isinstance(v, bool) for v in value
            ):
                raise ValueError(f"{where}.{name}: expected a list of ints, got {value!r}")
            kwargs[name] = tuple(int(v) for v in value)
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                raise ValueError(f"{where}.{name}: expected true/false, got {value!r}")
            kwargs[name] = value
        elif isinstance(default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{where}.{name}: expected an int, got {value!r}")
            kwargs[name] = value
        elif isinstance(default, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{where}.{name}: expected a number, got {value!r}")
            kwargs[name] = float(value)
        elif isinstance(default, str):
            if not isinstance(value, str):
                raise ValueError(f"{where}.{name}: expected a string, got {value!r}")
            kwargs[name] = value
        else:  # pragma: no cover - every field type is listed above
            raise ValueError(f"{where}.{name}: unsupported field type")
    return cls(**kwargs)


def config_from_json(cls, text: str, where: str = "config"):
    try:
        d = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as e:
        raise ValueError(f"{where}: not valid JSON ({type(e).__name__}: {e})") from None
    return config_from_dict(cls, d, where)
