"""Settings for the whole suite."""

from __future__ import annotations

import os

import torch

if os.environ.get("PYTEST_XDIST_WORKER"):
    # The suite runs in one pytest-xdist worker per core (scripts/test.sh): each worker, and the
    # spreadlab processes its tests start, use one thread instead of all cores each.
    torch.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
