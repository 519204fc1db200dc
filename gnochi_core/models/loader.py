"""`load_models`: the numpy-only inference bundle (prior, cVAE encoder/decoder, CapFix, D_T).

A weights folder (what `gnochi train ... --out W` writes, and what ships in
``gnochi_core/assets/weights/``) holds::

    prior.npz      the pose prior (kind "prior")
    cvae.npz       the cVAE of variants b and d (augmented data, L_rec + L_KL)
    cvae_a.npz     variant a (base pairs only)            - optional, for the ablation
    cvae_c.npz     variant c (augmented, + L_col)          - optional, for the ablation
    capfix.npz     CapFix trained on cvae.npz's decoder, with D_T (variant d)
    cvae_e.npz     variant e: the label-conditioned cVAE (augmented, + interaction labels)
    capfix_e.npz   CapFix trained on cvae_e.npz's decoder (variant e = cvae_e + capfix_e)

No torch is imported here or by anything this module imports.
"""

from __future__ import annotations

import functools
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gnochi_core.models.capfix import CapFix
from gnochi_core.models.cvae import Decoder, Encoder
from gnochi_core.models.prior import PosePrior
from gnochi_core.models.weights_io import default_weights_dir, load_weights

__all__ = [
    "Models",
    "load_models",
    "default_variant",
    "VARIANT_FILES",
    "variant_file",
    "capfix_file",
]

log = logging.getLogger(__name__)

#: cVAE weights file of each variant (d = b's cVAE + CapFix; e = the labelled cVAE + its CapFix).
VARIANT_FILES = {
    "a": "cvae_a.npz",
    "b": "cvae.npz",
    "c": "cvae_c.npz",
    "d": "cvae.npz",
    "e": "cvae_e.npz",
}
#: CapFix weights file of the variants that apply one.
CAPFIX_FILES = {"d": "capfix.npz", "e": "capfix_e.npz"}


def variant_file(variant: str) -> str:
    try:
        return VARIANT_FILES[variant]
    except KeyError:
        raise ValueError(f"unknown variant {variant!r}; expected one of a, b, c, d, e") from None


def capfix_file(cvae_name: str) -> str:
    """The CapFix file trained on the cVAE file `cvae_name` ("cvae.npz" -> "capfix.npz")."""
    stem = Path(cvae_name).stem
    return "capfix" + stem[len("cvae") :] + ".npz" if stem.startswith("cvae") else "capfix.npz"


@dataclass(frozen=True)
class Models:
    """What inference needs. `capfix` and `prior` are None when the folder has none.

    decoder(theta_c_6d (..., 23, 6), z (..., 128)) -> (theta_r_6d (..., 23, 6), r_r_6d (..., 6),
    t_r (..., 3)); capfix(theta_c_6d, theta_r_6d, r_r_6d, t_r) -> theta_r_6d (..., 23, 6);
    prior.energy(axis_angle (..., 21, 3)) -> (...,).
    """

    decoder: Decoder
    encoder: Encoder
    capfix: CapFix | None
    prior: PosePrior | None
    variant: str
    configs: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    path: str = ""

    @property
    def D_T(self) -> np.ndarray | None:
        return None if self.capfix is None else self.capfix.D_T

    @property
    def latent(self) -> int:
        return self.decoder.latent

    @property
    def labels(self) -> tuple[str, ...]:
        """The cVAE's interaction vocabulary (empty when it is not label-conditioned)."""
        return self.decoder.labels

    def draw_labels(
        self, theta_c_6d, n: int, rng, mode: str = "classifier", among=None
    ) -> np.ndarray:
        """(n,) label slots for n samples of "any" to one C (theta_c_6d (23, 6)): draws from
        p(label | θ_C) with `mode` "classifier", else the "any" slot (the last); all "any"
        (0) for weights without labels. among: label names to draw from instead (p(label |
        θ_C) renormalized over them, whatever the mode). rng: a numpy Generator."""
        labels = self.labels
        if not labels or (mode != "classifier" and not among):
            return np.full(n, len(labels), dtype=np.int64)
        p = np.asarray(self.decoder.label_probs(theta_c_6d), dtype=np.float64)
        if among:
            unknown = [a for a in among if a not in labels]
            if unknown:
                raise ValueError(f"unknown labels {unknown}; valid labels: {', '.join(labels)}")
            mask = np.array([name in among for name in labels])
            p = np.where(mask, p, 0.0)
            p = p / p.sum() if p.sum() > 0 else mask / mask.sum()
        return rng.choice(len(labels), size=n, p=p).astype(np.int64)

    def label_input(self, slots):
        """The decoder's one-hot label input for label slots (None for weights without labels)."""
        if not self.labels:
            return None
        from gnochi_core.models.cvae import label_onehot

        return label_onehot(self.labels, slots)

    def react(self, theta_c_6d, z, fix: bool = True, label=None):
        """Decode reactions, then apply CapFix when `fix` (and one is loaded).

        theta_c_6d (..., 23, 6), z (..., latent), label (..., L + 1) one-hot or None ("any";
        labelled weights only) -> (theta_r_6d, r_r_6d, t_r) as the decoder.
        """
        theta, rot, transl = self.decoder(theta_c_6d, z, label)
        if fix and self.capfix is not None:
            theta = self.capfix(theta_c_6d, theta, rot, transl)
        return theta, rot, transl


