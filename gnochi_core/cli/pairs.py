"""`gnochi pairs synth|import-bvh|show`: base pairs from the synthesizer or BVH takes; pictures.

- ``gnochi pairs synth --archetype NAME|all --n N --seed S --out DIR [--no-resolve]``: one
  gnochi-pair/1 JSON per pair (world placement, meta {source, archetype, group, ...}) plus
  manifest.json (per archetype: attempts, rejection reasons, diversity, seconds).
- ``gnochi pairs import-bvh A.bvh B.bvh --out DIR``: `gnochi_core.dataset.bvh_pairs.import_bvh_pair`.
- ``gnochi pairs show DIR --png X [--per-archetype K]``: a contact sheet, conditioning person
  (a) purple and reaction person (b) green, as in the paper's figures.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from gnochi_core.cli.argtypes import whole
from gnochi_core.cli.main import add_json_flag

log = logging.getLogger(__name__)

_OVERWRITE_HELP = (
    "replace an earlier pairs folder in --out (its stale pair files are removed); a folder "
    "holding anything else is never touched"
)


def add_arguments(p):
    sub = p.add_subparsers(dest="pairs_verb", required=True, metavar="SUBVERB")
    s = sub.add_parser("synth", help="procedural base pairs (archetypes)")
    s.add_argument("--archetype", default="all", help="an archetype name, a comma list, or 'all'")
    s.add_argument("--n", type=whole("--n", 1, 100_000), default=8, help="pairs per archetype")
    s.add_argument("--seed", type=whole("--seed", 0, 4294967295), default=0)
    s.add_argument("--out", type=Path, required=True, help="output folder")
    s.add_argument(
        "--batch", type=whole("--batch", 1, 4096), default=32, help="samples optimized together"
    )
    s.add_argument(
        "--no-resolve",
        action="store_true",
        help="reject interpenetrating samples instead of running the SDF penalty "
        "resolver on them (gnochi_core.collision.resolver.solver) before the final "
        "check",
    )
    s.add_argument("--body", default="open", help="'open', 'smpl' or a body file")
    s.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP)
    add_json_flag(s)
    s.set_defaults(_pairs=_run_synth)

    b = sub.add_parser("import-bvh", help="a two-person BVH take as pairs")
    b.add_argument("bvh_a", type=Path, help="person a's BVH file")
    b.add_argument("bvh_b", type=Path, help="person b's BVH file (same take)")
    b.add_argument("--out", type=Path, required=True, help="output folder")
    b.add_argument(
        "--subsample", type=whole("--subsample", 1), default=None, help="frame stride (>= 1)"
    )
    b.add_argument(
        "--max-pairs",
        type=whole("--max-pairs", 1),
        default=None,
        help="keep at most this many pairs (>= 1)",
    )
    b.add_argument("--scale", default=None, help="metres per BVH unit, or 'auto'")
    b.add_argument("--up", default=None, choices=("y", "z"))
    b.add_argument("--body", default="open")
    b.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP)
    add_json_flag(b)
    b.set_defaults(_pairs=_run_import_bvh)

    v = sub.add_parser("show", help="a contact sheet of a pairs folder")
    v.add_argument("dir", type=Path, help="a folder written by `pairs synth` or `import-bvh`")
    v.add_argument("--png", type=Path, required=True)
    v.add_argument(
        "--per-archetype",
        type=whole("--per-archetype", 0, 10_000),
        default=3,
        help="at most this many pairs per archetype (0 = all)",
    )
    v.add_argument("--ncols", type=whole("--ncols", 1, 64), default=6)
    v.add_argument("--cell", default="300x340", help="cell size WxH in pixels")
    v.add_argument("--body", default="open")
    v.add_argument("--overwrite", action="store_true", help="replace an existing --png")
    add_json_flag(v)
    v.set_defaults(_pairs=_run_show)


def run(args) -> dict:
    return args._pairs(args)


# ----------------------------------------------------------------------------- synth
def _run_synth(args) -> dict:
    from gnochi_core.body.registry import load_body_data
    from gnochi_core.io.pairs_folder import plan_pairs_dir, write_pairs_dir
    from gnochi_core.synth import synthesizer as synth

    names = (
        synth.archetype_names()
        if args.archetype == "all"
        else [a.strip() for a in args.archetype.split(",") if a.strip()]
    )
    for n in names:
        synth.get_archetype(n)  # a clear error for unknown names
    if args.n < 1:
        raise ValueError(f"--n must be >= 1, got {args.n}")
    plan = plan_pairs_dir(
        args.out, overwrite=args.overwrite, inputs=_body_inputs(args.body), verb="pairs synth"
    )
    body = load_body_data(args.body)
    resolve = None if args.no_resolve else synth.default_resolver()
    t0 = time.perf_counter()
    pairs, per = [], {}

    def progress(results):
        done = sum(len(r.pairs) for r in results.values())
        log.info(
            "synth: %d / %d pairs (%.0f s)", done, args.n * len(names), time.perf_counter() - t0
        )

    results = synth.run_synth_many(
        names, args.n, args.seed, body=body, resolve=resolve, batch=args.batch, progress=progress
    )
    for name, res in results.items():
        log.info(
            "%s: %d pairs, %d attempts, rejected %s",
            name,
            len(res.pairs),
            res.attempts,
            dict(res.rejected),
        )
        pairs.extend(res.pairs)
        per[name] = res.summary()
    seconds = time.perf_counter() - t0
    manifest = {
        "source": "synth",
        "body": args.body,
        "seed": args.seed,
        "n": args.n,
        "archetypes": per,
        "seconds": round(seconds, 3),
        "pairs_per_min": round(60.0 * len(pairs) / max(seconds, 1e-9), 2),
        "groups": sorted({p.meta["group"] for p in pairs}),
    }
    written = write_pairs_dir(args.out, pairs, manifest, plan=plan)
    attempts = sum(r["attempts"] for r in per.values())
    return {
        "out": str(args.out),
        "pairs": len(pairs),
        "attempts": attempts,
        "rejection_rate": round(1.0 - len(pairs) / max(attempts, 1), 4),
        "seconds": manifest["seconds"],
        "pairs_per_min": manifest["pairs_per_min"],
        "archetypes": per,
        "files": len(written["files"]),
    }


def _body_inputs(spec) -> list[Path]:
    """The body file a --body value names, as an input no output may replace."""
    return [Path(spec)] if spec not in (None, "open", "smpl") else []


# ----------------------------------------------------------------------------- bvh
def _run_import_bvh(args) -> dict:
    from gnochi_core.cli.pose import parse_scale

    try:
        from gnochi_core.dataset import bvh_pairs
    except ModuleNotFoundError as e:
        if e.name != "gnochi_core.dataset.bvh_pairs":
            raise
        raise ValueError(
            "import-bvh needs gnochi_core.dataset.bvh_pairs, which this checkout lacks"
        ) from None
    for p in (args.bvh_a, args.bvh_b):
        if not p.is_file():
            raise FileNotFoundError(f"BVH file not found: {p}")
    bvh_pairs.check_two_files(args.bvh_a, args.bvh_b)
    if args.max_pairs is not None and args.max_pairs < 1:
        raise ValueError(
            f"--max-pairs must be >= 1, got {args.max_pairs}; leave it out to keep every "
            "frame in contact"
        )
    if args.subsample is not None and args.subsample < 1:
        raise ValueError(f"--subsample must be a frame stride >= 1, got {args.subsample}")
    kw = {
        "subsample": args.subsample,
        "max_pairs": args.max_pairs,
        "up": args.up,
        "scale": None if args.scale is None else parse_scale(args.scale),
    }
    kw = {k: v for k, v in kw.items() if v is not None}
    manifest = bvh_pairs.import_bvh_pair_to_dir(
        args.bvh_a, args.bvh_b, args.out, args.body, overwrite=args.overwrite, **kw
    )
    return {
        "out": str(args.out),
        "pairs": int(manifest.get("count", 0)),
        "manifest": {k: v for k, v in manifest.items() if k != "files"},
    }


# ----------------------------------------------------------------------------- show
def pair_view(
    joints_a: np.ndarray,
    joints_b: np.ndarray,
    aa_root_a: np.ndarray,
    elevation: float = 12.0,
    toward_front: float = 30.0,
) -> tuple[float, float]:
    """(azimuth_deg, elevation_deg) that shows a pair side by side: looking across the line
    joining the two pelvises, from the side A faces, turned `toward_front` degrees to A's
    front. joints_*: (24, 3) posed joints; aa_root_a: (3,) A's global orientation."""
    from gnochi_core.body.rotations import axis_angle_to_matrix

    d = (joints_b[0] - joints_a[0])[[0, 2]]
    facing = (axis_angle_to_matrix(aa_root_a) @ np.array([0.0, 0.0, 1.0]))[[0, 2]]
    facing = facing / max(np.linalg.norm(facing), 1e-9)
    if np.linalg.norm(d) < 0.05:
        e = facing
    else:
        d = d / np.linalg.norm(d)
        e = np.array([-d[1], d[0]])
        if e @ facing < 0:
            e = -e
        if abs(e @ facing) < 0.2:  # face to face: look at A's front three-quarter side
            e = np.sign(e @ np.array([facing[1], -facing[0]]) or 1.0) * e
        t = np.radians(toward_front) * (1.0 if np.cross(e, facing) >= 0 else -1.0)
        c, s = np.cos(t), np.sin(t)
        e = np.array([c * e[0] - s * e[1], s * e[0] + c * e[1]])
    return float(np.degrees(np.arctan2(e[0], e[1]))), float(elevation)


