"""The cVAE of paper 4.2 at inference (numpy only).

Shapes (C-relative pair coordinates, `gnochi_core.body.relative`; 6D = the first two columns
of a rotation matrix, flattened C-order ``[r00, r01, r10, r11, r20, r21]``):

- theta_c_6d, theta_r_6d: (..., 23, 6) joints 1..23 of C and R
- r_r_6d: (..., 6) R's global rotation relative to C; t_r: (..., 3) R's pelvis in C's frame (m)
- z: (..., 128) latent

``Decoder(theta_c_6d, z) -> (theta_r_6d, r_r_6d, t_r)``: D_S on θ_C ⊕ z (266 values), then the
heads D_θ, D_r, D_t; the 6D outputs are Gram-Schmidt-normalized. ``Encoder(theta_c_6d,
theta_r_6d, r_r_6d, t_r) -> (mu, logvar)`` on {θ_C, θ_R, t_R, r_R} (285 values).

A label-conditioned cVAE (config ``labels``, variant e) takes one more input, ``label``
(..., L + 1): a one-hot over its L labels and "any" (`label_onehot`; None means "any"),
after θ_C in the decoder and last in the encoder; ``Decoder.label_probs(theta_c_6d)`` is
its classifier p(label | θ_C) over the L labels.
"""

from __future__ import annotations

import numpy as np

from gnochi_core.models.arch import cvae_mlps
from gnochi_core.models.config import ANY_LABEL, N_REL_JOINTS, THETA_DIM
from gnochi_core.models.npnn import MLP, as_float, gram_schmidt_6d, pair_input
from gnochi_core.models.weights_io import Weights

__all__ = ["Decoder", "Encoder", "load_cvae", "label_onehot", "label_index"]


def label_index(labels: tuple[str, ...], name: str) -> int:
    """The one-hot slot of label `name` ("any" is the last); ValueError lists the valid ones."""
    if name == ANY_LABEL:
        return len(labels)
    try:
        return labels.index(name)
    except ValueError:
        valid = ", ".join((ANY_LABEL,) + tuple(labels)) if labels else ANY_LABEL
        raise ValueError(f"unknown interaction {name!r}; these weights know: {valid}") from None


def label_onehot(labels: tuple[str, ...], idx, dtype=np.float32) -> np.ndarray:
    """(..., L + 1) one-hot rows of slot indices `idx` (..., ints in 0..L; L is "any")."""
    idx = np.asarray(idx, dtype=np.int64)
    if idx.size and (idx.min() < 0 or idx.max() > len(labels)):
        raise ValueError(f"label slots must lie in 0..{len(labels)}, got {idx.min()}..{idx.max()}")
    return np.eye(len(labels) + 1, dtype=dtype)[idx]


def _label_input(cfg, label, lead: tuple, dtype) -> np.ndarray | None:
    """The label part of a network input: None without labels, else (*lead, L + 1)."""
    if not cfg.labels:
        if label is not None:
            raise ValueError("these cVAE weights are not label-conditioned: pass no label")
        return None
    if label is None:
        return np.broadcast_to(
            label_onehot(cfg.labels, len(cfg.labels), dtype), lead + (cfg.label_dim,)
        )
    lab = as_float("label", label, (cfg.label_dim,), dtype)
    return np.broadcast_to(lab, lead + (cfg.label_dim,))


def _mlps(weights: Weights, names: tuple[str, ...], dtype) -> dict[str, MLP]:
    cfg = weights.config
    specs = {p: (d, f) for p, d, f in cvae_mlps(cfg)}
    return {
        n: MLP(weights.arrays, n, specs[n][0], specs[n][1], cfg.leaky_slope, dtype) for n in names
    }


