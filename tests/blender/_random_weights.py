"""Untrained weights with the shipped architecture (default configs, random init), written in
the real `gnochi-weights/1` format. The add-on tests use them through $GNOCHI_WEIGHTS while
no trained weights are shipped: the real Copilot runs end to end (decoder, CapFix, prior,
diagnostics), only its proposals are not meaningful. The decoder's output biases put R about
a metre in front of C, facing it, near its rest pose, so poses stay sane and measuring stays
quick. numpy only."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gnochi_core.models.arch import expected_shapes
from gnochi_core.models.config import CapFixConfig, CVAEConfig, PriorConfig
from gnochi_core.models.weights_io import save_weights

# Output biases of the decoder heads (pair coordinates: relative to C's root, facing +Z).
_BIASES = {
    "dec_theta.2.bias": np.tile([1.0, 0.0, 0.0, 1.0, 0.0, 0.0], 23),  # identity joints (6D)
    "dec_rot.2.bias": np.array([-1.0, 0.0, 0.0, 1.0, 0.0, 0.0]),  # turned 180 deg about Y
    "dec_transl.2.bias": np.array([0.0, 0.0, 1.0]),  # 1 m in front
}


def _arrays(kind: str, cfg, rng) -> dict:
    out = {}
    for name, shape in expected_shapes(kind, cfg).items():
        if kind == "cvae" and name in _BIASES:
            a = _BIASES[name]
        elif name.endswith("running_var"):
            a = np.ones(shape)
        elif name.endswith(("running_mean", ".bias")):
            a = np.zeros(shape)
        elif name.endswith("num_batches_tracked"):
            a = np.array(1, dtype=np.int64)
        elif name == "D_T":
            a = np.full(shape, 0.05)
        elif len(shape) == 2:  # Linear (out, in): variance-preserving; smaller for placement
            gain = 0.15 if name.startswith(("dec_transl.2", "dec_rot.2")) else 1.0
            a = rng.standard_normal(shape) * (gain / np.sqrt(shape[1]))
        else:  # BatchNorm weight
            a = np.ones(shape)
        out[name] = a
    return out


def write_random_weights(folder: str | Path, seed: int = 0) -> Path:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    meta = {"note": "untrained random init for tests (tests/blender/_random_weights.py)"}
    for kind, cfg, name in (
        ("prior", PriorConfig(), "prior.npz"),
        ("cvae", CVAEConfig(), "cvae.npz"),
        ("capfix", CapFixConfig(), "capfix.npz"),
    ):
        save_weights(folder / name, kind, cfg, _arrays(kind, cfg, rng), meta)
    return folder