def render_pair_sheet(
    body, pairs, labels=None, ncols: int = 6, cell=(300, 340), supersample: int = 1
) -> np.ndarray:
    """(H, W, 3) uint8 contact sheet: each pair in its own cell, a purple, b green, viewed
    by `pair_view`. body: a `Body`."""
    from gnochi_core.render import GREEN, PURPLE, render_meshes
    from gnochi_core.render.font import draw_text

    if not pairs:
        raise ValueError("no pairs to show")
    cw, ch = cell
    ncols = max(1, min(ncols, len(pairs)))
    nrows = -(-len(pairs) // ncols)
    line = 2
    sheet = np.full(
        (nrows * ch + (nrows - 1) * line, ncols * cw + (ncols - 1) * line, 3), 205, dtype=np.uint8
    )
    for i, pr in enumerate(pairs):
        oa = body.forward(pr.a.axis_angle, pr.a.transl)
        ob = body.forward(pr.b.axis_angle, pr.b.transl)
        view = pair_view(oa.joints, ob.joints, pr.a.axis_angle[0])
        meshes = [
            {"vertices": oa.vertices, "faces": body.faces, "color": PURPLE, "name": "a"},
            {"vertices": ob.vertices, "faces": body.faces, "color": GREEN, "name": "b"},
        ]
        img = render_meshes(meshes, cw, ch, view, supersample=supersample)
        if labels is not None and labels[i]:
            draw_text(
                img, str(labels[i]).upper(), 5, 5, (40, 40, 48), scale=1, background=(255, 255, 255)
            )
        r, c = divmod(i, ncols)
        y, x = r * (ch + line), c * (cw + line)
        sheet[y : y + ch, x : x + cw] = img
    for i in range(len(pairs), nrows * ncols):
        r, c = divmod(i, ncols)
        y, x = r * (ch + line), c * (cw + line)
        sheet[y : y + ch, x : x + cw] = 255
    return sheet


def _pair_label(pr) -> str:
    m = pr.meta
    name = m.get("archetype") or m.get("take") or m.get("source", "")
    chk = m.get("check", {})
    extra = f" {chk['inter_cm3']:.1f}CM3" if "inter_cm3" in chk else ""
    return f"{name} {m.get('index', '')}{extra}".strip()


def _run_show(args) -> dict:
    from gnochi_core.body.model import Body
    from gnochi_core.body.registry import load_body_data
    from gnochi_core.io.pairs_folder import read_pairs_dir
    from gnochi_core.render import write_png
    from gnochi_core.util.outputs import check_output_file

    pairs, manifest = read_pairs_dir(args.dir)
    inputs = [args.dir / "manifest.json", *(args.dir / f for f in manifest["files"])]
    check_output_file(args.png, flag="--png", overwrite=args.overwrite, inputs=inputs)
    if not pairs:
        raise ValueError(f"{args.dir} holds no pairs")
    try:
        cw, ch = (int(v) for v in args.cell.lower().split("x"))
    except ValueError:
        raise ValueError(f"--cell must be WxH, e.g. 300x340, got {args.cell!r}") from None
    keep, seen = [], {}
    for pr in pairs:
        key = pr.meta.get("archetype") or pr.meta.get("group") or ""
        seen[key] = seen.get(key, 0) + 1
        if args.per_archetype <= 0 or seen[key] <= args.per_archetype:
            keep.append(pr)
    body = Body(load_body_data(args.body))
    sheet = render_pair_sheet(body, keep, [_pair_label(p) for p in keep], args.ncols, (cw, ch))
    write_png(args.png, sheet)
    log.info("wrote %s (%d pairs)", args.png, len(keep))
    return {
        "png": str(args.png),
        "pairs": len(keep),
        "of": len(pairs),
        "width": int(sheet.shape[1]),
        "height": int(sheet.shape[0]),
        "source": manifest.get("source"),
    }


def format_text(r: dict) -> str:
    if "png" in r:
        return f"wrote {r['png']}: {r['pairs']} of {r['of']} pairs"
    if "manifest" in r:
        return f"wrote {r['pairs']} pairs to {r['out']}"
    if "archetypes" in r:
        lines = [
            f"wrote {r['pairs']} pairs to {r['out']} in {r['seconds']:.1f} s "
            f"({r['pairs_per_min']:.1f} pairs/min), rejection rate {r['rejection_rate']:.0%}"
        ]
        for name, s in r["archetypes"].items():
            lines.append(
                f"  {name:20s} {s['pairs']:4d}/{s['attempts']:<4d} rejected "
                f"{s['rejected']} diversity {s['diversity_m']:.3f} m"
            )
        return "\n".join(lines)
    return str(r)
