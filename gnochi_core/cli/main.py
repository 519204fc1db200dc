"""`gnochi` console script: one sub-command per verb (DESIGN.md, "CLI verbs").

Each verb lives in its own module `gnochi_core.cli.<verb>` exposing `add_arguments(parser)` and
`run(args) -> dict`. `--json` prints the returned dict as one JSON object on stdout; logs and
progress go to stderr. User errors (ValueError, FileNotFoundError) print one clear line and
exit 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import sys

# verb -> (module, help)
VERBS: dict[str, tuple[str, str]] = {
    "body": ("body", "pose the body; write a GLB mesh and a PNG picture"),
    "check": ("check", "intersection volume, IoU, min distance, contact of a pair"),
    "resolve": ("resolve", "SDF penalty resolver on a pair"),
    "pairs": ("pairs", "procedural / BVH base pairs: synth, import-bvh, show"),
    "dataset": ("dataset", "build, inspect and show datasets"),
    "train": ("train", "train the pose prior, the cVAE or CapFix"),
    "eval": ("eval", "the paper's Table 1 metrics"),
    "generate": ("generate", "reaction poses for a conditioning pose"),
    "interpolate": ("interpolate", "latent interpolation between two reactions"),
    "bench": ("bench", "performance figures with baselines measured in the same run"),
    "blender": ("blender", "build the Blender extension; headless batch"),
}


def add_json_flag(parser: argparse.ArgumentParser) -> None:
    """`--json` for a nested sub-verb (`gnochi pairs synth ... --json`); keeps the verb's default."""
    parser.add_argument("--json", action="store_true", default=argparse.SUPPRESS,
                        help="print one JSON object on stdout")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="gnochi", description="GNOCHI pose copilot")
    ap.add_argument("-v", "--verbose", action="store_true", help="debug logging on stderr")
    sub = ap.add_subparsers(dest="verb", required=True, metavar="VERB")
    for verb, (mod, help_) in VERBS.items():
        try:
            module = importlib.import_module(f"gnochi_core.cli.{mod}")
        except ModuleNotFoundError as e:  # a verb whose module is not written yet
            if e.name != f"gnochi_core.cli.{mod}":
                raise
            continue
        p = sub.add_parser(verb, help=help_, description=help_)
        p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        module.add_arguments(p)
        p.set_defaults(_module=mod)
    return ap


def _jsonable(o):
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o)}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(message)s",
        stream=sys.stderr,
    )
    module = importlib.import_module(f"gnochi_core.cli.{args._module}")
    try:
        result = module.run(args)
    except (ValueError, FileNotFoundError, FileExistsError) as e:
        print(f"gnochi {args.verb}: error: {e}", file=sys.stderr)
        return 2
    if args.json:
        json.dump(result, sys.stdout, default=_jsonable)
        sys.stdout.write("\n")
    elif getattr(module, "format_text", None):
        print(module.format_text(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
