"""Numpy inference layers: dense layers, MLPs and the 6D Gram-Schmidt, no torch.

Weights are converted once, at construction, to contiguous (in, out) matrices in the chosen
dtype (float32 or float64), so a call is a few matmuls with no per-call conversion. Every
callable takes any leading batch shape.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Dense", "MLP", "leaky_relu_", "gram_schmidt_6d", "rot6d_to_matrix", "as_float"]


def as_float(name: str, x, trailing: tuple[int, ...], dtype) -> np.ndarray:
    """`x` as a `dtype` array with the given trailing shape, or a ValueError naming it."""
    a = np.asarray(x, dtype=dtype)
    n = len(trailing)
    if a.ndim < n or a.shape[a.ndim - n :] != trailing:
        want = "(..., " + ", ".join(map(str, trailing)) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {a.shape}")
    return a


def leaky_relu_(x: np.ndarray, slope: float) -> np.ndarray:
    """In-place LeakyReLU (slope < 1): max(x, slope * x)."""
    return np.maximum(x, slope * x, out=x)


class Dense:
    """y = x @ W + b from a torch Linear's weight (out, in) and bias (out,)."""

    __slots__ = ("W", "b")

    def __init__(self, weight: np.ndarray, bias: np.ndarray, dtype=np.float32):
        self.W = np.ascontiguousarray(np.asarray(weight, dtype=np.float64).T, dtype=dtype)
        self.b = np.ascontiguousarray(bias, dtype=dtype)

    @property
    def n_in(self) -> int:
        return self.W.shape[0]

    @property
    def n_out(self) -> int:
        return self.W.shape[1]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        y = x @ self.W
        y += self.b
        return y


class MLP:
    """Dense layers with LeakyReLU between them (and after the last if `final_activation`).

    Built from a state dict laid out as a torch ``nn.Sequential`` of Linear/LeakyReLU:
    layer i is ``f"{prefix}.{2*i}.weight"`` / ``.bias`` (see `arch`).
    """

    def __init__(
        self,
        arrays: dict,
        prefix: str,
        dims: tuple[int, ...],
        final_activation: bool,
        slope: float,
        dtype=np.float32,
    ):
        self.layers = [
            Dense(arrays[f"{prefix}.{2 * i}.weight"], arrays[f"{prefix}.{2 * i}.bias"], dtype)
            for i in range(len(dims) - 1)
        ]
        self.final_activation = final_activation
        self.slope = float(slope)
        self.dtype = np.dtype(dtype)

    @property
    def n_in(self) -> int:
        return self.layers[0].n_in

    @property
    def n_out(self) -> int:
        return self.layers[-1].n_out

    def __call__(self, x: np.ndarray) -> np.ndarray:
        lead = x.shape[:-1]
        h = x.reshape(-1, x.shape[-1]) if x.ndim != 2 else x
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            h = layer(h)
            if i < last or self.final_activation:
                leaky_relu_(h, self.slope)
        return h.reshape(lead + (h.shape[-1],))


def gram_schmidt_6d(x: np.ndarray) -> np.ndarray:
    """(..., 6) raw 6D (C-order 3x2 block) -> (..., 6) the first two columns of the rotation
    Gram-Schmidt recovers (Zhou et al. 2019), i.e. a normalized, valid 6D."""
    a1, a2 = x[..., 0::2], x[..., 1::2]
    tiny = np.finfo(x.dtype).tiny if x.dtype.kind == "f" else 1e-300
    b1 = a1 / np.maximum(np.sqrt(np.sum(a1 * a1, axis=-1, keepdims=True)), tiny)
    a2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = a2 / np.maximum(np.sqrt(np.sum(a2 * a2, axis=-1, keepdims=True)), tiny)
    out = np.empty_like(x)
    out[..., 0::2] = b1
    out[..., 1::2] = b2
    return out


def rot6d_to_matrix(x: np.ndarray) -> np.ndarray:
    """(..., 6) 6D -> (..., 3, 3) rotation matrices (Gram-Schmidt; columns b1, b2, b1 x b2)."""
    g = gram_schmidt_6d(x)
    b1, b2 = g[..., 0::2], g[..., 1::2]
    return np.stack([b1, b2, np.cross(b1, b2)], axis=-1)


def pair_input(
    theta_c_6d, theta_r_6d, r_r_6d, t_r, dtype, *, rot_first: bool
) -> tuple[np.ndarray, tuple]:
    """Validate and concatenate (θ_C, θ_R, and R's rotation / translation) into one (..., 285)
    network input, broadcasting batch shapes. rot_first: r_R before t_R (CapFix's order, 4.3)
    or after it (the cVAE encoder's order, 4.2). Returns (x, leading batch shape)."""
    n, d = 23, 23 * 6
    c = as_float("theta_c_6d", theta_c_6d, (n, 6), dtype)
    r = as_float("theta_r_6d", theta_r_6d, (n, 6), dtype)
    rr = as_float("r_r_6d", r_r_6d, (6,), dtype)
    t = as_float("t_r", t_r, (3,), dtype)
    lead = np.broadcast_shapes(c.shape[:-2], r.shape[:-2], rr.shape[:-1], t.shape[:-1])
    tail = [np.broadcast_to(rr, lead + (6,)), np.broadcast_to(t, lead + (3,))]
    x = np.concatenate(
        [
            np.broadcast_to(c.reshape(c.shape[:-2] + (d,)), lead + (d,)),
            np.broadcast_to(r.reshape(r.shape[:-2] + (d,)), lead + (d,)),
            *(tail if rot_first else tail[::-1]),
        ],
        axis=-1,
    )
    return x, lead
