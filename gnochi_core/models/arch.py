"""Layer layouts of the three networks, derived from their configs (numpy only).

The single source of truth for parameter names and shapes: the torch modules
(`nets_torch`) are built from these specs, the numpy inference (`npnn`) reads the same names,
and `weights_io` checks a file against `expected_shapes(kind, config)`.

An MLP spec is ``(prefix, dims, final_activation)``: Linear layers ``dims[i] -> dims[i+1]``
with LeakyReLU between them (and after the last one when `final_activation`), stored as a
torch ``nn.Sequential``, so layer i is named ``f"{prefix}.{2*i}.weight"`` (out, in) and
``.bias`` (out,).
"""

from __future__ import annotations

from gnochi_core.models.config import THETA_DIM, CapFixConfig, CVAEConfig, PriorConfig

KINDS = ("prior", "cvae", "capfix")


def cvae_mlps(cfg: CVAEConfig) -> list[tuple[str, tuple[int, ...], bool]]:
    h_enc = cfg.enc_hidden
    return [
        ("enc_shared", (cfg.enc_in,) + h_enc, True),
        ("enc_mu", (h_enc[-1], cfg.latent), False),
        ("enc_logvar", (h_enc[-1], cfg.latent), False),
        ("dec_shared", (cfg.dec_in,) + cfg.dec_shared_hidden + (cfg.shared_out,), True),
        ("dec_theta", (cfg.shared_out,) + cfg.theta_hidden + (THETA_DIM,), False),
        ("dec_rot", (cfg.shared_out,) + cfg.rot_hidden + (6,), False),
        ("dec_transl", (cfg.shared_out,) + cfg.transl_hidden + (3,), False),
    ] + (
        [("label_net", (THETA_DIM,) + cfg.label_hidden + (len(cfg.labels),), False)]
        if cfg.labels
        else []
    )


def capfix_mlps(cfg: CapFixConfig) -> list[tuple[str, tuple[int, ...], bool]]:
    return [("net", (cfg.net_in,) + cfg.hidden + (THETA_DIM,), False)]


def mlp_shapes(prefix: str, dims: tuple[int, ...]) -> dict[str, tuple[int, ...]]:
    out = {}
    for i in range(len(dims) - 1):
        out[f"{prefix}.{2 * i}.weight"] = (dims[i + 1], dims[i])
        out[f"{prefix}.{2 * i}.bias"] = (dims[i + 1],)
    return out


def _bn(prefix: str, n: int) -> dict[str, tuple[int, ...]]:
    return {
        f"{prefix}.weight": (n,),
        f"{prefix}.bias": (n,),
        f"{prefix}.running_mean": (n,),
        f"{prefix}.running_var": (n,),
        f"{prefix}.num_batches_tracked": (),
    }


def _lin(prefix: str, n_in: int, n_out: int) -> dict[str, tuple[int, ...]]:
    return {f"{prefix}.weight": (n_out, n_in), f"{prefix}.bias": (n_out,)}


def prior_shapes(cfg: PriorConfig) -> dict[str, tuple[int, ...]]:
    """VPoser v2's state-dict layout (so an official checkpoint loads with strict=True)."""
    f, h, z = cfg.num_joints * 3, cfg.hidden, cfg.latent
    out = {}
    out.update(_bn("encoder_net.1", f))
    out.update(_lin("encoder_net.2", f, h))
    out.update(_bn("encoder_net.4", h))
    out.update(_lin("encoder_net.6", h, h))
    out.update(_lin("encoder_net.7", h, h))
    out.update(_lin("encoder_net.8.mu", h, z))
    out.update(_lin("encoder_net.8.logvar", h, z))
    out.update(_lin("decoder_net.0", z, h))
    out.update(_lin("decoder_net.3", h, h))
    out.update(_lin("decoder_net.5", h, cfg.num_joints * 6))
    return out


def expected_shapes(kind: str, cfg) -> dict[str, tuple[int, ...]]:
    """Every array a `kind` weights file must hold, with its shape."""
    if kind == "prior":
        return prior_shapes(cfg)
    if kind == "cvae":
        mlps = cvae_mlps(cfg)
    elif kind == "capfix":
        mlps = capfix_mlps(cfg)
    else:
        raise ValueError(f"unknown weights kind {kind!r}; expected one of {KINDS}")
    out = {}
    for prefix, dims, _ in mlps:
        out.update(mlp_shapes(prefix, dims))
    if kind == "capfix":
        out["D_T"] = (24, 24)
    return out


def config_class(kind: str):
    try:
        return {"prior": PriorConfig, "cvae": CVAEConfig, "capfix": CapFixConfig}[kind]
    except KeyError:
        raise ValueError(f"unknown weights kind {kind!r}; expected one of {KINDS}") from None
