"""`gnochi eval [--weights W] --data D [--ood O] [--json] [--markdown M]`: the paper's Table 1.

Rows: every variant whose weights are in W (default: the shipped weights, variants b and d):
a = W/cvae_a.npz, b = W/cvae.npz, c = W/cvae_c.npz, d = W/cvae.npz + W/capfix.npz.
ID: conditioning poses from D's test split; OOD: --ood (pose files, a folder, a data set,
'examples' = the shipped example poses perturbed (default), or 'prior' = prior samples).
The prior energy uses the official VPoser when $GNOCHI_VPOSER_PATH is set, else W/prior.npz.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

log = logging.getLogger(__name__)


def add_arguments(p):
    p.add_argument("--weights", type=Path, help="weights folder (default: the shipped weights)")
    p.add_argument("--data", required=True, type=Path, help="data set folder; its test split is ID")
    p.add_argument(
        "--ood",
        help="OOD poses: a pose file or folder, a data set, 'examples' (default) or 'prior'",
    )
    p.add_argument("--no-ood", action="store_true", help="skip the OOD rows")
    p.add_argument(
        "--variants", default="a,b,c,d", help="comma-separated subset of a,b,c,d (those present)"
    )
    p.add_argument("--id-poses", type=int, default=100)
    p.add_argument("--ood-poses", type=int, default=70)
    p.add_argument("--samples", type=int, default=10, help="generations per conditioning pose")
    p.add_argument("--rec-pairs", type=int, default=2000, help="ID test pairs for L_rec, E_r, E_t")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--prior", help="pose prior for the energy: 'open' (W/prior.npz), 'vposer', or a file"
    )
    p.add_argument("--markdown", type=Path, help="also write the table as Markdown here")
    p.add_argument(
        "--workers",
        type=int,
        default=0,
        help="processes for the exact pair checks (0 = this process)",
    )


def run(args) -> dict:
    import numpy as np

    from gnochi_core.body.model import Body
    from gnochi_core.io.dataset_folder import load_dataset
    from gnochi_core.models.evaluate import (
        EvalConfig,
        PairChecker,
        evaluate,
        ood_conditioning,
        table_markdown,
    )
    from gnochi_core.models.loader import load_models, variant_file
    from gnochi_core.models.prior import VPOSER_ENV, load_prior
    from gnochi_core.models.weights_io import default_weights_dir
    from gnochi_core.util.files import atomic_write_text

    if args.workers < 0:
        raise ValueError("--workers must be >= 0")
    for k in ("id_poses", "ood_poses", "samples", "rec_pairs"):
        if getattr(args, k) < 1:
            raise ValueError(f"--{k.replace('_', '-')} must be >= 1")
    wanted = [v.strip() for v in args.variants.split(",") if v.strip()]
    for v in wanted:
        variant_file(v)
    folder = args.weights or default_weights_dir()
    variants = {}
    for v in wanted:
        if not (folder / variant_file(v)).is_file() or (
            v == "d" and not (folder / "capfix.npz").is_file()
        ):
            continue
        variants[v] = load_models(folder, dtype=np.float64, variant=v)
    if not variants:
        raise FileNotFoundError(
            f"{folder}: no weights for variants {','.join(wanted)} (expected "
            "cvae.npz, cvae_a.npz, cvae_c.npz, capfix.npz)"
        )
    test = load_dataset(args.data, "test")
    if len(test) == 0:
        raise ValueError(f"{args.data}: the test split is empty")
    import os

    from gnochi_core.body.registry import load_body_data

    body_spec = test.manifest.get("body", "open")
    body = Body(load_body_data(body_spec))
    prior_spec = args.prior or ("vposer" if os.environ.get(VPOSER_ENV, "").strip() else "open")
    if prior_spec == "open":
        prior_file = folder / "prior.npz"
        energy_prior = load_prior(prior_file, np.float64) if prior_file.is_file() else None
        if energy_prior is None:
            log.warning("%s has no prior.npz: no prior energy", folder)
    else:
        energy_prior = load_prior(prior_spec, np.float64)
    cfg = EvalConfig(
        id_poses=args.id_poses,
        samples=args.samples,
        ood_poses=args.ood_poses,
        rec_pairs=args.rec_pairs,
        seed=args.seed,
    )
    ood_aa, ood_desc = (None, None)
    if not args.no_ood:
        ood_aa, ood_desc = ood_conditioning(
            args.ood, cfg.ood_poses, cfg.seed, cfg.ood_noise, next(iter(variants.values())).prior
        )
    t0 = time.perf_counter()
    with PairChecker(body_spec, args.workers) as checker:
        result = evaluate(variants, test, ood_aa, body, energy_prior, cfg, checker)
    result["meta"] = {
        "weights": str(folder),
        "data": str(args.data),
        "ood": ood_desc,
        "prior": None if energy_prior is None else energy_prior.config.source,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    if args.markdown:
        atomic_write_text(args.markdown, table_markdown(result))
        result["meta"]["markdown"] = str(args.markdown)
    return result


def format_text(r: dict) -> str:
    from gnochi_core.models.evaluate import table_text

    m = r.get("meta", {})
    tail = f"\nweights {m.get('weights')}; prior energy by the {m.get('prior')} prior; OOD: {m.get('ood')}"
    return table_text(r) + tail
