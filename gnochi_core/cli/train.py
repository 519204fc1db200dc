"""`gnochi train prior|cvae|capfix --data D --out W [--preset tiny|default] [--variant a|b|c|d]`.

Writes into the folder W: ``prior.npz``; ``cvae.npz`` (variant b, also the cVAE of d),
``cvae_a.npz`` or ``cvae_c.npz``; ``capfix.npz`` (variant d, on top of W/cvae.npz). Next to each:
a resumable checkpoint ``*.ckpt.pt`` (``--resume``) and the loss curve ``*_loss.png``.
Progress goes to stderr. Needs the ``[train]`` extra (torch).
"""

from __future__ import annotations

import logging
from pathlib import Path

log = logging.getLogger(__name__)


def add_arguments(p):
    p.add_argument("stage", choices=("prior", "cvae", "capfix"), help="what to train")
    p.add_argument(
        "--data", required=True, type=Path, help="data set folder (gnochi dataset build)"
    )
    p.add_argument("--out", required=True, type=Path, help="weights folder to write into")
    p.add_argument(
        "--preset",
        default="default",
        choices=("tiny", "default"),
        help="tiny: small nets, <= 1 min a stage (tests); default: the paper's nets within "
        "the 2-core budgets (prior 15 min, cVAE 30 min, CapFix 15 min)",
    )
    p.add_argument(
        "--variant",
        choices=("a", "b", "c", "d"),
        help="cvae: a (base pairs only), b (augmented; default), c (augmented + L_col); "
        "d trains b. capfix: d (the only one)",
    )
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    p.add_argument("--max-minutes", type=float, help="override the preset's time budget")
    p.add_argument("--max-steps", type=int, help="override the preset's step budget")
    p.add_argument("--seed", type=int, help="override the preset's seed")
    p.add_argument("--threads", type=int, help="torch threads (default 2)")
    p.add_argument(
        "--kl-weight",
        type=float,
        help="cvae: override λ_KL (the default preset's value is docs/results.md's choice)",
    )
    p.add_argument("--body", help="body spec (default: the data set's body)")
    p.add_argument("--cvae", type=Path, help="capfix: the cVAE to fix (default OUT/cvae.npz)")
    p.add_argument("--prior", type=Path, help="capfix: the pose prior (default OUT/prior.npz)")


def run(args) -> dict:
    import os

    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # see gnochi_core.models.train.common
    try:
        import torch  # noqa: F401
    except ImportError:
        raise ValueError("training needs torch: pip install 'gnochi[train]'") from None
    from gnochi_core.models.config import preset

    overrides = {
        k: v
        for k, v in (
            ("max_minutes", args.max_minutes),
            ("max_steps", args.max_steps),
            ("seed", args.seed),
            ("threads", args.threads),
        )
        if v is not None
    }
    for k, v in overrides.items():
        if k in ("max_minutes", "max_steps") and v <= 0:
            raise ValueError(f"--{k.replace('_', '-')} must be > 0")
    if args.kl_weight is not None and args.stage != "cvae":
        raise ValueError("--kl-weight is a cVAE option (gnochi train cvae)")
    if args.stage == "prior":
        if args.variant is not None:
            raise ValueError("the pose prior has no --variant")
        from gnochi_core.models.train.prior import train_prior

        return train_prior(
            args.data, args.out, preset("prior", args.preset, **overrides), args.resume, args.body
        )
    if args.stage == "cvae":
        variant = args.variant or "b"
        if variant == "d":
            log.info("variant d = the cVAE of b + CapFix: training the cVAE of b (OUT/cvae.npz)")
            variant = "b"
        from gnochi_core.models.train.cvae import train_cvae

        if args.kl_weight is not None:
            if args.kl_weight < 0:
                raise ValueError("--kl-weight must be >= 0")
            overrides["kl_weight"] = args.kl_weight
        cfg = preset("cvae", args.preset, variant=variant, **overrides)
        return train_cvae(args.data, args.out, cfg, args.resume, args.body)
    if args.variant not in (None, "d"):
        raise ValueError(f"CapFix is variant d only (b + CapFix), got --variant {args.variant}")
    from gnochi_core.models.train.capfix import train_capfix

    return train_capfix(
        args.data,
        args.out,
        preset("capfix", args.preset, **overrides),
        args.resume,
        args.body,
        args.cvae,
        args.prior,
    )


def format_text(r: dict) -> str:
    name = r["stage"] + (f" ({r['variant']})" if r.get("variant") else "")
    lines = [
        f"trained {name}: {r['steps']} steps in {r['seconds']:.0f} s ({r['steps_per_s']:.1f} steps/s)",
        f"  weights:    {r['weights']}",
        f"  checkpoint: {r['checkpoint']}",
    ]
    if r.get("loss_png"):
        lines.append(f"  loss curve: {r['loss_png']}")
    if r.get("final"):
        lines.append("  final: " + "  ".join(f"{k} {v:.4g}" for k, v in r["final"].items()))
    return "\n".join(lines)
