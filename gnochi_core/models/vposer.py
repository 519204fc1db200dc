"""Load an official VPoser v2 checkpoint the user supplies (``$GNOCHI_VPOSER_PATH``); needs torch.

VPoser is non-commercial and registration-only: it is never shipped or downloaded here.
The file is read with ``torch.load(weights_only=True)`` and loaded into `VPoserPrior`
with ``strict=True``; the parameters then run in the numpy `prior.PosePrior` unchanged.
Accepted files: the PyTorch Lightning checkpoint (``V02_05_epoch=*.ckpt``, a dict whose
``state_dict`` keys start with ``vp_model.``) or a plain state dict.
"""

from __future__ import annotations

from pathlib import Path

from gnochi_core.models.config import PriorConfig
from gnochi_core.models.weights_io import Weights

_PREFIXES = ("vp_model.", "model.", "module.")


def _strip(state: dict) -> dict:
    out = {}
    for k, v in state.items():
        for p in _PREFIXES:
            if k.startswith(p):
                k = k[len(p) :]
                break
        out[k] = v
    return out


def load_vposer_checkpoint(path: str | Path) -> Weights:
    """Read a VPoser v2 checkpoint into validated prior `Weights` (config source 'vposer-v2')."""
    import pickle

    import torch

    from gnochi_core.models.nets_torch import VPoserPrior, to_arrays

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"VPoser checkpoint not found: {path}")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        raise ValueError(
            f"{path}: torch.load(weights_only=True) refused the file ({str(e).splitlines()[0]}). "
            'If you trust it, extract the bare state dict once: python -c "import torch; '
            f"torch.save(torch.load('{path}', weights_only=False)['state_dict'], 'vposer_v2.pt')\" "
            "and point $GNOCHI_VPOSER_PATH at vposer_v2.pt"
        ) from None
    state = obj.get("state_dict", obj) if isinstance(obj, dict) else None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"{path}: not a VPoser v2 checkpoint or state dict")
    state = {
        k: v for k, v in _strip(state).items() if k.startswith(("encoder_net.", "decoder_net."))
    }
    try:
        hidden, n_in = state["encoder_net.2.weight"].shape
        latent = state["encoder_net.8.mu.weight"].shape[0]
    except KeyError as e:
        raise ValueError(
            f"{path}: no VPoser v2 encoder weights (missing {e}); is this VPoser v2?"
        ) from None
    if n_in != 63:
        raise ValueError(f"{path}: VPoser input has {n_in} features, expected 63 (21 joints x 3)")
    cfg = PriorConfig(hidden=int(hidden), latent=int(latent), source="vposer-v2")
    model = VPoserPrior(cfg)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise ValueError(f"{path}: does not match VPoser v2's layout: {e}") from None
    return Weights(
        kind="prior",
        config=cfg,
        arrays=to_arrays(model),
        meta={"source": "vposer-v2", "file": str(path)},
        path=str(path),
    )
