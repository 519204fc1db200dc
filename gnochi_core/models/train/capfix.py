"""Train CapFix (paper 4.3), self-supervised, with the cVAE decoder frozen.

Each step: conditioning poses θ_Cv decoded from the pose prior (z_p ~ N(0, I); root and hands at
identity), z ~ N(0, I₁₂₈), (θ̂_R, r̂_R, t̂_R) = D(θ_Cv, z), Δθ = CF(θ_Cv, θ̂_R, r̂_R, t̂_R), and

    L = 30 L_col + 0.5 L_joints + 0.1 L_Δ

with L_col = ||min(D - D_T, 0)|| over the 24 x 24 capsule pairs of C and the fixed R, L_joints
the joint-position MSE (m²) between the fixed and the decoded R, and L_Δ = ||Δθ||². Only the
joint rotations change: r̂_R and t̂_R are never touched. D_T comes from the collision-free
training pairs (`capsule_tolerance`) and is saved in the weights as the buffer ``D_T``.

On a label-conditioned cVAE (variant e) each decoded sample draws its label uniformly from
the labels and "any", so CapFix sees every interaction; it is saved next to the cVAE as
``loader.capfix_file`` names it (cvae_e.npz -> capfix_e.npz).
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch

from gnochi_core.models.config import CapFixTrainConfig
from gnochi_core.models.loader import capfix_file
from gnochi_core.models.losses import PairPoser, collision_loss, joints_loss, reduction_scale
from gnochi_core.models.nets_torch import IDENTITY_6D, CapFixNet, from_weights, save_module
from gnochi_core.models.train.common import BudgetedLoop, plot_history, set_threads
from gnochi_core.models.train.data import body_for, load_split, run_meta, tolerance_from_data
from gnochi_core.models.weights_io import load_weights

log = logging.getLogger("gnochi.train")


def make_capfix_step(
    net: CapFixNet,
    opt: torch.optim.Optimizer,
    poser: PairPoser,
    decoder,
    prior,
    cfg: CapFixTrainConfig,
):
    """The CapFix optimiser step `step() -> logs`: a batch of prior-decoded conditioning poses
    and z ~ N(0, I), the frozen decoder, CapFix, λ_col L_col + λ_joints L_joints + λ_Δ L_Δ,
    backward, Adam. `models.train.capfix` runs it and `gnochi bench train` times it."""
    j_scale = reduction_scale(cfg.joints_reduction, 3 * 24, "joints_reduction")
    hands = torch.tensor(IDENTITY_6D).expand(cfg.batch, 2, 6)

    def step():
        with torch.no_grad():
            body6 = prior.decode_6d(torch.randn(cfg.batch, prior.config.latent))
            c = torch.cat([body6, hands], -2)  # joints 1..21 from the prior, hands at identity
            z = torch.randn(cfg.batch, decoder.config.latent)
            lab = None
            if decoder.config.label_dim:
                slots = torch.randint(decoder.config.label_dim, (cfg.batch,))
                lab = torch.nn.functional.one_hot(slots, decoder.config.label_dim).float()
            th, rot, tr = decoder.decode(c, z, lab)
            G_c, _ = poser.pose_c(c)
            _, j_ref = poser.pose_r(th, rot, tr)
        th_fix, delta = net(c, th, rot, tr)
        G_r, j_fix = poser.pose_r(th_fix, rot, tr)
        col = collision_loss(poser.capsule_distance(G_c, G_r), net.D_T, cfg.col_norm).mean()
        jl = joints_loss(j_fix, j_ref).mean() * j_scale
        dl = (delta**2).sum((-2, -1)).mean()
        loss = cfg.col_weight * col + cfg.joints_weight * jl + cfg.delta_weight * dl
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return {"loss": loss.item(), "col": col.item(), "joints_m2": jl.item(), "delta": dl.item()}

    return step


def train_capfix(
    data: str | Path,
    out_dir: str | Path,
    cfg: CapFixTrainConfig,
    resume: bool = False,
    body: str | None = None,
    cvae_path: str | Path | None = None,
    prior_path: str | Path | None = None,
) -> dict:
    set_threads(cfg.threads)
    torch.manual_seed(cfg.seed)  # network initialisation (the loop reseeds for batches)
    out_dir = Path(out_dir)
    cvae_path = Path(cvae_path) if cvae_path else out_dir / "cvae.npz"
    prior_path = Path(prior_path) if prior_path else out_dir / "prior.npz"
    for p, what in (
        (cvae_path, "gnochi train cvae --variant b"),
        (prior_path, "gnochi train prior"),
    ):
        if not p.is_file():
            raise FileNotFoundError(
                f"CapFix needs {p}; train it first with `{what} --data D --out {out_dir}`"
            )
    cw, pw = load_weights(cvae_path, "cvae"), load_weights(prior_path, "prior")
    decoder, prior = from_weights(cw), from_weights(pw)
    for m in (decoder, prior):
        m.requires_grad_(False)
        m.eval()
    ds = load_split(data, "train", body=body)
    bd = body_for(ds, body)
    poser = PairPoser(bd, "moments" if bd.posedirs is None else "dense", 0, cfg.seed)
    D_T_np, dt_info = tolerance_from_data(ds, bd, cfg.tolerance_quantile, seed=cfg.seed)
    log.info(
        "capfix: D_T from %d %s (min %.3f m), decoder %s, prior %s",
        dt_info["pairs"],
        dt_info["source"],
        float(D_T_np.min()),
        cvae_path,
        prior_path,
    )

    net = CapFixNet(cfg.model)
    net.D_T.copy_(torch.as_tensor(D_T_np, dtype=torch.float32))
    opt = torch.optim.Adam(net.net.parameters(), lr=cfg.lr)
    capfix_step = make_capfix_step(net, opt, poser, decoder, prior, cfg)

    def step(i, progress):
        return capfix_step()

    ckpt = out_dir / (capfix_file(cvae_path.name)[:-4] + ".ckpt.pt")
    loop = BudgetedLoop("capfix", cfg, {"net": net}, opt, ckpt, resume)
    hist = loop.run(step)
    weights = out_dir / capfix_file(cvae_path.name)
    save_module(
        weights,
        net,
        run_meta(
            cfg,
            data,
            ds,
            loop,
            D_T=dt_info,
            cvae_digest=cw.digest(),
            prior_digest=pw.digest(),
            cvae_file=str(cvae_path),
        ),
    )
    png = plot_history(hist, out_dir / f"{weights.stem}_loss.png", "CapFix")
    return {
        "stage": "capfix",
        "variant": "e" if decoder.config.labels else "d",
        "weights": str(weights),
        "checkpoint": str(loop.ckpt_path),
        "loss_png": str(png) if png else None,
        "steps": loop.step,
        "seconds": round(loop.elapsed, 2),
        "steps_per_s": loop.step / max(loop.elapsed, 1e-9),
        "D_T": dt_info,
        "final": hist.last(),
    }
