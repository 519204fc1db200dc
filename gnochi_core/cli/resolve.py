"""`gnochi resolve --pair P --out Q [--json]`: the SDF penalty resolver on a pair (paper 3.2).

Reads a gnochi-pair/1 file (world coordinates), pushes the two bodies out of each other with
the penalty resolver, writes the resolved pair, and reports the exact check of the pair before
and after: ``{"before": <check>, "after": <check>, "steps", "seconds", ...}`` where a check is
``{"inter_cm3", "iou", "min_distance_m", "contact", "self_inter_cm3"}``.

Everything is checked before --out is written: the pair, the body, libigl where the exact
check or SDF needs it, and --out itself (never the input pair, even with --overwrite; an
existing file only with --overwrite).
"""

from __future__ import annotations

import logging
from pathlib import Path

from gnochi_core.cli.argtypes import whole

log = logging.getLogger(__name__)


def add_arguments(p):
    p.add_argument(
        "--pair", required=True, type=Path, help="pair file (gnochi-pair/1 .json or .npz)"
    )
    p.add_argument(
        "--out", required=True, type=Path, help="write the resolved pair here (.json or .npz)"
    )
    p.add_argument(
        "--body",
        default=None,
        help="'open', 'smpl' (GNOCHI_SMPL_PATH) or a body file (default: the pair's body)",
    )
    p.add_argument(
        "--sdf",
        default="auto",
        choices=("auto", "fast", "exact"),
        help="signed distance: numpy grids (fast), libigl (exact), or fast when available",
    )
    p.add_argument("--fixed", default="", choices=("", "a", "b"), help="hold this body still")
    p.add_argument(
        "--max-steps",
        type=whole("--max-steps", 0, 100_000),
        default=None,
        help="step limit (default: the resolver's)",
    )
    p.add_argument("--no-check", action="store_true", help="skip the exact before/after checks")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")


def _needs_igl(args, body) -> str | None:
    """What needs libigl in this run (None: nothing)."""
    if not args.no_check:
        return "the exact before/after check"
    if args.sdf == "exact":
        return "--sdf exact"
    if args.sdf == "auto":
        from gnochi_core.collision.resolver.sdf import fast_available

        if not fast_available(body):
            return "--sdf auto on a body without numpy SDF grids (only the open body has them)"
    return None


def require_igl(what: str, hint: str = "") -> None:
    """ValueError naming the extra that provides libigl, when it does not import."""
    try:
        import igl  # noqa: F401
    except ImportError:
        raise ValueError(
            f"{what} needs libigl, which is in the [train] extra: pip install 'gnochi[train]'{hint}"
        ) from None


def run(args) -> dict:
    import numpy as np

    from gnochi_core.body.model import Body
    from gnochi_core.body.registry import load_body_data
    from gnochi_core.collision.metrics.check import pair_checker
    from gnochi_core.collision.resolver.solver import (
        ResolverConfig,
        joint_rotation_change,
        resolve_pair,
    )
    from gnochi_core.io.posefile import read_pair, write_pair
    from gnochi_core.util.outputs import check_output_file

    if args.out.suffix.lower() not in (".json", ".npz"):
        raise ValueError(f"--out must end in .json or .npz, got {args.out}")
    if args.max_steps is not None and args.max_steps < 0:
        raise ValueError("--max-steps must be >= 0")
    inputs = [args.pair] + ([Path(args.body)] if args.body not in (None, "open", "smpl") else [])
    check_output_file(args.out, flag="--out", overwrite=args.overwrite, inputs=inputs)
    pair = read_pair(args.pair)
    body = Body(load_body_data(args.body or pair.body))
    igl_use = _needs_igl(args, body)
    if igl_use is not None:
        require_igl(igl_use, "" if args.no_check else " (or pass --no-check to skip the check)")
    overrides = {"sdf": args.sdf}
    if args.max_steps is not None:
        overrides["max_steps"] = args.max_steps
    config = ResolverConfig(**overrides)
    fixed = (args.fixed,) if args.fixed else ()
    out, r = resolve_pair(body, pair, fixed=fixed, config=config)
    write_pair(args.out, out)
    log.info("wrote %s", args.out)
    rot = [
        joint_rotation_change(p.axis_angle, q.axis_angle, range(1, 24))
        for p, q in ((pair.a, out.a), (pair.b, out.b))
    ]
    check = None if args.no_check else pair_checker(body)
    result = {
        "before": None if check is None else check(pair.a, pair.b),
        "after": None if check is None else check(out.a, out.b),
        "steps": r.steps,
        "seconds": r.seconds,
        "converged": r.converged,
        "penetrating_before": r.penetrating_before,
        "penetrating_after": r.penetrating_after,
        "self_penetrating_before": r.self_penetrating_before,
        "self_penetrating_after": r.self_penetrating_after,
        "joint_rotation_change_deg": {
            "a": float(np.degrees(rot[0])),
            "b": float(np.degrees(rot[1])),
        },
        "transl_change_m": {
            "a": float(np.linalg.norm(out.a.transl - pair.a.transl)),
            "b": float(np.linalg.norm(out.b.transl - pair.b.transl)),
        },
        "sdf": args.sdf,
        "out": str(args.out),
    }
    return result


def format_text(r: dict) -> str:
    lines = [
        f"resolved in {r['steps']} steps, {r['seconds']:.3f} s"
        f"{'' if r['converged'] else ' (step limit reached: some vertices still penetrate)'}"
    ]
    for k in ("before", "after"):
        c = r[k]
        if c is not None:
            lines.append(
                f"  {k:6s} inter {c['inter_cm3']:8.2f} cm3  min distance "
                f"{100 * c['min_distance_m']:6.2f} cm  contact {c['contact']}"
            )
    rot = r["joint_rotation_change_deg"]
    lines.append(f"  mean joint rotation change: a {rot['a']:.2f} deg, b {rot['b']:.2f} deg")
    lines.append(f"  wrote {r['out']}")
    return "\n".join(lines)
