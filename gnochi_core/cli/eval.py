"""`gnochi eval [--weights W] [--data D | --no-id] [--ood O] [--refine] [--json] [--markdown M] [--overwrite]`: the paper's Table 1.

Rows: every variant whose weights are in W (default: the shipped weights, variants b and d):
a = W/cvae_a.npz, b = W/cvae.npz, c = W/cvae_c.npz, d = W/cvae.npz + W/capfix.npz,
e = W/cvae_e.npz + W/capfix_e.npz (label-conditioned; its samples are "any", with labels drawn
as --any-mode says); with --refine also "(d) + refine", d's samples after the Copilot's exact
refine. --labels adds, for e, the label realization per label (`models.label_eval`) on
--label-poses OOD poses x --label-samples reactions per label.
ID: conditioning poses from D's test split (--no-id skips them, and then D is optional);
OOD: --ood ('real' = the shipped CMU poses, all of them, unperturbed (default); 'examples' =
the shipped example poses perturbed; 'prior' = prior samples; pose files, a folder, a data set).
The prior energy uses the official VPoser when $GNOCHI_VPOSER_PATH is set, else W/prior.npz.
--per-sample F writes each sample's exact Inter, IoU and contact (per row, in pose-major
order) and the OOD pose names to F.
--markdown and --per-sample are checked before the evaluation starts (`util.outputs`): an
existing file is replaced only with --overwrite, never one of the run's inputs (weights, the
data sets, pose files, the prior and body files, the shipped assets), even with it; both are
written atomically. Progress (exact checks done, rate, ETA) goes to stderr; --quiet drops it.
--body FILE gives the body of a data set built on a body file (its manifest names only 'open'
or 'smpl'; a path there is refused).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from gnochi_core.cli.argtypes import whole

log = logging.getLogger(__name__)


def add_arguments(p):
    p.add_argument("--weights", type=Path, help="weights folder (default: the shipped weights)")
    p.add_argument(
        "--data", type=Path, help="data set folder; its test split is ID (optional with --no-id)"
    )
    p.add_argument(
        "--ood",
        help="OOD poses: 'real' (default), 'examples', 'prior', a pose file or "
        "folder, or a data set",
    )
    p.add_argument("--no-ood", action="store_true", help="skip the OOD rows")
    p.add_argument("--no-id", action="store_true", help="skip the ID rows (no data set needed)")
    p.add_argument(
        "--variants",
        default="a,b,c,d,e",
        help="comma-separated subset of a,b,c,d,e (those present)",
    )
    p.add_argument(
        "--any-mode",
        choices=("classifier", "token"),
        default="classifier",
        help="variant e's 'any': labels drawn from p(label | θ_C) (default) or the 'any' slot",
    )
    p.add_argument(
        "--labels",
        action="store_true",
        help="variant e: label realization per label on the OOD poses (no refine)",
    )
    p.add_argument(
        "--label-poses",
        type=whole("--label-poses", 1, 10_000),
        default=24,
        help="OOD poses for --labels",
    )
    p.add_argument(
        "--label-samples",
        type=whole("--label-samples", 1, 100),
        default=2,
        help="reactions per pose and label for --labels",
    )
    p.add_argument(
        "--refine",
        action="store_true",
        help="add the row (d) + refine: d's samples after the Copilot's exact refine",
    )
    p.add_argument("--id-poses", type=int, default=100)
    p.add_argument(
        "--ood-poses",
        type=int,
        default=None,
        help="OOD poses (default: all 168 real poses; 70 for the other sets, repeats perturbed)",
    )
    p.add_argument("--samples", type=int, default=10, help="generations per conditioning pose")
    p.add_argument("--rec-pairs", type=int, default=2000, help="ID test pairs for L_rec, E_r, E_t")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--prior", help="pose prior for the energy: 'open' (W/prior.npz), 'vposer', or a file"
    )
    p.add_argument("--markdown", type=Path, help="also write the table as Markdown here")
    p.add_argument("--per-sample", type=Path, help="also write the per-sample checks (JSON) here")
    p.add_argument(
        "--overwrite", action="store_true", help="replace an existing --markdown / --per-sample"
    )
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument(
        "--body",
        help="body spec ('open', 'smpl' or a body file; default: the data set's body)",
    )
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
    )
    from gnochi_core.models.loader import load_models, variant_file
    from gnochi_core.models.prior import VPOSER_ENV, load_prior
    from gnochi_core.models.results_table import table_markdown
    from gnochi_core.models.weights_io import default_weights_dir
    from gnochi_core.util.files import atomic_write_json, atomic_write_text

    if args.workers < 0:
        raise ValueError("--workers must be >= 0")
    for k in ("id_poses", "ood_poses", "samples", "rec_pairs"):
        if getattr(args, k) is not None and getattr(args, k) < 1:
            raise ValueError(f"--{k.replace('_', '-')} must be >= 1")
    if args.no_id and args.no_ood:
        raise ValueError("--no-id and --no-ood leave nothing to evaluate")
    if args.data is None and not args.no_id:
        raise ValueError("--data is required for the ID rows; pass --no-id for the OOD rows alone")
    wanted = [v.strip() for v in args.variants.split(",") if v.strip()]
    for v in wanted:
        variant_file(v)
    folder = args.weights or default_weights_dir()
    check_outputs(args, eval_inputs(args, folder))  # before anything is loaded or evaluated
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
            "cvae.npz, cvae_a.npz, cvae_c.npz, capfix.npz, cvae_e.npz)"
        )
    test = None
    if not args.no_id:
        test = load_dataset(args.data, "test", body=args.body)
        if len(test) == 0:
            raise ValueError(f"{args.data}: the test split is empty")
    import os

    from gnochi_core.body.registry import load_body_data

    body_spec = test.manifest.get("body", "open") if test is not None else (args.body or "open")
    if args.refine and "d" not in variants:
        raise ValueError(
            "--refine refines variant d: include d in --variants (it needs capfix.npz)"
        )
    if args.refine and body_spec != "open":
        raise ValueError(
            f"--refine uses the shipped open-body part SDF; this run's body is {body_spec!r}"
        )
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
        any_mode=args.any_mode,
    )
    if args.labels and ("e" not in variants or not variants["e"].labels):
        raise ValueError(
            f"--labels measures the label-conditioned variant e: {folder} has no labelled "
            "cvae_e.npz (train it with `gnochi train cvae --variant e`)"
        )
    if args.labels and args.no_ood:
        raise ValueError("--labels measures on the OOD poses: drop --no-ood")
    ood_aa, ood_desc, ood_names = (None, None, None)
    if not args.no_ood:
        ood_aa, ood_desc, ood_names = ood_conditioning(
            args.ood,
            cfg.ood_poses,
            cfg.seed,
            cfg.ood_noise,
            next(iter(variants.values())).prior,
            body=args.body,
        )
    refine = ExactRefine(str(folder)) if args.refine else None
    t0 = time.perf_counter()
    with PairChecker(body_spec, args.workers) as checker:
        result = evaluate(
            variants, test, ood_aa, body, energy_prior, cfg, checker, refine, not args.quiet
        )
    if args.labels:
        from gnochi_core.models.label_eval import label_realization_rows

        result["labels"] = {
            "e": label_realization_rows(
                variants["e"],
                ood_aa,
                body,
                LabelRealizer(body),
                args.label_poses,
                args.label_samples,
                args.seed,
            )
        }
    samples = result.pop("samples")
    result["meta"] = {
        "weights": str(folder),
        "data": None if test is None else str(args.data),
        "ood": ood_desc,
        "ood_set": None if args.no_ood else (args.ood or "real"),
        "ood_names": ood_names,
        "prior": None if energy_prior is None else energy_prior.config.source,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    check_outputs(args, eval_inputs(args, folder))  # nothing appeared there meanwhile
    if args.markdown:
        text = table_markdown(result)
        if result.get("labels"):
            from gnochi_core.models.label_eval import label_table_markdown

            text += "\n" + label_table_markdown(result["labels"])
        atomic_write_text(args.markdown, text)
        result["meta"]["markdown"] = str(args.markdown)
    if args.per_sample:
        atomic_write_json(
            args.per_sample,
            {
                "format": PER_SAMPLE_FORMAT,
                "config": result["config"],
                "ood_names": ood_names,
                "samples": samples,
            },
        )
        result["meta"]["per_sample"] = str(args.per_sample)
    return result


PER_SAMPLE_FORMAT = "gnochi-eval-samples/1"
#: The output flags of `eval` and their argparse names.
OUTPUTS = (("--markdown", "markdown"), ("--per-sample", "per_sample"))


def _files(path) -> list[Path]:
    """`path` when it is a file, the files directly in it when it is a folder, else []."""
    p = Path(path).expanduser()
    if p.is_file():
        return [p]
    if p.is_dir():
        return [q for q in p.iterdir() if q.is_file()]
    return []


def eval_inputs(args, weights: Path) -> list[Path]:
    """The files this run may read: the weights folder, the data set (--data), the OOD poses
    (--ood), the --prior and --body files, the files $GNOCHI_VPOSER_PATH and $GNOCHI_SMPL_PATH
    name, and the shipped assets. No output may replace one of them."""
    import os

    from gnochi_core.body.registry import SMPL_ENV
    from gnochi_core.models.prior import VPOSER_ENV

    files = _files(weights)
    if args.data is not None:
        files += _files(args.data)
    if args.ood is not None and args.ood not in ("real", "examples", "prior"):
        files += _files(args.ood)
    for spec in (args.prior, args.body):
        if spec not in (None, "open", "smpl", "vposer"):
            files += _files(spec)
    for env in (VPOSER_ENV, SMPL_ENV):
        if os.environ.get(env, "").strip():
            files += _files(os.environ[env].strip())
    assets = Path(__file__).resolve().parents[1] / "assets"
    files += [q for q in assets.rglob("*") if q.is_file()]
    return files


def check_outputs(args, inputs) -> None:
    """Refuse --markdown / --per-sample before the evaluation: an input (even with
    --overwrite), an existing file without --overwrite, a folder, both flags naming one file,
    or a path whose folder cannot be made or written."""
    import os

    from gnochi_core.util.outputs import check_output_file, same_file

    given = [(flag, Path(getattr(args, name))) for flag, name in OUTPUTS if getattr(args, name)]
    for flag, path in given:
        check_output_file(path, flag=flag, overwrite=args.overwrite, inputs=inputs)
        parent = Path(os.path.abspath(path)).parent
        while not os.path.lexists(parent) and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir():
            raise ValueError(
                f"{flag} {path}: {parent} is a file, not a folder; choose another {flag}"
            )
        if not os.access(parent, os.W_OK | os.X_OK):
            raise ValueError(
                f"{flag} {path}: the folder {parent} is not writable; choose another {flag}"
            )
    if len(given) == 2:
        (fa, a), (fb, b) = given
        if os.path.abspath(a) == os.path.abspath(b) or same_file(a, b):
            raise ValueError(f"{fa} and {fb} name the same file {a}; give each its own path")


class LabelRealizer:
    """realize(verts_c, verts_r, label) -> `synth.contacts.label_realization`'s dict, on the
    body's faces and regions (the CLI hands it to `models.label_eval`)."""

    def __init__(self, body):
        from gnochi_core.body.regions import body_regions

        self.faces = body.faces
        self.regions = body_regions(body.data)

    def __call__(self, verts_c, verts_r, label):
        from gnochi_core.synth.contacts import label_realization

        return label_realization(verts_c, verts_r, self.faces, self.regions, label)


class ExactRefine:
    """refine(aa_c, t_c, aa_r, t_r) -> (aa_r, t_r): `Copilot.refine` of R against C (the exact
    refine of `generate --refine`), for `evaluate`'s (d) + refine row. Picklable: each process
    builds its Copilot (open body, the weights folder's variant d) on first use."""

    def __init__(self, weights: str):
        self.weights = weights
        self._cp = None

    def __getstate__(self):
        return {"weights": self.weights, "_cp": None}

    def __call__(self, aa_c, t_c, aa_r, t_r):
        from gnochi_core.pose import Pose

        if self._cp is None:
            from gnochi_core.copilot.copilot import Copilot

            self._cp = Copilot.from_files("open", self.weights, "d")
        pose_r, _ = self._cp.refine(Pose(aa_c, t_c), Pose(aa_r, t_r))
        return pose_r.axis_angle, pose_r.transl


def format_text(r: dict) -> str:
    from gnochi_core.models.results_table import table_text

    m = r.get("meta", {})
    tail = f"\nweights {m.get('weights')}; prior energy by the {m.get('prior')} prior; OOD: {m.get('ood')}"
    return table_text(r) + tail
