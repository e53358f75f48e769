#!/usr/bin/env bash
# The environment of benchmarks/benchmarl_side_by_side.py: spreadlab (with its torchrl and bench
# extras) beside BenchMARL 1.5.2, in .venv-benchmarl. BenchMARL is kept out of .venv because it
# pulls PyPI's torchvision, which does not load beside the CPU torch 2.13.0 build ("operator
# torchvision::nms does not exist"); BenchMARL's training never imports it.
# Usage: bash benchmarks/benchmarl/setup.sh   (then .venv-benchmarl/bin/python benchmarks/...)
set -euo pipefail
cd "$(dirname "$0")/../.."
PYTHON=${PYTHON:-python3.11}
[ -x .venv-benchmarl/bin/python ] || "$PYTHON" -m venv .venv-benchmarl
# spreadlab's pins (torch==2.13.0, torchrl==0.11.1) hold BenchMARL's torchrl>=0.10,<0.12.
.venv-benchmarl/bin/python -m pip install --quiet --disable-pip-version-check \
  -e '.[torchrl,bench]' benchmarl==1.5.2 pytest==9.2.0
.venv-benchmarl/bin/python -c "import benchmarl, spreadlab.envs.benchmarl; print('BenchMARL', benchmarl.__version__, 'ready in .venv-benchmarl')"
