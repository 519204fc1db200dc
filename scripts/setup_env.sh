#!/usr/bin/env bash
# Create (or update) a virtual environment and install gnochi into it, editable.
#   scripts/setup_env.sh VENV [EXTRAS]     e.g. scripts/setup_env.sh .venv '[dev]'
# torch is pinned to 2.13.0 in pyproject.toml: a bare `torch` would pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=${1:?usage: setup_env.sh VENV [EXTRAS]}
extras=${2:-}
py=$(command -v python3.11 || command -v python3)
if [ ! -x "$venv/bin/python" ]; then
  echo "setup: creating $venv with $py" >&2
  "$py" -m venv "$venv"
fi
# setuptools as pyproject.toml's build-system needs it: `gnochi blender build-extension` builds the
# wheel without isolation, with the setuptools of this venv
"$venv/bin/python" -m pip install -q --disable-pip-version-check --upgrade pip 'setuptools>=77' >&2
stamp="$venv/.gnochi-installed$extras"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "setup: installing gnochi$extras into $venv" >&2
  "$venv/bin/python" -m pip install -q --disable-pip-version-check -e ".$extras" >&2
  touch "$stamp"
fi
