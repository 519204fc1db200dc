"""`gnochi resolve --pair P --out Q [--json]`: a pair made valid, the Copilot refine's promise.

Reads a gnochi-pair/1 file (world coordinates), pushes the two bodies out of each other with
the SDF penalty resolver (paper 3.2), and then holds the result to the promise of the
Copilot's exact refine: exact Inter <= 1 cm³ (`REFINE_INTER_CM3`), and in contact when the
input was. When the resolver alone falls short (it stops at its step limit on deep overlaps,
or pushes the bodies apart), `copilot.refine.Refiner` refines the moved body against the held
one (A, or B with --fixed b): its resolver passes, rigid backstop and pull-in, the path
`gnochi generate` refines every reaction with. The resolved pair is written, and the result
reports the exact check before and after, ``{"before": <check>, "after": <check>, "steps",
"seconds", "guarantee", ...}`` where a check is ``{"inter_cm3", "iou", "min_distance_m",
"contact", "self_inter_cm3"}``. A pair the promise could not be kept for is still written;
its ``guarantee.met`` is false and a warning line on stderr says why.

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


def _held(fixed: str) -> tuple[str, str]:
    """(held, moved): the bodies the refine holds and moves (B moves unless --fixed b)."""
    return ("b", "a") if fixed == "b" else ("a", "b")


def keep_promise(body, pair, out, fixed: str = "", max_steps: int | None = None):
    """`out` (the resolver's result for `pair`) held to the refine's promise: (Pair, info).

    Both are measured as the Copilot's refine measures (`Refiner`: exact lattice Inter, the
    part-SDF contact estimate); when `out` falls short, the moved body is refined against the
    held one, keeping contact when `pair` was in contact. info: ``held``, ``refined`` (the
    body the refine moved, None when it did not run), ``stage`` ("resolver" when the resolver
    alone kept the promise, else "refine: " and the refine's stage), ``refine_steps``,
    ``backstop_m``, the lattice ``inter_before_cm3`` / ``inter_after_cm3`` and the estimated
    ``contact_before`` / ``contact_after`` (None without the body's part SDF: ``reason``
    says so), ``seconds``."""
    import time
    from dataclasses import replace

    import numpy as np

    from gnochi_core.collision.resolver.fast_adapter import load_part_sdf
    from gnochi_core.collision.resolver.sdf import fast_available
    from gnochi_core.copilot.refine import REFINE_INTER_CM3, Refiner, main_skin_faces
    from gnochi_core.pose import Pose

    t_start = time.perf_counter()
    held, moved = _held(fixed)
    info = {"held": held, "refined": None, "stage": "resolver", "refine_steps": 0}
    info |= {"backstop_m": 0.0, "reason": None}
    if not fast_available(body):
        info["reason"] = "the refine needs the body's numpy part SDF, which only the open body has"
        info |= dict.fromkeys(("inter_before_cm3", "inter_after_cm3"))
        info |= dict.fromkeys(("contact_before", "contact_after"))
        return out, info | {"seconds": time.perf_counter() - t_start}
    faces = np.asarray(body.faces, dtype=np.int64)
    skin = np.ascontiguousarray(faces[main_skin_faces(faces)])
    part_sdf = load_part_sdf(body)

    def measured(ref, pose):
        inter = ref.inter(pose.axis_angle, pose.transl)
        return inter, ref.touching(pose.axis_angle, pose.transl, inter)

    c_in, c_out, r_out = getattr(pair, held), getattr(out, held), getattr(out, moved)
    ref = Refiner(body, part_sdf, skin, c_out, max_steps)
    same_c = np.array_equal(c_in.axis_angle, c_out.axis_angle) and np.array_equal(
        c_in.transl, c_out.transl
    )
    ref_in = ref if same_c else Refiner(body, part_sdf, skin, c_in)
    inter0, touch0 = measured(ref_in, getattr(pair, moved))
    inter1, touch1 = measured(ref, r_out)
    if inter1 > REFINE_INTER_CM3 or (touch0 and not touch1):
        aa, t, ri = ref.run(r_out.axis_angle, r_out.transl, keep_contact=touch0)
        out = replace(out, **{moved: Pose(aa, t, body=r_out.body)})
        inter1 = ri["refine_inter_cm3"]
        touch1 = ref.touching(aa, t, inter1)
        info |= {"refined": moved, "stage": f"refine: {ri['refine_stage']}"}
        info |= {"refine_steps": ri["refine_steps"], "backstop_m": ri["refine_backstop_m"]}
    info |= {"inter_before_cm3": float(inter0), "inter_after_cm3": float(inter1)}
    info |= {"contact_before": bool(touch0), "contact_after": bool(touch1)}
    return out, info | {"seconds": time.perf_counter() - t_start}


def judge(info: dict, before: dict | None, after: dict | None) -> dict:
    """The result's ``guarantee``: `keep_promise`'s info judged by the exact check when it ran
    (else by the refine's own measures), with ``met``, ``contact_kept`` and ``warning``."""
    from gnochi_core.copilot.refine import REFINE_INTER_CM3

    g = dict(info)
    reason = g.pop("reason")
    g["measured_by"] = "refine"
    if before is not None and after is not None:
        g["inter_before_cm3"], g["inter_after_cm3"] = before["inter_cm3"], after["inter_cm3"]
        g["contact_before"], g["contact_after"] = before["contact"], after["contact"]
        g["measured_by"] = "check"
    if g["inter_after_cm3"] is None:
        g |= {"met": None, "contact_kept": None}
        g["warning"] = f"not verified: --no-check, and {reason}"
        return g
    g["contact_kept"] = bool(g["contact_after"] or not g["contact_before"])
    g["met"] = bool(g["inter_after_cm3"] <= REFINE_INTER_CM3 and g["contact_kept"])
    problems = []
    if g["inter_after_cm3"] > REFINE_INTER_CM3:
        problems.append(f"exact Inter {g['inter_after_cm3']:.2f} cm3 > {REFINE_INTER_CM3:g} cm3")
    if not g["contact_kept"]:
        problems.append("the bodies touched before and no longer do")
    g["warning"] = None
    if problems:
        g["warning"] = "promise not kept: " + "; ".join(problems + ([reason] if reason else []))
    return g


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
    out, kept = keep_promise(body, pair, out, args.fixed, args.max_steps)
    write_pair(args.out, out)
    log.info("wrote %s", args.out)
    rot = [
        joint_rotation_change(p.axis_angle, q.axis_angle, range(1, 24))
        for p, q in ((pair.a, out.a), (pair.b, out.b))
    ]
    check = None if args.no_check else pair_checker(body)
    before = None if check is None else check(pair.a, pair.b)
    after = None if check is None else check(out.a, out.b)
    guarantee = judge(kept, before, after)
    if guarantee["warning"] is not None:
        log.warning("gnochi resolve: warning: %s: %s", args.pair, guarantee["warning"])
    result = {
        "before": before,
        "after": after,
        "steps": r.steps,
        "seconds": r.seconds,
        "converged": r.converged,
        "penetrating_before": r.penetrating_before,
        "penetrating_after": r.penetrating_after,
        "self_penetrating_before": r.self_penetrating_before,
        "self_penetrating_after": r.self_penetrating_after,
        "guarantee": guarantee,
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
    g = r["guarantee"]
    lines = [
        f"resolved in {r['steps']} steps, {r['seconds']:.3f} s"
        f"{'' if r['converged'] else ' (step limit reached: some vertices still penetrate)'}"
    ]
    if g["refined"] is not None:
        lines.append(
            f"  refined {g['refined']} against {g['held']} ({g['stage']}, "
            f"{g['refine_steps']} steps, backstop {100 * g['backstop_m']:.1f} cm), "
            f"{g['seconds']:.3f} s"
        )
    for k in ("before", "after"):
        c = r[k]
        if c is not None:
            lines.append(
                f"  {k:6s} inter {c['inter_cm3']:8.2f} cm3  min distance "
                f"{100 * c['min_distance_m']:6.2f} cm  contact {c['contact']}"
            )
    if g["met"]:
        lines.append(
            f"  promise kept (stage {g['stage']}): exact Inter {g['inter_after_cm3']:.2f} cm3, "
            f"contact {'kept' if g['contact_before'] else 'not required'}"
        )
    else:
        lines.append(f"  WARNING: {g['warning']}")
    rot = r["joint_rotation_change_deg"]
    lines.append(f"  mean joint rotation change: a {rot['a']:.2f} deg, b {rot['b']:.2f} deg")
    lines.append(f"  wrote {r['out']}")
    return "\n".join(lines)
