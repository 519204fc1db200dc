"""The pose prior at inference (numpy only): encode, decode, sample, energy, projection.

A VAE over SMPL's 21 body joints with VPoser v2's layout (`config.PriorConfig`): the open
prior trained on our data set (`gnochi train prior`), or the official VPoser v2 when the
user supplies one (`$GNOCHI_VPOSER_PATH`, converted by `vposer.load_vposer_checkpoint`).

Shapes: axis_angle (..., 21, 3) radians, parent-local, joints 1..21 in SMPL order;
z (..., latent). The encoder's scale is softplus(logvar-head) as in VPoser v2, so
``logvar = 2 log(scale)`` and the prior energy is the KL to N(0, I)::

    energy = 1/2 Σ (exp(logvar) + μ² - 1 - logvar)

`project_pose` (= decode(encode_mean(x))) is the augmentation projection of paper 3.1.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from gnochi_core.body.rotations import matrix_to_axis_angle
from gnochi_core.models.npnn import Dense, as_float, gram_schmidt_6d, leaky_relu_, rot6d_to_matrix
from gnochi_core.models.weights_io import Weights, default_weights_dir, load_weights

__all__ = ["PosePrior", "load_prior", "project_pose", "prior_energy", "VPOSER_ENV"]

VPOSER_ENV = "GNOCHI_VPOSER_PATH"


def _log_softplus(h: np.ndarray) -> np.ndarray:
    """log(softplus(h)), stable for very negative h (where it tends to h)."""
    return np.where(h < -20.0, h, np.log(np.logaddexp(0.0, np.maximum(h, -20.0))))


class PosePrior:
    """Numpy VPoser-style prior built from validated `Weights` (kind 'prior').

    Batch-norm layers are folded into the following linear layers and the two consecutive
    linear layers of the VPoser v2 encoder into one, once, at construction.
    """

    def __init__(self, weights: Weights, dtype=np.float32):
        if weights.kind != "prior":
            raise ValueError(f"PosePrior needs prior weights, got {weights.kind}")
        self.config = cfg = weights.config
        self.meta = weights.meta
        self.dtype = np.dtype(dtype)
        self.slope = cfg.leaky_slope
        self.latent = cfg.latent
        self.num_joints = cfg.num_joints
        a = {k: np.asarray(v, dtype=np.float64) for k, v in weights.arrays.items()}

        def bn(prefix):
            s = a[f"{prefix}.weight"] / np.sqrt(a[f"{prefix}.running_var"] + cfg.bn_eps)
            return s, a[f"{prefix}.bias"] - a[f"{prefix}.running_mean"] * s

        def fold(bn_prefix, lin_prefix):  # Linear(BN(x)) as one Linear
            s, c = bn(bn_prefix)
            W, b = a[f"{lin_prefix}.weight"], a[f"{lin_prefix}.bias"]
            return W * s[None, :], W @ c + b

        W1, b1 = fold("encoder_net.1", "encoder_net.2")
        W6, b6 = fold("encoder_net.4", "encoder_net.6")
        W7, b7 = a["encoder_net.7.weight"], a["encoder_net.7.bias"]
        Wh = np.concatenate([a["encoder_net.8.mu.weight"], a["encoder_net.8.logvar.weight"]], 0)
        bh = np.concatenate([a["encoder_net.8.mu.bias"], a["encoder_net.8.logvar.bias"]], 0)
        self._enc = [
            Dense(W1, b1, dtype),
            Dense(W7 @ W6, W7 @ b6 + b7, dtype),
            Dense(Wh, bh, dtype),
        ]
        self._dec = [
            Dense(a[f"decoder_net.{i}.weight"], a[f"decoder_net.{i}.bias"], dtype)
            for i in (0, 3, 5)
        ]

    # ------------------------------------------------------------------ encoder
    def encode(self, axis_angle) -> tuple[np.ndarray, np.ndarray]:
        """axis_angle (..., 21, 3) -> (mu (..., latent), logvar (..., latent))."""
        x = as_float("axis_angle", axis_angle, (self.num_joints, 3), self.dtype)
        lead = x.shape[:-2]
        h = x.reshape(-1, self.num_joints * 3)
        h = leaky_relu_(self._enc[0](h), self.slope)
        h = self._enc[2](self._enc[1](h))
        mu, hv = h[:, : self.latent], h[:, self.latent :]
        logvar = 2.0 * _log_softplus(hv)
        return mu.reshape(lead + (self.latent,)), logvar.reshape(lead + (self.latent,))

    def encode_mean(self, axis_angle) -> np.ndarray:
        return self.encode(axis_angle)[0]

    def energy(self, axis_angle) -> np.ndarray:
        """(..., 21, 3) -> (...,) the latent prior energy 1/2 Σ(exp(lv) + μ² - 1 - lv)."""
        mu, lv = self.encode(axis_angle)
        return 0.5 * np.sum(np.exp(lv) + mu * mu - 1.0 - lv, axis=-1)

    # ------------------------------------------------------------------ decoder
    def decode_6d(self, z) -> np.ndarray:
        """z (..., latent) -> (..., 21, 6) Gram-Schmidt-normalized 6D."""
        z = as_float("z", z, (self.latent,), self.dtype)
        lead = z.shape[:-1]
        h = z.reshape(-1, self.latent)
        h = leaky_relu_(self._dec[0](h), self.slope)
        h = leaky_relu_(self._dec[1](h), self.slope)
        h = self._dec[2](h).reshape(lead + (self.num_joints, 6))
        return gram_schmidt_6d(h)

    def decode(self, z) -> np.ndarray:
        """z (..., latent) -> axis_angle (..., 21, 3)."""
        return matrix_to_axis_angle(rot6d_to_matrix(self.decode_6d(z)).astype(np.float64))

    def sample(self, n: int, seed=None) -> np.ndarray:
        """n poses decoded from z ~ N(0, I): (n, 21, 3). `seed`: int, Generator or None."""
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        return self.decode(rng.standard_normal((int(n), self.latent)))

    def project(self, axis_angle) -> np.ndarray:
        """decode(encode_mean(x)): the nearest pose the prior considers plausible, (..., 21, 3)."""
        return self.decode(self.encode_mean(axis_angle))


# ----------------------------------------------------------------------------- loading
def default_prior_path() -> Path:
    return default_weights_dir() / "prior.npz"


def load_prior(spec: str | os.PathLike | None = None, dtype=np.float32) -> PosePrior:
    """The pose prior for `spec`:

    - None: the official VPoser at ``$GNOCHI_VPOSER_PATH`` when set, else the shipped open prior
    - "open": the shipped open prior; "vposer": ``$GNOCHI_VPOSER_PATH`` (must be set)
    - a path: a prior ``.npz`` (gnochi-weights/1), or a VPoser v2 checkpoint (.ckpt/.pt/.pth,
      needs torch; loaded with weights_only=True and strict=True)

    Cached per (path, mtime, dtype).
    """
    if spec is None:
        spec = os.environ.get(VPOSER_ENV, "").strip() or "open"
    if str(spec) == "vposer":
        spec = os.environ.get(VPOSER_ENV, "").strip()
        if not spec:
            raise FileNotFoundError(
                f"the official VPoser needs ${VPOSER_ENV} (a VPoser v2 .ckpt), "
                "which is not set; see assets_readme.md"
            )
    path = default_prior_path() if str(spec) == "open" else Path(spec).expanduser()
    if not path.is_file():
        raise FileNotFoundError(
            f"pose prior not found: {path}; train one with "
            "`gnochi train prior --data D --out W` or set $" + VPOSER_ENV
        )
    st = path.stat()
    return _load_prior_cached(str(path.resolve()), st.st_mtime_ns, np.dtype(dtype).str)


@functools.lru_cache(maxsize=8)
def _load_prior_cached(path: str, mtime_ns: int, dtype: str) -> PosePrior:
    del mtime_ns
    p = Path(path)
    if p.suffix.lower() == ".npz":
        w = load_weights(p, "prior")
    else:
        from gnochi_core.models.vposer import load_vposer_checkpoint

        w = load_vposer_checkpoint(p)
    return PosePrior(w, dtype=np.dtype(dtype))


def project_pose(axis_angle, prior: PosePrior | None = None) -> np.ndarray:
    """Project poses onto the prior: decode(encode_mean(x)) on the 21 body joints.

    axis_angle: (..., 24, 3) full SMPL poses (joints 0, 22, 23 are kept as they are) or
    (..., 21, 3) body joints. Returns float64 of the same shape. `prior` defaults to
    `load_prior()` (VPoser when $GNOCHI_VPOSER_PATH is set, else the open prior).
    """
    prior = prior or load_prior()
    x = np.asarray(axis_angle, dtype=np.float64)
    if x.ndim >= 2 and x.shape[-2:] == (24, 3):
        out = x.copy()
        out[..., 1:22, :] = prior.project(x[..., 1:22, :])
        return out
    if x.ndim >= 2 and x.shape[-2:] == (21, 3):
        return prior.project(x)
    raise ValueError(f"axis_angle: expected (..., 24, 3) or (..., 21, 3), got {x.shape}")


def prior_energy(axis_angle, prior: PosePrior | None = None) -> np.ndarray:
    """Prior energy of (..., 24, 3) or (..., 21, 3) poses (the paper's "VPoser" column)."""
    prior = prior or load_prior()
    x = np.asarray(axis_angle, dtype=np.float64)
    if x.ndim >= 2 and x.shape[-2:] == (24, 3):
        x = x[..., 1:22, :]
    return prior.energy(x).astype(np.float64)
