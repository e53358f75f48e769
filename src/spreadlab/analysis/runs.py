"""A run directory, read back: its config, its metrics rows, its status and its saved episodes.

Reads through ``spreadlab.rundir`` only, so analysis needs neither torch nor any algorithm.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from spreadlab.config import PRESETS, experiment_settings
from spreadlab.envs.config import arena
from spreadlab.eval.metrics import Episodes
from spreadlab.rundir import (
    STEP_KEY,
    RunDirError,
    RunPaths,
    check_episodes,
    load_episodes,
    read_config,
    read_json,
    read_rows,
)

TRANSFER_FILE = re.compile(r"greedy_(\d+)_env\.n_agents=(\d+)\.json")


AnalysisError = RunDirError
"""A run directory that cannot be analysed (reported as one line, exit status 2)."""


@dataclass(frozen=True)
class Run:
    """One run directory. Rows are ``metrics.jsonl`` as written (one per training iteration)."""

    root: Path
    config: dict[str, Any]
    rows: list[dict[str, Any]]
    status: dict[str, Any]
    group: str | None = None
    """A display name for its group of seeds (``spreadlab compare``'s ``ippo-ns``); None: from
    the config."""

    @property
    def seed(self) -> int:
        return int(self.config.get("seed", 0))

    @property
    def algo(self) -> str:
        algo = self.config.get("algo", {})
        return str(algo.get("name", "?")) if isinstance(algo, dict) else str(algo)

    def arena(self, n_agents: int | None = None) -> float:
        """Half-width of the run's spawn square (``SpreadConfig.arena``) with N agents (default:
        the run's own N); 1 for runs saved before worlds could grow."""
        env = self.config.get("env", {})
        n = int(env.get("n_agents", 3)) if n_agents is None else n_agents
        return arena(n, float(env.get("world_size", 1.0)), bool(env.get("scale_world", False)))

    @property
    def preset(self) -> str:
        return str(self.config.get("preset", ""))

    @property
    def name(self) -> str:
        """How a group of seeds is called in figures and tables: ``group`` if set, else
        ``algo (preset)`` for a preset's own algorithm and ``algo`` for another one (whose
        settings the preset does not give)."""
        if self.group is not None:
            return self.group
        if not self.preset:
            return self.algo
        known = self.preset in PRESETS
        own = PRESETS.get(self.preset, {}).get("algo", {}).get("name")
        return f"{self.algo} ({self.preset})" if own == self.algo or not known else self.algo

    @property
    def config_key(self) -> str:
        """The settings that define the experiment (``config.experiment_settings``): runs with
        equal keys are seeds of one experiment (the same on CPU and CUDA, with or without
        progress bars)."""
        return json.dumps(experiment_settings(self.config), sort_keys=True, default=str)

    @property
    def label(self) -> str:
        return f"{self.name} seed {self.seed}"

    @property
    def n_agents(self) -> int:
        return int(self.config.get("env", {}).get("n_agents", 3))

    def series(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        """``(env_steps, values)`` of the rows that hold ``key`` (null values are NaN)."""
        steps, values = [], []
        for row in self.rows:
            if key in row and STEP_KEY in row:
                steps.append(float(row[STEP_KEY]))
                values.append(np.nan if row[key] is None else float(row[key]))
        return np.asarray(steps), np.asarray(values)

    def has(self, key: str) -> bool:
        return any(key in row for row in self.rows)

    @cached_property
    def final_eval(self) -> dict[str, float]:
        """The final greedy evaluation's summary (``eval/final_greedy.json``), or {}."""
        path = RunPaths(self.root).eval / "final_greedy.json"
        if not path.is_file():
            return {}
        return {k: (np.nan if v is None else float(v)) for k, v in read_json(path).items()}

    def transfer_evals(self) -> dict[int, dict[str, float]]:
        """Greedy evaluations at other agent counts (``spreadlab eval RUN env.n_agents=K``, files
        ``eval/greedy_<episodes>_env.n_agents=<K>.json``) and the final one at the run's own N,
        by N; where several exist for one N, the one with the most episodes."""
        found: dict[int, tuple[int, dict[str, float]]] = {}
        if self.final_eval:
            found[self.n_agents] = (int(self.final_eval.get("episodes", 0)), self.final_eval)
        for path in sorted(RunPaths(self.root).eval.glob("greedy_*_env.n_agents=*.json")):
            match = TRANSFER_FILE.fullmatch(path.name)
            if match is None:
                continue
            episodes, n = int(match.group(1)), int(match.group(2))
            if n not in found or episodes > found[n][0]:
                values = read_json(path)
                found[n] = (episodes, {k: np.nan if v is None else float(v)
                                       for k, v in values.items()})  # fmt: skip
        return {n: found[n][1] for n in sorted(found)}

    def episodes(self, name: str = "final_greedy") -> Episodes | None:
        """Saved evaluation episodes ``eval/<name>.npz``, or None when there are none (the final
        evaluation's read once: ``load_run`` checks them against the config)."""
        return self.final_episodes if name == "final_greedy" else self._read_episodes(name)

    @cached_property
    def final_episodes(self) -> Episodes | None:
        return self._read_episodes("final_greedy")

    def _read_episodes(self, name: str) -> Episodes | None:
        path = RunPaths(self.root).eval / f"{name}.npz"
        if not path.is_file():
            return None
        try:
            return load_episodes(path)
        except (OSError, ValueError, KeyError) as err:
            raise AnalysisError(f"{path}: unreadable episode archive ({err})") from None

    @property
    def wall_clock_s(self) -> float:
        """Training time: the sum of the rows' rollout and update times (evaluation excluded)."""
        return float(
            sum(row.get("time/rollout_s", 0.0) + row.get("time/update_s", 0.0) for row in self.rows)
        )

    @property
    def env_steps(self) -> int:
        return int(self.rows[-1][STEP_KEY]) if self.rows and STEP_KEY in self.rows[-1] else 0


def load_run(path: str | Path) -> Run:
    """Read a run directory, or an AnalysisError naming what is missing or broken."""
    paths = RunPaths(Path(path))
    if not paths.is_run():
        raise AnalysisError(f"{path}: not a run directory (no config.yaml)")
    config = read_config(paths)
    for section in ("algo", "env", "train"):
        if section in config and not isinstance(config[section], dict | str):
            raise AnalysisError(f"{paths.config}: {section} must be a mapping")
    if not isinstance(config.get("seed", 0), int):
        raise AnalysisError(f"{paths.config}: seed must be an integer")
    status = read_json(paths.status) if paths.status.is_file() else {}
    run = Run(paths.root, config, read_rows(paths.metrics).rows, status)
    episodes = run.episodes()  # the final evaluation's: what the run trained on
    if episodes is not None:
        check_episodes(paths, config, episodes, "eval/final_greedy.npz")
    return run


def load_runs(paths: list[str | Path]) -> list[Run]:
    if not paths:
        raise AnalysisError("no run directories given")
    return [load_run(p) for p in paths]


def load_sweep(root: str | Path, by: list[str] | None = None) -> list[Run]:
    """The trained runs of a sweep folder (``spreadlab sweep``'s ``sweep.json``), each named by
    its values of the ``by`` dimensions (default: every swept one), so seeds and every
    dimension left out are pooled into one group."""
    folder = Path(root)
    index = read_json(folder / "sweep.json")
    dims = [str(d) for d in index.get("dimensions", [])]
    chosen = by if by else dims
    for key in chosen:
        if key not in dims:
            raise AnalysisError(f"--by {key}: not a dimension of this sweep ({', '.join(dims)})")
    runs = []
    for row in index.get("runs", []):
        path = folder / str(row["run_dir"])
        if not (path / "config.yaml").is_file():
            continue  # not trained (yet)
        name = ", ".join(str(row[k]) if k in ("algo", "scenario") else f"{k}={row[k]}"
                         for k in chosen)  # fmt: skip
        runs.append(replace(load_run(path), group=name))
    if not runs:
        raise AnalysisError(f"{folder}: no trained runs in this sweep yet")
    return runs