def default_variant(path_or_dir=None) -> str:
    """The variant inference uses from a weights folder (default: the shipped one): e when it
    holds the label-conditioned cvae_e.npz, else d."""
    p = Path(path_or_dir).expanduser() if path_or_dir is not None else default_weights_dir()
    if p.suffix.lower() == ".npz":
        return "e" if p.name == VARIANT_FILES["e"] else "d"
    return "e" if (p / VARIANT_FILES["e"]).is_file() else "d"


def load_models(
    path_or_dir: str | os.PathLike | None = None, dtype=np.float32, variant: str = "d"
) -> Models:
    """Load the numpy inference models from a weights folder (default: `default_weights_dir`).

    variant: 'd' (cvae.npz + capfix.npz; the shipped default), 'b' (cvae.npz, no CapFix),
    'a' or 'c' (cvae_a.npz / cvae_c.npz, no CapFix), 'e' (cvae_e.npz + capfix_e.npz, label-
    conditioned). A path to a ``.npz`` cVAE file is also accepted: its folder supplies
    prior.npz and (variants d, e) the CapFix trained on it (`capfix_file`). Results are cached per
    folder, file times, dtype and variant; treat them as read-only.
    """
    variant_file(variant)
    p = Path(path_or_dir).expanduser() if path_or_dir is not None else default_weights_dir()
    if p.suffix.lower() == ".npz":
        folder, cvae_path = p.parent, p
    else:
        folder, cvae_path = p, p / variant_file(variant)
    if not folder.is_dir():
        raise FileNotFoundError(
            f"weights folder not found: {folder}; train with `gnochi train "
            "prior|cvae|capfix --data D --out W`, or reinstall gnochi"
        )
    if not cvae_path.is_file():
        raise FileNotFoundError(
            f"no cVAE weights for variant {variant}: {cvae_path} is missing; "
            f"train it with `gnochi train cvae --variant {'b' if variant == 'd' else variant} "
            f"--data D --out {folder}`"
        )
    files = [cvae_path, folder / "prior.npz", folder / capfix_file(cvae_path.name)]
    stamps = tuple(f.stat().st_mtime_ns if f.is_file() else 0 for f in files)
    return _load_cached(
        str(cvae_path.resolve()), str(folder.resolve()), stamps, np.dtype(dtype).str, variant
    )


@functools.lru_cache(maxsize=8)
def _load_cached(cvae_path: str, folder: str, stamps: tuple, dtype: str, variant: str) -> Models:
    del stamps
    dt = np.dtype(dtype)
    folder_p = Path(folder)
    cw = load_weights(cvae_path, "cvae")
    configs, meta = {"cvae": cw.config}, {"cvae": cw.meta}
    prior = None
    if (folder_p / "prior.npz").is_file():
        pw = load_weights(folder_p / "prior.npz", "prior")
        prior = PosePrior(pw, dt)
        configs["prior"], meta["prior"] = pw.config, pw.meta
    capfix = None
    cf_path = folder_p / capfix_file(Path(cvae_path).name)
    if variant in CAPFIX_FILES and cf_path.is_file():
        fw = load_weights(cf_path, "capfix")
        trained_on = fw.meta.get("cvae_digest")
        if trained_on and trained_on != cw.digest():
            log.warning(
                "%s was trained on another cVAE (digest %s, this one is %s); retrain it "
                "with `gnochi train capfix`",
                cf_path,
                trained_on,
                cw.digest(),
            )
        capfix = CapFix(fw, dt)
        configs["capfix"], meta["capfix"] = fw.config, fw.meta
    elif variant in CAPFIX_FILES:
        log.warning(
            "%s has no %s: reactions will not be collision-fixed; "
            "train it with `gnochi train capfix --out %s`",
            folder_p,
            cf_path.name,
            folder_p,
        )
    return Models(
        decoder=Decoder(cw, dt),
        encoder=Encoder(cw, dt),
        capfix=capfix,
        prior=prior,
        variant=variant if variant != "d" or capfix is not None else "b",
        configs=configs,
        meta=meta,
        path=folder,
    )
