"""Bake gnochi_core/assets/open_body_sdf.npz: per-part SDF grids for `collision.sdf.fast` (~1 minute).

    pip install -e '.[train]'        # libigl
    python scripts/bake_part_sdf.py [--body open] [--out PATH] [--spacing 0.005] [--validate]

--validate then checks the result against the exact SDF on random poses and prints the
error figures (see gnochi_core.collision.sdf.validate).
"""

import argparse
import json
import logging
from pathlib import Path

from gnochi_core.body.registry import load_body_data
from gnochi_core.collision.sdf.bake import BakeConfig, bake_part_sdf
from gnochi_core.util.files import atomic_write_npz

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "gnochi_core" / "assets" / "open_body_sdf.npz"

if __name__ == "__main__":
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--body", default="open", help="body spec: open, smpl, or a body file")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--spacing", type=float, default=BakeConfig().spacing, help="grid step (m)")
    ap.add_argument("--margin", type=float, default=BakeConfig().margin, help="box inflation (m)")
    ap.add_argument(
        "--validate", action="store_true", help="check against the exact SDF after baking"
    )
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    body = load_body_data(args.body)
    arrays = bake_part_sdf(body, BakeConfig(spacing=args.spacing, margin=args.margin))
    atomic_write_npz(args.out, **arrays)
    logging.info("wrote %s (%.2f MB)", args.out, args.out.stat().st_size / 1e6)
    if args.validate:
        from gnochi_core.collision.sdf.asset import load_part_sdf
        from gnochi_core.collision.sdf.validate import validate_fast_sdf

        report = validate_fast_sdf(load_part_sdf(args.out), body)
        print(json.dumps(report, indent=1))
