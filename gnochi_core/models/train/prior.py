"""Train the open pose prior (VPoser v2 layout) on the poses of a data set.

Poses: both people of every training pair, body joints 1..21, plus their left/right mirror
images (`mirror`). Loss per pose: ``rot_weight Σ_j ||R̂_j - R_j||²_F + joint_weight
Σ_j ||ĵ - j||² + β KL``, with β warmed up linearly to `kl_weight`. The joint positions come
from FK on the body's rest skeleton (root and hands at identity).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch

from gnochi_core.body import kinematics_torch as KT
from gnochi_core.body.rotations_torch import axis_angle_to_matrix
from gnochi_core.body.skeleton import mirror_index
from gnochi_core.models.config import PriorTrainConfig
from gnochi_core.models.nets_torch import VPoserPrior, rot6d_to_matrix, save_module
from gnochi_core.models.train.common import BudgetedLoop, plot_history, set_threads
from gnochi_core.models.train.data import body_for, load_split, rest_joints, run_meta

log = logging.getLogger("gnochi.train")


def mirror_poses(aa: np.ndarray) -> np.ndarray:
    """(N, 24, 3) -> their mirror images across the body's sagittal plane (x -> -x)."""
    m = aa[:, mirror_index()].copy()
    m[..., 1:] *= -1.0
    return m


def training_poses(ds, mirror: bool) -> np.ndarray:
    aa = np.concatenate([ds["a_axis_angle"], ds["b_axis_angle"]])
    if mirror:
        aa = np.concatenate([aa, mirror_poses(aa)])
    return aa[:, 1:22].astype(np.float32)


def _full_rot(body_R: torch.Tensor) -> torch.Tensor:
    """(B, 21, 3, 3) -> (B, 24, 3, 3) with root and hands at identity."""
    eye = torch.eye(3, dtype=body_R.dtype).expand(body_R.shape[:-3] + (1, 3, 3))
    return torch.cat([eye, body_R, eye, eye], -3)


def train_prior(
    data: str | Path,
    out_dir: str | Path,
    cfg: PriorTrainConfig,
    resume: bool = False,
    body: str | None = None,
) -> dict:
    set_threads(cfg.threads)
    torch.manual_seed(cfg.seed)  # network initialisation (the loop reseeds for batches)
    out_dir = Path(out_dir)
    ds = load_split(data, "train", body=body)
    poses = torch.from_numpy(training_poses(ds, cfg.mirror))
    test = load_split(data, "test", required=False, body=body)
    val = None if test is None else torch.from_numpy(training_poses(test, False)[:2000])
    bd = body_for(ds, body)
    rest = torch.as_tensor(rest_joints(bd), dtype=torch.float32)
    parents = tuple(int(p) for p in bd.parents)
    log.info("prior: %d training poses (mirror=%s), %s", len(poses), cfg.mirror, cfg.model)

    model = VPoserPrior(cfg.model)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)

    def losses(aa, sample: bool):
        mu, lv = model.encode(aa)
        z = mu + torch.exp(0.5 * lv) * torch.randn_like(mu) if sample else mu
        R_hat = rot6d_to_matrix(model.decode_6d(z))
        R = axis_angle_to_matrix(aa)
        rot = ((R_hat - R) ** 2).sum((-3, -2, -1))
        _, j_hat = KT.forward_kinematics(_full_rot(R_hat), rest, parents)
        _, j = KT.forward_kinematics(_full_rot(R), rest, parents)
        joints = ((j_hat - j) ** 2).sum((-2, -1))
        kl = 0.5 * (lv.exp() + mu * mu - 1.0 - lv).sum(-1)
        return rot.mean(), joints.mean(), kl.mean()

    def step(i, progress):
        idx = torch.randint(len(poses), (cfg.batch,))
        rot, joints, kl = losses(poses[idx], True)
        beta = (
            cfg.kl_weight * min(1.0, progress / cfg.kl_warmup_frac)
            if cfg.kl_warmup_frac > 0
            else cfg.kl_weight
        )
        loss = cfg.rot_weight * rot + cfg.joint_weight * joints + beta * kl
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return {"loss": loss.item(), "rot": rot.item(), "joints_m2": joints.item(), "kl": kl.item()}

    def val_fn():
        if val is None:
            return {}
        model.eval()
        with torch.no_grad():
            rot, joints, kl = losses(val, False)
        model.train()
        return {"val_rot": rot.item(), "val_kl": kl.item()}

    loop = BudgetedLoop(
        "prior", cfg, {"model": model}, opt, out_dir / "prior.ckpt.pt", resume, val_fn
    )
    hist = loop.run(step)
    weights = out_dir / "prior.npz"
    save_module(weights, model, run_meta(cfg, data, ds, loop, poses=len(poses)))
    png = plot_history(hist, out_dir / "prior_loss.png", "pose prior")
    return {
        "stage": "prior",
        "weights": str(weights),
        "checkpoint": str(loop.ckpt_path),
        "loss_png": str(png) if png else None,
        "steps": loop.step,
        "seconds": round(loop.elapsed, 2),
        "steps_per_s": loop.step / max(loop.elapsed, 1e-9),
        "final": hist.last(),
    }
