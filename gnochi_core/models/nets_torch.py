"""Torch twins of the three networks, for training (and for tests of the numpy inference).

Each module is built from its config through the layouts in `arch`, so its state dict has
exactly the names and shapes a weights file holds; `to_weights` / `from_weights` move
parameters between a module and a validated `weights_io.Weights` (strict loading).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from gnochi_core.models.arch import capfix_mlps, cvae_mlps, expected_shapes
from gnochi_core.models.config import N_REL_JOINTS, THETA_DIM, CapFixConfig, CVAEConfig, PriorConfig
from gnochi_core.models.weights_io import Weights

IDENTITY_6D = (1.0, 0.0, 0.0, 1.0, 0.0, 0.0)


def mlp(dims: tuple[int, ...], final_activation: bool, slope: float) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2 or final_activation:
            layers.append(nn.LeakyReLU(slope))
    return nn.Sequential(*layers)


def gram_schmidt_6d(x: torch.Tensor) -> torch.Tensor:
    """(..., 6) raw 6D -> (..., 6) normalized (first two columns of the Gram-Schmidt rotation)."""
    a1, a2 = x[..., 0::2], x[..., 1::2]
    eps = torch.finfo(x.dtype).eps
    b1 = a1 / torch.linalg.vector_norm(a1, dim=-1, keepdim=True).clamp(min=eps)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / torch.linalg.vector_norm(a2, dim=-1, keepdim=True).clamp(min=eps)
    return torch.stack([b1, b2], -1).flatten(-2)


def rot6d_to_matrix(x: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3): columns b1, b2, b1 x b2."""
    g = gram_schmidt_6d(x)
    b1, b2 = g[..., 0::2], g[..., 1::2]
    return torch.stack([b1, b2, torch.linalg.cross(b1, b2, dim=-1)], -1)


def log_softplus(h: torch.Tensor) -> torch.Tensor:
    """log(softplus(h)), stable for very negative h."""
    return torch.where(h < -20.0, h, torch.log(F.softplus(h.clamp(min=-20.0))))


# ----------------------------------------------------------------------------- prior
class _NormalHead(nn.Module):
    def __init__(self, n_in: int, latent: int):
        super().__init__()
        self.mu = nn.Linear(n_in, latent)
        self.logvar = nn.Linear(n_in, latent)  # VPoser v2's name; its output goes through softplus

    def forward(self, x):
        return self.mu(x), self.logvar(x)


class VPoserPrior(nn.Module):
    """VPoser v2's layout (state-dict compatible with the official checkpoint).

    encode(aa (B, 21, 3)) -> (mu, logvar); decode_6d(z) -> (B, 21, 6) normalized 6D.
    """

    def __init__(self, cfg: PriorConfig):
        super().__init__()
        self.config = cfg
        n, h, z = cfg.num_joints * 3, cfg.hidden, cfg.latent
        s, eps = cfg.leaky_slope, cfg.bn_eps
        self.encoder_net = nn.Sequential(
            nn.Flatten(),
            nn.BatchNorm1d(n, eps=eps),
            nn.Linear(n, h),
            nn.LeakyReLU(s),
            nn.BatchNorm1d(h, eps=eps),
            nn.Dropout(cfg.dropout),
            nn.Linear(h, h),
            nn.Linear(h, h),
            _NormalHead(h, z),
        )
        self.decoder_net = nn.Sequential(
            nn.Linear(z, h),
            nn.LeakyReLU(s),
            nn.Dropout(cfg.dropout),
            nn.Linear(h, h),
            nn.LeakyReLU(s),
            nn.Linear(h, cfg.num_joints * 6),
        )

    def encode(self, aa: torch.Tensor):
        mu, h = self.encoder_net(aa)
        return mu, 2.0 * log_softplus(h)

    def decode_6d(self, z: torch.Tensor) -> torch.Tensor:
        out = self.decoder_net(z).unflatten(-1, (self.config.num_joints, 6))
        return gram_schmidt_6d(out)

    def energy(self, aa: torch.Tensor) -> torch.Tensor:
        mu, lv = self.encode(aa)
        return 0.5 * (lv.exp() + mu * mu - 1.0 - lv).sum(-1)


