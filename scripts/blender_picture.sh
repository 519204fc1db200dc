#!/usr/bin/env bash
# Regenerate docs/img/blender_reaction.png (the README's Blender picture) from the headless
# Blender test, with the shipped weights. Needs the [dev] venv (bash scripts/test.sh sets it up).
set -euo pipefail
cd "$(dirname "$0")/.."
GNOCHI_DOCS_PICTURE=1 .venv/bin/python -m pytest -q -p no:cacheprovider tests/blender/test_picture.py
