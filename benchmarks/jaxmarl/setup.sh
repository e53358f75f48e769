#!/usr/bin/env bash
# The environment of benchmarks/jaxmarl_side_by_side.py's peer: JaxMARL 0.2.0 with the packages its
# baselines import (flax, optax, distrax, hydra, wandb), on JAX's CPU build, in .venv-jaxmarl.
# JAX and JaxMARL are not spreadlab dependencies. JaxMARL's IPPO baseline
# (baselines/IPPO/ippo_ff_mpe.py) ships in neither its wheel nor its sdist: the benchmark imports
# it from a JaxMARL source checkout you name with --jaxmarl-src (git clone
# https://github.com/FLAIROx/JaxMARL).
# Usage: bash benchmarks/jaxmarl/setup.sh   (then python benchmarks/jaxmarl_side_by_side.py ...)
set -euo pipefail
cd "$(dirname "$0")/../.."
PYTHON=${PYTHON:-python3.11}
[ -x .venv-jaxmarl/bin/python ] || "$PYTHON" -m venv .venv-jaxmarl
.venv-jaxmarl/bin/python -m pip install --quiet --disable-pip-version-check \
  jax==0.10.2 jaxlib==0.10.2 'jaxmarl[algs]==0.2.0' flax==0.12.8 optax==0.2.9 distrax==0.1.9 \
  chex==0.1.92 hydra-core==1.3.8 omegaconf==2.3.1 wandb==0.32.0 numpy==2.4.6
.venv-jaxmarl/bin/python -c "import jax, jaxmarl; print('JAX', jax.__version__, 'JaxMARL', jaxmarl.__version__, 'ready in .venv-jaxmarl')"
