#!/usr/bin/env bash
# Set up (a .venv with the pinned dependencies) and run the main job. Until training lands, the
# main job is the environment benchmark: mpe2 vs our backends vs VMAS (when installed), one run.
# Usage: bash scripts/run.sh [spreadlab bench env args...]     e.g.  bash scripts/run.sh --agents 3
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3.11}
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check -e .
exec .venv/bin/spreadlab bench env "$@"
