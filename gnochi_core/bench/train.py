"""`gnochi bench train`: cVAE training-step time with the exact-moment L_rec, against dense LBS.

Figures (one thread, default architecture, batch 50, random inputs; the step is the whole
optimiser step: encoder, decoder, FK, L_rec, KL, backward, Adam; for the cVAE it is the
trainer's own step, `models.train.cvae.make_cvae_step` with the default `CVAETrainConfig`):

- ``train_cvae_step``: L_rec by moments (exact, full mesh) vs dense LBS on the full mesh
- ``train_cvae_step_subset``: dense LBS on a 2,000-vertex subset (approximate) vs the full mesh
- ``train_capfix_step``: CapFix step (prior + frozen decoder sampling, capsules) vs the same
  step with the level-batched library FK instead of the per-joint FK loop
"""

from __future__ import annotations

import os

from gnochi_core.bench.timing import figure, median_time


def _cvae_step(bd, rec_method: str, rec_vertices: int = 0):
    import torch

    from gnochi_core.models.config import CVAETrainConfig
    from gnochi_core.models.losses import PairPoser
    from gnochi_core.models.nets_torch import CVAENet, gram_schmidt_6d
    from gnochi_core.models.train.cvae import make_cvae_step

    torch.manual_seed(0)
    cfg = CVAETrainConfig()
    net = CVAENet(cfg.model)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    poser = PairPoser(bd, rec_method, rec_vertices, cfg.seed)
    B = cfg.batch
    batch = (
        gram_schmidt_6d(torch.randn(B, 23, 6)),
        gram_schmidt_6d(torch.randn(B, 23, 6)),
        gram_schmidt_6d(torch.randn(B, 6)),
        0.5 * torch.randn(B, 3),
    )
    step = make_cvae_step(net, opt, poser, cfg)
    return lambda: step(batch)


def _capfix_step(bd, library_fk: bool):
    import torch

    from gnochi_core.body import kinematics_torch as KT
    from gnochi_core.models.config import CapFixConfig, CapFixTrainConfig, CVAEConfig, PriorConfig
    from gnochi_core.models.losses import PairPoser
    from gnochi_core.models.nets_torch import CapFixNet, CVAENet, VPoserPrior
    from gnochi_core.models.train.capfix import make_capfix_step

    torch.manual_seed(0)
    prior, dec, net = (
        VPoserPrior(PriorConfig()).eval(),
        CVAENet(CVAEConfig()).eval(),
        CapFixNet(CapFixConfig()),
    )
    opt = torch.optim.Adam(net.net.parameters(), lr=1e-4)
    poser = PairPoser(bd)
    if library_fk:

        def fk(rot, pelvis):
            G, j = KT.forward_kinematics(rot, poser.rest, poser.parents)
            shift = -poser.p0 if pelvis is None else pelvis - poser.p0
            j = j + shift[..., None, :]
            return torch.cat([torch.cat([G[..., :3, :3], j[..., None]], -1), G[..., 3:, :]], -2), j

        poser.fk = fk
    # the trainer's own step (default config: batch 50, the paper's weights)
    return make_capfix_step(net, opt, poser, dec, prior, CapFixTrainConfig())


def run(repeat: int) -> dict:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    try:
        import torch
    except ImportError:
        return {}
    from gnochi_core.body.registry import load_body_data

    bd = load_body_data("open")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        moments = median_time(_cvae_step(bd, "moments"), repeat)
        subset = median_time(_cvae_step(bd, "dense", 2000), repeat)
        full = median_time(_cvae_step(bd, "dense", 0), max(3, repeat // 2))
        cf_loop = median_time(_capfix_step(bd, False), repeat)
        cf_lib = median_time(_capfix_step(bd, True), repeat)
    finally:
        torch.set_num_threads(threads)
    ms = 1e3
    return {
        "train_cvae_step": figure(
            moments * ms, "ms", "dense full-mesh LBS L_rec", full * ms, False
        ),
        "train_cvae_step_subset": figure(
            subset * ms, "ms", "dense full-mesh LBS L_rec", full * ms, False
        ),
        "train_capfix_step": figure(
            cf_loop * ms, "ms", "library level-batched FK", cf_lib * ms, False
        ),
    }
