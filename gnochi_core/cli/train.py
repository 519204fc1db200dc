"""`gnochi train prior|cvae|capfix --data D --out W [--preset tiny|default] [--variant a|b|c|d|e]`.

Writes into the folder W: ``prior.npz``; ``cvae.npz`` (variant b, also the cVAE of d),
``cvae_a.npz``, ``cvae_c.npz`` or ``cvae_e.npz`` (e: conditioned on the interaction label);
``capfix.npz`` (variant d, on top of W/cvae.npz) or ``capfix_e.npz`` (variant e, on top of
W/cvae_e.npz). Next to each:
a resumable checkpoint ``*.ckpt.pt`` (``--resume``) and the loss curve ``*_loss.png``.
Progress goes to stderr. Needs the ``[train]`` extra (torch).

A stage's files in W are replaced only by ``--resume`` (continuing the run its checkpoint
holds) or ``--overwrite`` (a new run over them); they are never one of the run's inputs.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from gnochi_core.cli.argtypes import number, whole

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
        choices=("a", "b", "c", "d", "e"),
        help="cvae: a (base pairs only), b (augmented; default), c (augmented + L_col), "
        "e (augmented + interaction labels); d trains b. capfix: d (on cvae.npz; default) "
        "or e (on cvae_e.npz)",
    )
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="train a new run over this stage's earlier files in --out",
    )
    p.add_argument(
        "--max-minutes",
        type=number("--max-minutes", 0, 10_000, lo_open=True),
        help="override the preset's time budget",
    )
    p.add_argument(
        "--max-steps",
        type=whole("--max-steps", 1, 100_000_000),
        help="override the preset's step budget",
    )
    p.add_argument("--seed", type=whole("--seed", 0, 4294967295), help="override the preset's seed")
    p.add_argument("--threads", type=whole("--threads", 1, 256), help="torch threads (default 2)")
    p.add_argument(
        "--kl-weight",
        type=float,
        help="cvae: override λ_KL (the default preset's value is docs/results.md's choice)",
    )
    p.add_argument("--body", help="body spec (default: the data set's body)")
    p.add_argument(
        "--cvae",
        type=Path,
        help="capfix: the cVAE to fix (default OUT/cvae.npz, or OUT/cvae_e.npz for --variant e)",
    )
    p.add_argument("--prior", type=Path, help="capfix: the pose prior (default OUT/prior.npz)")


def stage_files(out: Path, name: str) -> list[Path]:
    """A stage's files in the weights folder: weights, checkpoint, loss curve."""
    return [out / f"{name}.npz", out / f"{name}.ckpt.pt", out / f"{name}_loss.png"]


def check_stage_outputs(args, name: str, inputs) -> list[Path]:
    """Refuse, before training, to replace a stage's earlier files without --resume (and its
    checkpoint) or --overwrite, or to write over an input. Returns the files already there."""
    from gnochi_core.util.outputs import check_output_file

    if args.out.exists() and not args.out.is_dir():
        raise ValueError(f"--out {args.out} is a file, not a folder; give the weights folder")
    files = stage_files(args.out, name)
    for f in files:  # never an input, even with --overwrite
        check_output_file(f, flag="--out", overwrite=True, inputs=inputs)
    existing = [f for f in files if os.path.lexists(f)]
    ckpt = files[1]
    if existing and not (args.resume and ckpt.is_file()) and not args.overwrite:
        resume = "pass --resume to continue its run, " if ckpt.is_file() else ""
        raise FileExistsError(
            f"--out {args.out} already holds {existing[0].name} from an earlier `gnochi train "
            f"{args.stage}`; {resume}pass --overwrite to train a new one over it, or choose "
            "another --out"
        )
    return existing


def _inputs(args) -> list[Path]:
    files = [args.data / "manifest.json", *sorted(Path(args.data).glob("shard-*.npz"))]
    if args.stage == "capfix":
        files += [_capfix_cvae(args), args.prior or args.out / "prior.npz"]
    if args.body not in (None, "open", "smpl"):
        files.append(Path(args.body))
    return files


def _capfix_cvae(args) -> Path:
    """The cVAE CapFix trains on: --cvae, else the variant's file in --out."""
    from gnochi_core.models.loader import variant_file

    return args.cvae or args.out / variant_file(args.variant or "d")


def _drop_stale_png(result: dict, existing: list[Path]) -> dict:
    """An earlier loss curve the new run did not redraw (no matplotlib) would be stale."""
    for f in existing:
        if f.name.endswith("_loss.png") and result.get("loss_png") is None and f.exists():
            f.unlink()
    return result


def run(args) -> dict:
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

        existing = check_stage_outputs(args, "prior", _inputs(args))
        cfg = preset("prior", args.preset, **overrides)
        result = train_prior(args.data, args.out, cfg, args.resume, args.body)
        return _drop_stale_png(result, existing)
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
        from gnochi_core.models.loader import variant_file

        existing = check_stage_outputs(args, variant_file(variant)[:-4], _inputs(args))
        result = train_cvae(args.data, args.out, cfg, args.resume, args.body)
        return _drop_stale_png(result, existing)
    if args.variant not in (None, "d", "e"):
        raise ValueError(
            f"CapFix is variant d (on cvae.npz) or e (on cvae_e.npz), got --variant {args.variant}"
        )
    from gnochi_core.models.loader import capfix_file
    from gnochi_core.models.train.capfix import train_capfix

    cvae = _capfix_cvae(args)
    existing = check_stage_outputs(args, capfix_file(cvae.name)[:-4], _inputs(args))
    result = train_capfix(
        args.data,
        args.out,
        preset("capfix", args.preset, **overrides),
        args.resume,
        args.body,
        cvae,
        args.prior,
    )
    return _drop_stale_png(result, existing)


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
