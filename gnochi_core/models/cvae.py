"""The cVAE of paper 4.2 at inference (numpy only).

Shapes (C-relative pair coordinates, `gnochi_core.body.relative`; 6D = the first two columns
of a rotation matrix, flattened C-order ``[r00, r01, r10, r11, r20, r21]``):

- theta_c_6d, theta_r_6d: (..., 23, 6) joints 1..23 of C and R
- r_r_6d: (..., 6) R's global rotation relative to C; t_r: (..., 3) R's pelvis in C's frame (m)
- z: (..., 128) latent

``Decoder(theta_c_6d, z) -> (theta_r_6d, r_r_6d, t_r)``: D_S on θ_C ⊕ z (266 values), then the
heads D_θ, D_r, D_t; the 6D outputs are Gram-Schmidt-normalized. ``Encoder(theta_c_6d,
theta_r_6d, r_r_6d, t_r) -> (mu, logvar)`` on {θ_C, θ_R, t_R, r_R} (285 values).
"""

from __future__ import annotations

import numpy as np

from gnochi_core.models.arch import cvae_mlps
from gnochi_core.models.config import N_REL_JOINTS, THETA_DIM
from gnochi_core.models.npnn import MLP, as_float, gram_schmidt_6d, pair_input
from gnochi_core.models.weights_io import Weights

__all__ = ["Decoder", "Encoder", "load_cvae"]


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
        m = _mlps(weights, ("dec_shared", "dec_theta", "dec_rot", "dec_transl"), dtype)
        self._shared, self._theta, self._rot, self._transl = (
            m["dec_shared"],
            m["dec_theta"],
            m["dec_rot"],
            m["dec_transl"],
        )
        self._W0 = self._shared.layers[0].W  # (266, H): split into the θ_C and z parts
        self._Wc = np.ascontiguousarray(self._W0[:THETA_DIM])
        self._Wz = np.ascontiguousarray(self._W0[THETA_DIM:])

    @property
    def input_dim(self) -> int:
        return self._shared.n_in

    def __call__(self, theta_c_6d, z):
        """theta_c_6d (..., 23, 6), z (..., latent); batch shapes broadcast.

        Returns (theta_r_6d (..., 23, 6), r_r_6d (..., 6), t_r (..., 3)).
        """
        c = as_float("theta_c_6d", theta_c_6d, (N_REL_JOINTS, 6), self.dtype)
        z = as_float("z", z, (self.latent,), self.dtype)
        c = c.reshape(c.shape[:-2] + (THETA_DIM,))
        lead = np.broadcast_shapes(c.shape[:-1], z.shape[:-1])
        # First layer without materialising the concatenation: θ_C W_c + z W_z + b.
        c2 = c.reshape(-1, THETA_DIM)
        z2 = z.reshape(-1, self.latent)
        h = (c2 @ self._Wc).reshape(c.shape[:-1] + (-1,)) + (z2 @ self._Wz).reshape(
            z.shape[:-1] + (-1,)
        )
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

    def __call__(self, theta_c_6d, theta_r_6d, r_r_6d, t_r):
        x, _ = pair_input(theta_c_6d, theta_r_6d, r_r_6d, t_r, self.dtype, rot_first=False)
        h = self._shared(x)
        return self._mu(h), self._logvar(h)


def load_cvae(path, dtype=np.float32) -> tuple[Encoder, Decoder]:
    from gnochi_core.models.weights_io import load_weights

    w = load_weights(path, "cvae")
    return Encoder(w, dtype), Decoder(w, dtype)
