"""Re-bake gnochi_core/assets/open_body.npz from the `anny` package.

    pip install -e '.[bake]'
    ANNY_CACHE_DIR=~/.cache/anny python scripts/bake_open_body.py

Anny's first model build takes about a minute and is cached in ANNY_CACHE_DIR.
"""

import argparse
import logging
from pathlib import Path

from gnochi_core.body.bake import bake_open_body
from gnochi_core.collision.capsules import fit_capsules

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "gnochi_core" / "assets" / "open_body.npz"

if __name__ == "__main__":
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    data = bake_open_body()
    data = data.with_capsules(fit_capsules(data))
    data.to_npz(args.out)
    logging.info("wrote %s (%d vertices, %d faces)", args.out, data.num_vertices, len(data.faces))