class Decoder:
    """D: (θ_C, z) -> (θ̂_R, r̂_R, t̂_R). Weights preconverted once; any leading batch shape."""

    def __init__(self, weights: Weights, dtype=np.float32):
        if weights.kind != "cvae":
            raise ValueError(f"Decoder needs cvae weights, got {weights.kind}")
        self.config = weights.config
        self.dtype = np.dtype(dtype)
        self.latent = self.config.latent
        names = ("dec_shared", "dec_theta", "dec_rot", "dec_transl")
        m = _mlps(weights, names + (("label_net",) if self.config.labels else ()), dtype)
        self._shared, self._theta, self._rot, self._transl = (m[n] for n in names)
        self._classifier = m.get("label_net")
        # the first layer (266 (+ L + 1), H), split into its θ_C, label and z parts
        self._W0 = self._shared.layers[0].W
        k = THETA_DIM + self.config.label_dim
        self._Wc = np.ascontiguousarray(self._W0[:THETA_DIM])
        self._Wl = np.ascontiguousarray(self._W0[THETA_DIM:k]) if self.config.labels else None
        self._Wz = np.ascontiguousarray(self._W0[k:])

    @property
    def labels(self) -> tuple[str, ...]:
        """The interaction vocabulary (empty when not label-conditioned); "any" is implied."""
        return tuple(self.config.labels)

    def label_probs(self, theta_c_6d) -> np.ndarray:
        """p(label | θ_C): (..., L) softmax over the labels (not "any")."""
        if self._classifier is None:
            raise ValueError("these cVAE weights are not label-conditioned: no label classifier")
        c = as_float("theta_c_6d", theta_c_6d, (N_REL_JOINTS, 6), self.dtype)
        logits = self._classifier(c.reshape(c.shape[:-2] + (THETA_DIM,))).astype(np.float64)
        logits -= logits.max(-1, keepdims=True)
        p = np.exp(logits)
        return p / p.sum(-1, keepdims=True)

    @property
    def input_dim(self) -> int:
        return self._shared.n_in

    def __call__(self, theta_c_6d, z, label=None):
        """theta_c_6d (..., 23, 6), z (..., latent), label (..., L + 1) or None ("any", for
        labelled weights); batch shapes broadcast.

        Returns (theta_r_6d (..., 23, 6), r_r_6d (..., 6), t_r (..., 3)).
        """
        c = as_float("theta_c_6d", theta_c_6d, (N_REL_JOINTS, 6), self.dtype)
        z = as_float("z", z, (self.latent,), self.dtype)
        c = c.reshape(c.shape[:-2] + (THETA_DIM,))
        lead = np.broadcast_shapes(c.shape[:-1], z.shape[:-1])
        # First layer without materialising the concatenation: θ_C W_c (+ label W_l) + z W_z + b.
        c2 = c.reshape(-1, THETA_DIM)
        z2 = z.reshape(-1, self.latent)
        h = (c2 @ self._Wc).reshape(c.shape[:-1] + (-1,)) + (z2 @ self._Wz).reshape(
            z.shape[:-1] + (-1,)
        )
        lab = _label_input(self.config, label, lead, self.dtype)
        if lab is not None:
            h = h + (lab.reshape(-1, self.config.label_dim) @ self._Wl).reshape(lead + (-1,))
        h = h.reshape(-1, h.shape[-1])
        h += self._shared.layers[0].b
        np.maximum(h, self._shared.slope * h, out=h)
        for i, layer in enumerate(self._shared.layers[1:], 1):
            h = layer(h)
            if i < len(self._shared.layers) - 1 or self._shared.final_activation:
                np.maximum(h, self._shared.slope * h, out=h)
        theta = gram_schmidt_6d(self._theta(h).reshape(-1, N_REL_JOINTS, 6))
        rot = gram_schmidt_6d(self._rot(h))
        transl = self._transl(h)
        return (
            theta.reshape(lead + (N_REL_JOINTS, 6)),
            rot.reshape(lead + (6,)),
            transl.reshape(lead + (3,)),
        )


class Encoder:
    """E: (θ_C, θ_R, r_R, t_R) -> (μ, log σ²), each (..., latent)."""

    def __init__(self, weights: Weights, dtype=np.float32):
        if weights.kind != "cvae":
            raise ValueError(f"Encoder needs cvae weights, got {weights.kind}")
        self.config = weights.config
        self.dtype = np.dtype(dtype)
        m = _mlps(weights, ("enc_shared", "enc_mu", "enc_logvar"), dtype)
        self._shared, self._mu, self._logvar = m["enc_shared"], m["enc_mu"], m["enc_logvar"]

    def __call__(self, theta_c_6d, theta_r_6d, r_r_6d, t_r, label=None):
        x, lead = pair_input(theta_c_6d, theta_r_6d, r_r_6d, t_r, self.dtype, rot_first=False)
        lab = _label_input(self.config, label, lead, self.dtype)
        if lab is not None:
            x = np.concatenate([x, lab], axis=-1)
        h = self._shared(x)
        return self._mu(h), self._logvar(h)


def load_cvae(path, dtype=np.float32) -> tuple[Encoder, Decoder]:
    from gnochi_core.models.weights_io import load_weights

    w = load_weights(path, "cvae")
    return Encoder(w, dtype), Decoder(w, dtype)
