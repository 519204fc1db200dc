#!/usr/bin/env bash
# The README's main command: sets up a numpy-only runtime venv (.venv-run) and runs the main
# job on the embedded default (the shipped open body and weights): reactions to a shipped
# example pose. Outputs go to out/ (its own folder; earlier demo outputs are replaced).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh .venv-run ''
# CapFix (the shipped variant d) then the exact SDF refine (the default): exact Inter <= 1 cm³,
# contact kept.
.venv-run/bin/gnochi generate --pose "${1:-hug_open}" --samples 8 --seed 0 --out out/demo --overwrite
