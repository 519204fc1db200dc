#!/usr/bin/env bash
# The README's test command: sets up .venv with the [dev] extra, runs ruff (lint and format
# check), then the whole suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh .venv '[dev]'
.venv/bin/ruff check .
.venv/bin/ruff format --check .
exec .venv/bin/python -m pytest -q "$@"
