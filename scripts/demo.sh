#!/usr/bin/env bash
# The README's main command: sets up a numpy-only runtime venv (.venv-run) and runs the main
# job on the embedded default (the shipped open body and example poses). Outputs go to out/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh .venv-run ''
mkdir -p out
.venv-run/bin/gnochi body --pose standing --out out/standing.glb --png out/standing.png
