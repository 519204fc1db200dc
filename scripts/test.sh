#!/usr/bin/env bash
# The README's test command: sets up .venv with the [dev] extra, then runs the whole suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh .venv '[dev]'
exec .venv/bin/python -m pytest -q "$@"
