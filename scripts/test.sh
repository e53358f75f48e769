#!/usr/bin/env bash
# Set up (a .venv with the pinned dependencies) and run the checks: ruff, mypy, the default tests.
# Usage: bash scripts/test.sh [pytest args...]      e.g.  bash scripts/test.sh -m slow
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3.11}
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check -e '.[dev]'
# The report test opens the page in headless Chromium (Debian package `chromium`).
if ! command -v chromium >/dev/null && ! command -v chromium-browser >/dev/null; then
  SUDO=$([ "$(id -u)" -eq 0 ] && echo "" || echo "sudo")
  $SUDO apt-get update -qq && $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
fi
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy
# One pytest-xdist worker per core (tests/conftest.py gives each one thread), a test file per
# worker at a time (loadfile), so a module's fixture (the reproduce runs) is built once.
if [ "$#" -eq 0 ]; then set -- -m "not slow" -n auto --dist loadfile; fi
.venv/bin/python -m pytest "$@"