# ----------------------------------------------------------------------------- cVAE
class CVAENet(nn.Module):
    """Paper 4.2. encode(θ_C, θ_R, r_R, t_R) -> (μ, log σ²); decode(θ_C, z) -> (θ̂_R, r̂_R, t̂_R).

    θ: (B, 23, 6); r: (B, 6); t: (B, 3); z: (B, latent). 6D outputs are normalized.
    """

    def __init__(self, cfg: CVAEConfig):
        super().__init__()
        self.config = cfg
        for prefix, dims, final in cvae_mlps(cfg):
            setattr(self, prefix, mlp(dims, final, cfg.leaky_slope))
        with torch.no_grad():  # start the heads at the identity rotation
            self.dec_theta[-1].bias.copy_(torch.tensor(IDENTITY_6D).repeat(N_REL_JOINTS))
            self.dec_rot[-1].bias.copy_(torch.tensor(IDENTITY_6D))

    def encode(self, theta_c, theta_r, r_r, t_r, label=None):
        parts = [theta_c.flatten(-2), theta_r.flatten(-2), t_r, r_r]
        h = self.enc_shared(torch.cat(parts + self._label(label, theta_c), -1))
        return self.enc_mu(h), self.enc_logvar(h)

    def decode(self, theta_c, z, label=None):
        h = self.dec_shared(
            torch.cat([theta_c.flatten(-2)] + self._label(label, theta_c) + [z], -1)
        )
        theta = gram_schmidt_6d(self.dec_theta(h).unflatten(-1, (N_REL_JOINTS, 6)))
        return theta, gram_schmidt_6d(self.dec_rot(h)), self.dec_transl(h)

    def classify(self, theta_c):
        """Logits (B, L) of p(label | θ_C), for label-conditioned configs."""
        return self.label_net(theta_c.flatten(-2))

    def _label(self, label, theta_c) -> list:
        """The label input: [] without labels, else [(B, L + 1)] ("any" where label is None)."""
        dim = self.config.label_dim
        if not dim:
            if label is not None:
                raise ValueError("this cVAE is not label-conditioned: pass no label")
            return []
        if label is None:
            label = torch.zeros(theta_c.shape[:-2] + (dim,), dtype=theta_c.dtype)
            label[..., -1] = 1.0
        return [label]


# ----------------------------------------------------------------------------- CapFix
class CapFixNet(nn.Module):
    """Paper 4.3. delta(θ_C, θ̂_R, r̂_R, t̂_R) -> Δθ (B, 23, 6); forward adds it and
    Gram-Schmidt-normalizes. The buffer D_T (24, 24) travels with the weights."""

    def __init__(self, cfg: CapFixConfig):
        super().__init__()
        self.config = cfg
        ((prefix, dims, final),) = capfix_mlps(cfg)
        self.net = mlp(dims, final, cfg.leaky_slope)
        self.register_buffer("D_T", torch.zeros(24, 24))
        with torch.no_grad():  # Δθ = 0 at the start: CapFix begins as the identity
            self.net[-1].weight.mul_(0.01)
            self.net[-1].bias.zero_()

    def delta(self, theta_c, theta_r, r_r, t_r):
        x = torch.cat([theta_c.flatten(-2), theta_r.flatten(-2), r_r, t_r], -1)
        return self.net(x).unflatten(-1, (N_REL_JOINTS, 6))

    def forward(self, theta_c, theta_r, r_r, t_r):
        d = self.delta(theta_c, theta_r, r_r, t_r)
        return gram_schmidt_6d(theta_r + d), d


# ----------------------------------------------------------------------------- conversion
KIND_OF = {VPoserPrior: "prior", CVAENet: "cvae", CapFixNet: "capfix"}


def build(kind: str, cfg) -> nn.Module:
    return {"prior": VPoserPrior, "cvae": CVAENet, "capfix": CapFixNet}[kind](cfg)


def to_arrays(module: nn.Module) -> dict:
    """The module's state dict as numpy arrays (checked against `arch.expected_shapes`)."""
    kind = KIND_OF[type(module)]
    arrays = {k: v.detach().cpu().numpy().copy() for k, v in module.state_dict().items()}
    want = expected_shapes(kind, module.config)
    if set(arrays) != set(want) or any(tuple(arrays[k].shape) != want[k] for k in want):
        raise RuntimeError(f"{kind} module state does not match arch.expected_shapes")  # a bug
    return arrays


def from_weights(w: Weights, dtype: torch.dtype = torch.float32) -> nn.Module:
    """A torch module rebuilt from validated weights (load_state_dict strict=True), eval mode."""
    module = build(w.kind, w.config)
    state = {}
    for k, a in w.arrays.items():
        t = torch.from_numpy(a.copy())
        state[k] = t if k.endswith("num_batches_tracked") else t.to(dtype)
    module.load_state_dict(state, strict=True)
    return module.to(dtype).eval()


def save_module(path, module: nn.Module, meta: dict | None = None):
    from gnochi_core.models.weights_io import save_weights

    return save_weights(path, KIND_OF[type(module)], module.config, to_arrays(module), meta)


def load_module(path, kind: str, dtype: torch.dtype = torch.float32) -> nn.Module:
    from gnochi_core.models.weights_io import load_weights

    return from_weights(load_weights(path, kind), dtype)


__all__ = [
    "VPoserPrior",
    "CVAENet",
    "CapFixNet",
    "gram_schmidt_6d",
    "rot6d_to_matrix",
    "mlp",
    "build",
    "to_arrays",
    "from_weights",
    "save_module",
    "load_module",
    "THETA_DIM",
]
