#!/usr/bin/env bash
# Set up (a .venv with the pinned dependencies) and run the main job: train preset=taught (DAgger
# from the scripted oracle, then PPO; docs/teachers.md) into a run directory under runs/, with
# live progress and a 1,000-episode evaluation at the end.
# Usage: bash scripts/run.sh [spreadlab train args...]    e.g.  bash scripts/run.sh seed=1
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3.11}
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check -e .
exec .venv/bin/spreadlab train preset=taught "$@"
