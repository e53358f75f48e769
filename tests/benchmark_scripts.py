"""The benchmark scripts (benchmarks/*.py, not a package) and the others (scripts/*.py) as
modules, for tests of their parts."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
SCRIPTS = BENCHMARKS.parent / "scripts"


def load_benchmark(name: str, folder: Path = BENCHMARKS) -> ModuleType:
    """``benchmarks/<name>.py`` (or ``folder/<name>.py``) as a module (a fresh one at each
    call)."""
    spec = importlib.util.spec_from_file_location(f"{name}_bench", folder / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
