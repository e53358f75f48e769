"""``spreadlab sweep``: a grid of algorithms x seeds x scenarios x settings, from one YAML.

The spec (``SWEEP.yaml``, ``docs/sweeps.md``) becomes a plan of runs ``OUT/<algo>/<scenario>/
<key=value,...>/s<seed>`` and an index ``OUT/sweep.json`` of every run's swept values, which
``spreadlab report OUT --by KEY`` reads; ``spreadlab.jobs`` trains the plan (local processes or
Ray), keeping finished runs and resuming stopped ones.
"""

from __future__ import annotations

import functools
import itertools
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from spreadlab.algos import ALGOS, VARIANTS
from spreadlab.common.files import atomic_write
from spreadlab.config import ConfigError, load_yaml, resolve
from spreadlab.jobs import Job, RayPool, run_jobs

SWEEP_KEYS = ("algos", "seeds", "budget", "scenarios", "grid", "settings")


@dataclass(frozen=True)
class SweepSpec:
    """A grid: algorithms x seeds x scenarios x every combination of the ``grid`` values."""

    algos: tuple[str, ...]
    seeds: tuple[int, ...]
    budget: int | None
    scenarios: dict[str, dict[str, Any]]
    grid: dict[str, tuple[Any, ...]]
    settings: dict[str, Any]


def load_spec(path: str | Path) -> SweepSpec:
    """A SWEEP.yaml, checked: every error is a ConfigError naming the key."""
    data = load_yaml(path)
    unknown = sorted(set(data) - set(SWEEP_KEYS))
    if unknown:
        raise ConfigError(f"{unknown[0]}: unknown sweep key (known: {', '.join(SWEEP_KEYS)})")
    algos = data.get("algos")
    if not isinstance(algos, list) or not algos or not all(isinstance(a, str) for a in algos):
        raise ConfigError("algos: expected a list of algorithm names, e.g. [ippo, mappo]")
    known = [*ALGOS, *VARIANTS]
    for name in algos:
        if name not in known:
            raise ConfigError(f"algos: unknown algorithm {name!r} (known: {', '.join(known)})")
    seeds_value = data.get("seeds", 3)
    if isinstance(seeds_value, bool) or not isinstance(seeds_value, (int, list)):
        raise ConfigError("seeds: expected a count or a list of seeds")
    seeds = list(range(seeds_value)) if isinstance(seeds_value, int) else seeds_value
    if not seeds or not all(
        isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in seeds
    ):
        raise ConfigError(
            f"seeds: expected a count >= 1 or a list of seeds >= 0, got {seeds_value!r}"
        )
    budget = data.get("budget")
    if budget is not None and (
        isinstance(budget, bool) or not isinstance(budget, int) or budget < 1
    ):
        raise ConfigError(f"budget: expected env steps >= 1, got {budget!r}")
    scenarios = data.get("scenarios") or {"default": {}}
    if not isinstance(scenarios, dict) or not all(
        isinstance(v, dict | None) for v in scenarios.values()
    ):
        raise ConfigError("scenarios: expected a mapping of names to env settings")
    scenario_env = {}
    for name, values in scenarios.items():
        scenario_env[str(name)] = {
            (k if str(k).startswith("env.") else f"env.{k}"): v for k, v in (values or {}).items()
        }
    grid = data.get("grid") or {}
    if not isinstance(grid, dict) or not all(isinstance(v, list) and v for v in grid.values()):
        raise ConfigError("grid: expected a mapping of dotted keys to non-empty lists of values")
    settings = data.get("settings") or {}
    if not isinstance(settings, dict):
        raise ConfigError("settings: expected a mapping of dotted keys to values")
    for key in (*grid, *settings):
        if key in ("seed", "algo", "algo.name", "train.env_steps"):
            raise ConfigError(f"{key}: set by the sweep itself (algos, seeds, budget)")
    return SweepSpec(
        tuple(algos),
        tuple(seeds),
        budget,
        scenario_env,
        {str(k): tuple(v) for k, v in grid.items()},
        {str(k): v for k, v in settings.items()},
    )


def _pair(key: str, value: Any) -> str:
    return f"{key}={'none' if value is None else value}"


def plan_sweep(spec: SweepSpec, out: Path) -> tuple[list[Job], list[dict[str, Any]]]:
    """The runs of a sweep and, for each, the values of every swept dimension (``sweep.json``):
    ``OUT/<algo>/<scenario>/<key=value,...>/s<seed>``."""
    keys = list(spec.grid)
    combos = list(itertools.product(*spec.grid.values())) if keys else [()]
    jobs, rows = [], []
    for algo_name in spec.algos:
        algo, extra, _ = VARIANTS.get(algo_name, (algo_name, (), ""))
        for scenario, env in spec.scenarios.items():
            for combo in combos:
                values = dict(zip(keys, combo, strict=True))
                point = ",".join(_pair(k, v) for k, v in values.items())
                for seed in spec.seeds:
                    pairs = [f"algo={algo}", *extra, f"seed={seed}"]
                    if spec.budget is not None:
                        pairs.append(f"train.env_steps={spec.budget}")
                    pairs += [_pair(k, v) for k, v in {**spec.settings, **env, **values}.items()]
                    label = " ".join(x for x in (algo_name, scenario, point) if x)
                    try:
                        cfg = resolve({}, pairs)
                    except ConfigError as err:
                        raise ConfigError(f"{label}: {err}") from None
                    root = out / algo_name / scenario
                    run_dir = (root / point if point else root) / f"s{seed}"
                    jobs.append(Job(f"{label} seed {seed}", label, cfg, run_dir))
                    rows.append({"run_dir": str(run_dir.relative_to(out)), "algo": algo_name,
                                 "scenario": scenario, **values, "seed": seed})  # fmt: skip
    return jobs, rows


BACKENDS = ("local", "ray")


def run_sweep(
    spec: SweepSpec,
    out: Path,
    workers: int | None,
    say: Callable[[str], None],
    backend: str = "local",
    address: str | None = None,
) -> list[str]:
    """Train the sweep into ``out`` (``sweep.json`` first, so a report can read any part),
    ``workers`` runs at once (None: one per CPU) on the ``backend``: ``local`` processes, or
    ``ray`` tasks on a local Ray or the cluster at ``address``. Returns the failures, one line
    each (the other runs went on)."""
    if backend not in BACKENDS:
        raise ConfigError(f"backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
    if address and backend != "ray":
        raise ConfigError("--address joins a Ray cluster: it needs --backend ray")
    jobs, rows = plan_sweep(spec, out)
    body = {"dimensions": ["algo", "scenario", *spec.grid], "runs": rows}

    def write_index() -> None:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write(out / "sweep.json", (json.dumps(body, indent=2) + "\n").encode())

    pool = functools.partial(RayPool, address, say) if backend == "ray" else None
    return run_jobs(jobs, say, workers, keep_going=True, on_start=write_index, pool=pool)
