"""Train the cVAE (paper 4.2) for the ablation variants a, b, c.

- a: base pairs only (``variant == 0`` rows of the training split), L = λ_KL KL + λ_rec L_rec
- b: every training pair (augmented data), same loss; variant d = b + CapFix
- c: as b, plus λ_col L_col (capsules, tolerance D_T from the collision-free training pairs)
- e: as b, conditioned on the interaction label (the archetype of a synthesized pair, "any"
  for BVH and Hi4D pairs; `features.label_vocabulary`). A share `label_dropout` of the
  labelled pairs train as "any", and a classifier head p(label | θ_C) learns, with weight
  `label_weight`, the cross-entropy on the labelled pairs; the vocabulary is saved in the
  weights' config

λ_KL = 1e-3, λ_rec = 7.5, Adam lr 1e-4, batch 50 (the paper). L_rec is the vertex MSE (m²) of
R's posed mesh in C-relative coordinates, exact over the full mesh (`losses.PairPoser`).
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import numpy as np
import torch

from gnochi_core.models.config import ANY_LABEL, CVAE_TRAIN_VARIANTS, CVAETrainConfig
from gnochi_core.models.features import label_vocabulary, pair_features
from gnochi_core.models.loader import variant_file
from gnochi_core.models.losses import PairPoser, collision_loss, kl_divergence, reduction_scale
from gnochi_core.models.nets_torch import CVAENet, save_module
from gnochi_core.models.train.common import BudgetedLoop, plot_history, set_threads
from gnochi_core.models.train.data import (
    body_for,
    load_split,
    rest_joints,
    run_meta,
    tolerance_from_data,
)

log = logging.getLogger("gnochi.train")


def _tensors(f, labelled: bool = False):
    fields = (f.theta_c, f.theta_r, f.r_r, f.t_r) + ((f.label,) if labelled else ())
    return tuple(torch.from_numpy(np.ascontiguousarray(x)) for x in fields)


def label_input(net: CVAENet, slots: torch.Tensor | None, dropout: float = 0.0):
    """The one-hot label input of a batch of label slots (None without labels); with
    `dropout`, that share of the rows becomes "any" (the last slot)."""
    dim = net.config.label_dim
    if not dim or slots is None:
        return None
    if dropout > 0:
        drop = torch.rand(slots.shape) < dropout
        slots = torch.where(drop, torch.full_like(slots, dim - 1), slots)
    return torch.nn.functional.one_hot(slots.long(), dim).to(torch.float32)


def rec_and_pose(net: CVAENet, poser: PairPoser, c, r, rr, t, z, label=None):
    """(rec (B,), G_hat): R decoded from (C, z), posed, and its L_rec against the ground truth."""
    th, rot, tr = net.decode(c, z, label)
    R_hat = poser.rotations(th, rot)
    G_hat, _ = poser.fk(R_hat, tr)
    with torch.no_grad():
        R_gt = poser.rotations(r, rr)
        G_gt, _ = poser.fk(R_gt, t)
    rec = poser.rec_error(poser.skin(G_hat), poser.skin(G_gt), R_hat, R_gt)
    return rec, G_hat


def make_cvae_step(
    net: CVAENet,
    opt: torch.optim.Optimizer,
    poser: PairPoser,
    cfg: CVAETrainConfig,
    D_T: torch.Tensor | None = None,
):
    """The cVAE optimiser step `step(batch) -> logs` on a batch (theta_c, theta_r, r_r, t_r
    [, label slots]): encode, reparameterise, decode, λ_KL KL + λ_rec L_rec (+ λ_col L_col
    when D_T is given; + the label classifier's cross-entropy for a labelled net), backward,
    Adam. `models.train.cvae` runs it and `gnochi bench train` times it."""
    rec_scale = reduction_scale(cfg.rec_reduction, 3 * poser.num_vertices, "rec_reduction")
    n_labels = len(net.config.labels)

    def step(batch):
        c, r, rr, t = batch[:4]
        slots = batch[4] if len(batch) > 4 and n_labels else None
        lab = label_input(net, slots, cfg.label_dropout)
        mu, lv = net.encode(c, r, rr, t, lab)
        z = mu + torch.exp(0.5 * lv.clamp(-20, 20)) * torch.randn_like(mu)
        rec, G_hat = rec_and_pose(net, poser, c, r, rr, t, z, lab)
        kl = kl_divergence(mu, lv)
        loss = cfg.kl_weight * kl.mean() + cfg.rec_weight * rec_scale * rec.mean()
        out = {"rec_m2": rec.mean().item(), "kl": kl.mean().item()}
        if slots is not None:
            known = slots < n_labels
            if bool(known.any()):
                ce = torch.nn.functional.cross_entropy(net.classify(c[known]), slots[known].long())
                loss = loss + cfg.label_weight * ce
                out["label_ce"] = ce.item()
        if D_T is not None:
            with torch.no_grad():
                G_c, _ = poser.pose_c(c)
            col = collision_loss(poser.capsule_distance(G_c, G_hat), D_T)
            loss = loss + cfg.col_weight * col.mean()
            out["col"] = col.mean().item()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        out["loss"] = loss.item()
        return out

    return step


def train_cvae(
    data: str | Path,
    out_dir: str | Path,
    cfg: CVAETrainConfig,
    resume: bool = False,
    body: str | None = None,
) -> dict:
    if cfg.variant not in CVAE_TRAIN_VARIANTS:
        raise ValueError(f"cVAE variant must be a, b, c or e (d trains as b), got {cfg.variant!r}")
    set_threads(cfg.threads)
    torch.manual_seed(cfg.seed)  # network initialisation (the loop reseeds for batches)
    out_dir = Path(out_dir)
    ds = load_split(data, "train", body=body)
    bd = body_for(ds, body)
    p0 = rest_joints(bd)[0]
    labels = ()
    if cfg.variant == "e":
        labels = label_vocabulary(ds)
        if not labels:
            raise ValueError(
                f"{data}: variant e needs labelled pairs, and no training pair is synthesized "
                "(BVH and Hi4D pairs are 'any'); build a data set with synth groups"
            )
        if ANY_LABEL in labels:
            raise ValueError(f"{data}: an archetype may not be named {ANY_LABEL!r}")
        cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, labels=labels))
    feats = pair_features(
        ds, p0, both_roles=cfg.both_roles, variant0_only=cfg.variant == "a", labels=labels
    )
    if len(feats) == 0:
        raise ValueError(
            f"{data}: no training pairs for variant {cfg.variant} (variant a needs "
            "base pairs, variant == 0)"
        )
    train = _tensors(feats, bool(labels))
    poser = PairPoser(bd, cfg.rec_method, cfg.rec_vertices, cfg.seed)
    D_T, dt_info = None, None
    if cfg.col_weight > 0:
        D_T_np, dt_info = tolerance_from_data(ds, bd, cfg.tolerance_quantile, seed=cfg.seed)
        D_T = torch.as_tensor(D_T_np, dtype=torch.float32)
    val = None
    test = load_split(data, "test", required=False, body=body)
    if test is not None and cfg.val_pairs > 0:
        vf = pair_features(test, p0, variant0_only=False, labels=labels)
        pick = np.random.default_rng(cfg.seed).permutation(len(vf))[: cfg.val_pairs]
        val = _tensors(vf.take(np.sort(pick)), bool(labels))
    log.info(
        "cvae %s: %d training pairs (both_roles=%s), L_rec by %s over %s vertices, λ_col %g",
        cfg.variant,
        len(feats),
        cfg.both_roles,
        poser.rec_method,
        poser.num_vertices
        if poser.rec_method == "moments" or not cfg.rec_vertices
        else cfg.rec_vertices,
        cfg.col_weight,
    )

    net = CVAENet(cfg.model)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)

    cvae_step = make_cvae_step(net, opt, poser, cfg, D_T)

    def step(i, progress):
        idx = torch.randint(len(feats), (cfg.batch,))
        return cvae_step(tuple(x[idx] for x in train))

    def val_fn():
        if val is None:
            return {}
        net.eval()
        with torch.no_grad():
            recs = []
            for s in range(0, len(val[0]), 250):
                c, r, rr, t, *sl = (x[s : s + 250] for x in val)
                lab = label_input(net, sl[0] if sl else None)
                mu, _ = net.encode(c, r, rr, t, lab)
                recs.append(rec_and_pose(net, poser, c, r, rr, t, mu, lab)[0])
        net.train()
        return {"val_rec_m2": torch.cat(recs).mean().item()}

    name = variant_file(cfg.variant)[:-4]
    loop = BudgetedLoop(
        f"cvae_{cfg.variant}", cfg, {"net": net}, opt, out_dir / f"{name}.ckpt.pt", resume, val_fn
    )
    hist = loop.run(step)
    weights = out_dir / f"{name}.npz"
    save_module(
        weights,
        net,
        run_meta(
            cfg,
            data,
            ds,
            loop,
            variant=cfg.variant,
            pairs=len(feats),
            rec_method=poser.rec_method,
            D_T=dt_info,
            labels=list(labels),
            label_pairs=int((feats.label < len(labels)).sum()) if labels else 0,
        ),
    )
    png = plot_history(hist, out_dir / f"{name}_loss.png", f"cVAE variant {cfg.variant}")
    return {
        "stage": "cvae",
        "variant": cfg.variant,
        "weights": str(weights),
        "checkpoint": str(loop.ckpt_path),
        "loss_png": str(png) if png else None,
        "steps": loop.step,
        "seconds": round(loop.elapsed, 2),
        "steps_per_s": loop.step / max(loop.elapsed, 1e-9),
        "rec_method": poser.rec_method,
        "pairs": len(feats),
        "final": hist.last(),
    }
