"""`gnochi dataset build | stats | show`: build, inspect and picture close-contact datasets.

gnochi dataset build --preset tiny|default --out D [--workers N] [--backend local|ray]
gnochi dataset stats D [--json]
gnochi dataset show D --index I --png X [--glb Y]
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from gnochi_core.cli.argtypes import require_extra, whole
from gnochi_core.cli.main import add_json_flag

log = logging.getLogger(__name__)

#: What a build imports beyond numpy (the [train] extra): the synthesizer and the prior
#: projection (torch), the exact checks (libigl, scipy), the progress bar (tqdm).
BUILD_MODULES = ("torch", "scipy", "igl", "tqdm")
#: Largest --workers (processes or Ray CPUs).
MAX_WORKERS = 4096
#: Largest --variants per base pair (the paper uses 10).
MAX_VARIANTS = 1000

#: Printed after Ctrl-C (`cli.main`): finished shards are kept.
INTERRUPT_NOTE = (
    "the build is resumable: rerun the same command to continue from the finished shards"
)


def add_arguments(p):
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")

    b = sub.add_parser(
        "build",
        help="build (or resume) a dataset",
        description="Build a dataset from a preset; rerun the same command to "
        "resume an interrupted build.",
    )
    add_json_flag(b)
    b.add_argument("--preset", default="tiny", help="micro | tiny | default (default: tiny)")
    b.add_argument("--out", type=Path, required=True, help="dataset folder")
    b.add_argument(
        "--workers",
        type=whole("--workers", 0, MAX_WORKERS),
        default=os.cpu_count() or 1,
        help="worker processes / Ray CPUs (default: all cores; 0 = this process)",
    )
    b.add_argument(
        "--backend",
        default="local",
        choices=("local", "ray"),
        help="local process pool (default) or a Ray cluster (pip install 'gnochi[ray]')",
    )
    b.add_argument(
        "--seed", type=whole("--seed", 0, 2**63 - 1), help="build seed (default: the preset's, 0)"
    )
    b.add_argument(
        "--variants",
        type=whole("--variants", 0, MAX_VARIANTS),
        help="augmented variants per base pair (paper: 10)",
    )
    b.add_argument(
        "--projection",
        choices=("auto", "prior", "limits", "none"),
        help="pose projection after the noise (default auto: prior once its weights "
        "exist, else joint limits)",
    )
    b.add_argument("--resolver", choices=("penalty", "none"), help="collision resolver")
    b.add_argument(
        "--bvh",
        action="append",
        metavar="A.bvh,B.bvh",
        help="a two-person BVH take (repeatable; default: $GNOCHI_BVH_PAIRS)",
    )
    b.add_argument("--hi4d", metavar="ROOT", help="Hi4D root folder (default: $GNOCHI_HI4D_ROOT)")
    b.add_argument("--no-synth", action="store_true", help="leave out the procedural archetypes")
    b.add_argument("--overwrite", action="store_true", help="replace a different build in --out")
    b.add_argument("--quiet", action="store_true", help="no progress bar")

    s = sub.add_parser("stats", help="counts, split hygiene, contact and Inter of a dataset")
    add_json_flag(s)
    s.add_argument("folder", type=Path)
    s.add_argument("--verify", action="store_true", help="check every shard's sha256")

    w = sub.add_parser("show", help="picture one pair: A purple (conditioning), B green (reaction)")
    add_json_flag(w)
    w.add_argument("folder", type=Path)
    w.add_argument(
        "--index", type=whole("--index", 0), required=True, help="pair index in the dataset"
    )
    w.add_argument("--png", type=Path, required=True, help="write the picture here (.png)")
    w.add_argument("--glb", type=Path, help="also write both meshes here (.glb)")
    w.add_argument("--renderer", default="auto", choices=("auto", "numpy", "blender"))
    w.add_argument("--overwrite", action="store_true", help="replace an existing --png / --glb")


def run(args) -> dict:
    return {"build": _build, "stats": _stats, "show": _show}[args.action](args)


def _build(args) -> dict:
    require_extra(BUILD_MODULES, "gnochi dataset build")
    from gnochi_core.dataset.build import build_dataset
    from gnochi_core.dataset.presets import get_preset

    cfg = get_preset(args.preset).replace(
        seed=args.seed, variants=args.variants, projection=args.projection, resolver=args.resolver
    )
    if args.bvh is not None:
        cfg = cfg.replace(bvh={**(cfg.bvh or {}), "takes": list(args.bvh)})
    if args.hi4d is not None:
        cfg = cfg.replace(hi4d={**(cfg.hi4d or {}), "root": args.hi4d})
    if args.no_synth:
        cfg = cfg.replace(synth={**(cfg.synth or {}), "pairs_per_group": 0})
    if args.workers < 0:
        raise ValueError(f"--workers must be >= 0, got {args.workers}")
    if args.backend == "ray":
        from gnochi_core.dataset.ray_runner import import_ray

        try:
            import_ray()
        except ImportError as e:
            raise ValueError(str(e)) from None
    return build_dataset(
        args.out,
        cfg,
        workers=args.workers,
        backend=args.backend,
        progress=not args.quiet,
        overwrite=args.overwrite,
    )


def _stats(args) -> dict:
    from gnochi_core.dataset.stats import dataset_stats

    return dataset_stats(args.folder, verify=args.verify)


def _show(args) -> dict:
    from gnochi_core.body.model import Body
    from gnochi_core.body.registry import load_body_data
    from gnochi_core.io.dataset_folder import load_dataset
    from gnochi_core.render import GREEN, PURPLE, render_png
    from gnochi_core.util.outputs import check_output_file

    ds = load_dataset(args.folder)
    if not 0 <= args.index < len(ds):
        raise ValueError(f"--index {args.index} is out of range: the dataset has {len(ds)} pairs")
    if args.png.suffix.lower() != ".png":
        raise ValueError(f"--png must end in .png, got {args.png}")
    for flag, path in (("--png", args.png), ("--glb", args.glb)):
        if path is not None:  # never inside the dataset: its files are inputs
            shards = sorted(Path(args.folder).glob("*")) if Path(args.folder).is_dir() else []
            check_output_file(path, flag=flag, overwrite=args.overwrite, inputs=shards)
    pair = ds.pair(args.index)
    body = Body(load_body_data(ds.manifest.get("body", "open")))
    meshes = [
        {
            "vertices": body.forward(p.axis_angle, p.transl).vertices,
            "faces": body.faces,
            "color": c,
            "name": n,
        }
        for p, c, n in ((pair.a, PURPLE, "A_conditioning"), (pair.b, GREEN, "B_reaction"))
    ]
    renderer = render_png(args.png, meshes, backend=args.renderer)
    out = {
        "index": args.index,
        "group": pair.meta["group"],
        "split": pair.meta["split"],
        "source": pair.meta.get("source"),
        "archetype": pair.meta.get("archetype"),
        "variant": pair.meta["variant"],
        "inter_cm3": float(ds["inter_cm3"][args.index]),
        "min_distance_m": float(ds["min_distance_m"][args.index]),
        "png": str(args.png),
        "renderer": renderer,
    }
    if args.glb is not None:
        from gnochi_core.render.glb import write_glb

        write_glb(args.glb, meshes)
        out["glb"] = str(args.glb)
    return out


def format_text(r: dict) -> str:
    if "png" in r:
        return (
            f"pair {r['index']} ({r['group']}, {r['split']}, variant {r['variant']}): "
            f"Inter {r['inter_cm3']:.3f} cm3, min distance {r['min_distance_m'] * 100:.2f} cm"
            f" -> {r['png']}"
        )
    if "stage_cpu_seconds" in r:  # build summary
        lines = [
            f"built {r['pairs']} pairs ({r['train_pairs']} train / {r['test_pairs']} test) "
            f"in {r['groups']} groups ({r['train_groups']} / {r['test_groups']}) -> {r['out']}",
            f"  attempted {r['attempted']} from {r['base_pairs']} base pairs, kept "
            f"{100 * r['kept_rate']:.1f}%; rejected: "
            + ", ".join(f"{k} {v}" for k, v in r["rejected"].items() if v),
            f"  contact after resolve {100 * r['contact_rate_after_resolve']:.1f}%; resolved "
            f"{r['resolved']}",
            f"  Inter before resolve: mean {r['inter_before_cm3']['mean']:.2f} cm3, max "
            f"{r['inter_before_cm3']['max']:.1f}; after: mean "
            f"{r['inter_after_cm3']['mean']:.2f}, max {r['inter_after_cm3']['max']:.1f}; "
            f"stored: max {r['inter_kept_cm3']['max']:.3f}",
            "  CPU seconds per item: "
            + ", ".join(f"{k} {v:.3f}" for k, v in r["cpu_seconds_per_item"].items()),
            f"  wall {r['wall_seconds']:.1f} s, {r['resumed_shards']} shards resumed",
        ]
        for src, d in r["per_source"].items():
            lines.append(
                f"  {src}: {d['pairs']} pairs from {d['base_pairs']} base pairs in "
                f"{d['groups']} groups"
            )
            for a, e in d["per_archetype"].items():
                real = ""
                if e.get("real_base_pairs"):
                    moved = e.get("a_moved_deg")
                    real = f"; {e['real_base_pairs']} real-pose base pairs" + (
                        f", A moved {moved:.1f} deg" if moved is not None else ""
                    )
                lines.append(f"    {a}: {e['pairs']} / {e['attempted']} kept{real}")
        return "\n".join(lines)
    lines = [
        f"{r['pairs']} pairs ({r['train_pairs']} train / {r['test_pairs']} test), "
        f"{r['groups']} groups ({r['train_groups']} / {r['test_groups']}), shared groups "
        f"{r['shared_groups']}",
        f"contact rate {100 * r['contact_rate']:.1f}%, Inter mean {r['inter_cm3_mean']:.3f} "
        f"cm3, max {r['inter_cm3_max']:.3f} cm3",
    ]
    for src, d in r["per_source"].items():
        arch = ", ".join(f"{a} {e['pairs']}" for a, e in d["per_archetype"].items())
        lines.append(f"  {src}: {d['pairs']} pairs in {d['groups']} groups ({arch})")
    return "\n".join(lines)
