"""CapFix (paper 4.3) at inference (numpy only).

``CapFix(theta_c_6d, theta_r_6d, r_r_6d, t_r) -> theta_r_fixed_6d``: an MLP on
(θ_C, θ̂_R, r̂_R, t̂_R) (285 values) predicts Δθ (23 x 6); it is added to θ̂_R in 6D and the
sum is Gram-Schmidt-normalized. The global rotation r̂_R and translation t̂_R are never changed.
Shapes as in `cvae`: (..., 23, 6), (..., 23, 6), (..., 6), (..., 3); batch shapes broadcast.

``D_T`` (24, 24) is the capsule tolerance used to train it (saved with the weights).
"""

from __future__ import annotations

import numpy as np

from gnochi_core.models.arch import capfix_mlps
from gnochi_core.models.config import N_REL_JOINTS
from gnochi_core.models.npnn import MLP, gram_schmidt_6d, pair_input
from gnochi_core.models.weights_io import Weights

__all__ = ["CapFix"]


class CapFix:
    def __init__(self, weights: Weights, dtype=np.float32):
        if weights.kind != "capfix":
            raise ValueError(f"CapFix needs capfix weights, got {weights.kind}")
        self.config = weights.config
        self.meta = weights.meta
        self.dtype = np.dtype(dtype)
        ((prefix, dims, final),) = capfix_mlps(self.config)
        self._net = MLP(weights.arrays, prefix, dims, final, self.config.leaky_slope, dtype)
        self.D_T = np.asarray(weights.arrays["D_T"], dtype=np.float64)
        self.D_T.flags.writeable = False

    def delta(self, theta_c_6d, theta_r_6d, r_r_6d, t_r) -> np.ndarray:
        """The raw offsets Δθ (..., 23, 6)."""
        x, lead = pair_input(theta_c_6d, theta_r_6d, r_r_6d, t_r, self.dtype, rot_first=True)
        return self._net(x).reshape(lead + (N_REL_JOINTS, 6))

    def __call__(self, theta_c_6d, theta_r_6d, r_r_6d, t_r) -> np.ndarray:
        """Fixed reaction joints θ̂_R + Δθ, Gram-Schmidt-normalized: (..., 23, 6)."""
        d = self.delta(theta_c_6d, theta_r_6d, r_r_6d, t_r)
        return gram_schmidt_6d(d + np.asarray(theta_r_6d, dtype=self.dtype))
