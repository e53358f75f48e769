"""``spreadlab tune ALGO``: the same search for every learner, so that a comparison of
algorithms is not a comparison of how much each was tuned.

Every algorithm gets the same budget: ``configs`` points of its own search space (``SPACES``:
each key's candidate values), the first being ``BASE`` (its defaults before any search chose
them) and the others taken in one fixed random order of the rest (a learner of ``DRAWN_AS``
makes to its own start the changes its lead's draw makes to the lead's), each trained on the same
``seeds`` for the same env steps. Every point names all its keys, so the same command searches
the same points whatever the defaults are now (a search that changed them can be rerun and
resumed as it was). The seeds are not the comparison's (``spreadlab compare`` uses 0..4;
tuning uses 100 and up), so the settings are chosen on seeds the final figures never see. The
chosen point is the one of highest mean final greedy success over the seeds, coverage breaking
ties (a diverged run scores nothing). Each point's runs are ordinary run directories
``OUT/c<k>/s<seed>``, kept when finished and resumed when stopped, and ``OUT/tune.json`` is a
results file (every point's settings and scores, the chosen one, the command, commit, date and
machine) that holds its docs table too (``result_tables``; drawn into ``<!-- table: tune FILE -->``
by ``spreadlab.analysis.tables``).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from spreadlab.algos import ALGOS
from spreadlab.analysis.runs import load_run
from spreadlab.analysis.tables import TEXT, missing, table
from spreadlab.common.provenance import provenance
from spreadlab.compare import DEFAULT_BUDGET as COMPARE_BUDGET
from spreadlab.compare import check_overrides, eval_cadence, run_metrics
from spreadlab.config import ConfigError, resolve
from spreadlab.jobs import Job, run_jobs
from spreadlab.rundir import write_json

_PPO: dict[str, tuple[Any, ...]] = {
    "lr": (3e-4, 1e-3, 2e-3),
    "num_envs": (128, 256, 512),
    "epochs": (5, 10, 15),
    "minibatches": (2, 4, 8),
    "clip": (0.1, 0.2, 0.3),
    "entropy_coef": (0.0, 0.01, 0.03),
    "gae_lambda": (0.9, 0.95, 0.98),
    "hidden": (64, 128),
}
_Q: dict[str, tuple[Any, ...]] = {
    "lr": (2.5e-4, 5e-4, 1e-3),
    "batch_size": (256, 512, 1024),
    "updates_per_iteration": (4, 8, 16),
    "target_tau": (0.001, 0.005, 0.01, 0.05),
    "epsilon_fraction": (0.05, 0.1, 0.3, 0.5),
    "n_step": (1, 3, 5),
    "gamma": (0.95, 0.99),
    "buffer_episodes": (1000, 4000, 10000),
    "hidden": (64, 128),
}
SPACES: dict[str, dict[str, tuple[Any, ...]]] = {
    "ippo": _PPO,
    "mappo": _PPO,
    "iql": _Q,
    "vdn": _Q,
    "qmix": _Q,
    "maddpg": {
        "actor_lr": (1e-4, 5e-4, 1e-3),
        "critic_lr": (5e-4, 1e-3, 3e-3),
        "batch_size": (256, 512, 1024),
        "updates_per_iteration": (4, 8, 16),
        "target_tau": (0.005, 0.01, 0.05),
        "temperature": (0.5, 1.0, 2.0),
        "n_step": (1, 3, 5),
        "gamma": (0.95, 0.99),
        "hidden": (64, 128),
    },
}
"""Each learner's search space: ``algo.*`` keys and their candidate values (learning rates,
batch and replay sizes, update-to-data ratio, target step, exploration, n-step, network width,
PPO's epochs, minibatches, clip and entropy bonus; the off-policy learners' discount too, since
their greedy actions near a landmark differ by little against their TD error, and a shorter
horizon changes that), each holding the algorithm's default and its ``BASE`` value. QMIX's
mixer width stays at its default: a key only QMIX searched would draw it other points than
VDN's and IQL's (``DRAWN_AS``). The draw of points is one fixed order of a space's whole grid:
changing a space (a key or a value) draws other points, so a search begun before cannot be
resumed (its runs are refused, not mixed)."""
BASE: dict[str, dict[str, Any]] = {
    "ippo": {"lr": 1e-3, "num_envs": 256, "epochs": 10, "minibatches": 4, "clip": 0.2,
             "entropy_coef": 0.01, "gae_lambda": 0.95, "hidden": 64},
    "iql": {"lr": 5e-4, "batch_size": 512, "updates_per_iteration": 8, "target_tau": 0.01,
            "epsilon_fraction": 0.3, "n_step": 3, "gamma": 0.99, "buffer_episodes": 4000,
            "hidden": 64},
    "maddpg": {"actor_lr": 5e-4, "critic_lr": 1e-3, "batch_size": 512,
               "updates_per_iteration": 8, "target_tau": 0.01, "temperature": 1.0, "n_step": 3,
               "gamma": 0.99, "hidden": 64},
}  # fmt: skip
BASE["mappo"] = dict(BASE["ippo"])
BASE["vdn"] = dict(BASE["iql"])
BASE["qmix"] = {**BASE["iql"], "target_tau": 0.001}
"""Where each search starts (point ``c0``): the learners' defaults before the searches of
results/tune_ALGO.json, the same ones for PPO and for the Q-learners but QMIX's slower target
step. Kept here, not read from the defaults, which a search may since have changed."""
DRAWN_AS: dict[str, str] = {"mappo": "ippo", "vdn": "iql", "qmix": "iql"}
"""Learners that search the points another one (their lead, of the same space) draws: the same
changes from the lead's starting point, made to their own. QMIX starts from IQL's settings but a
slower target step, so drawing on its own start would try other changes; this way the three
Q-learners try the same schedules, replays and networks, and differ only where their starts do.
Such a learner reaches only what its lead's changes reach (QMIX never a target step of IQL's
start, 0.01), and a change to the lead's space changes its draw too."""
DEFAULT_CONFIGS = 8
DEFAULT_SEEDS = (100,)
"""One selection seed: 8 points x 2M env steps is already 16M env steps per learner, and a second
seed doubles it. One seed can mislead: a point that is best on one seed can be far down on
another (IPPO's search in docs/algorithms.md shows one). More seeds: ``--seeds 100,101``."""
DEFAULT_BUDGET = COMPARE_BUDGET
"""Env steps per run of a point: as many as ``spreadlab compare`` trains its runs for."""
DEFAULT_EPISODES = 500
SAMPLE_SEED = 0
"""The draw of points is fixed: the same command searches the same points (while ``SPACES``
is unchanged)."""


def sample_points(algo: str, count: int, seed: int = SAMPLE_SEED) -> list[dict[str, Any]]:
    """``count`` distinct points of ``algo``'s space, each with every key: ``BASE`` first, then
    points in one fixed random order of the rest (fewer if the draw reaches fewer). A learner of
    ``DRAWN_AS`` gets the changes its lead's draw makes to the lead's start, made to its own
    (skipping any that would repeat a point)."""
    if algo not in SPACES:
        raise ConfigError(f"tune: no search space for {algo!r} (tunable: {', '.join(SPACES)})")
    if count < 1:
        raise ConfigError(f"--configs must be >= 1, got {count}")
    lead = DRAWN_AS.get(algo, algo)
    space, start, own = SPACES[algo], BASE[lead], BASE[algo]
    if SPACES[lead] != space:
        raise ValueError(f"tune: {algo} is drawn as {lead} but their spaces differ")
    base = tuple(start[key] for key in space)
    grid = [p for p in itertools.product(*space.values()) if p != base]
    points = [{key: own[key] for key in space}]
    seen = {tuple(points[0].values())}
    # One fixed order of the whole space: a larger count only adds points after these, so a
    # search can be extended by rerunning with more --configs.
    for i in np.random.default_rng(seed).permutation(len(grid)):
        if len(points) == count:
            break
        point = {
            key: own[key] if v == start[key] else v for key, v in zip(space, grid[i], strict=True)
        }
        if tuple(point.values()) not in seen:
            seen.add(tuple(point.values()))
            points.append(point)
    return points


def plan(
    out: Path,
    algo: str,
    points: list[dict[str, Any]],
    seeds: tuple[int, ...],
    budget: int,
    episodes: int,
    overrides: list[str],
) -> list[Job]:
    """One run per point and seed: ``OUT/c<k>/s<seed>``."""
    check_overrides(overrides, "tune", ("train.final_eval_episodes",))
    if len(set(seeds)) < len(seeds):
        raise ConfigError(f"--seeds: each seed once, got {','.join(map(str, seeds))}")
    jobs = []
    for k, point in enumerate(points):
        settings = [f"algo.{key}={value}" for key, value in point.items()]
        for seed in seeds:
            args = [f"algo={algo}", f"seed={seed}", f"train.env_steps={budget}",
                    f"train.final_eval_episodes={episodes}", *settings, *overrides]  # fmt: skip
            try:
                cfg = eval_cadence(resolve({}, args), overrides)
            except ConfigError as err:
                raise ConfigError(f"tune {algo} point c{k}: {err}") from None
            # One group for every point: the ETA averages over all finished runs.
            jobs.append(Job(f"{algo} c{k} seed {seed}", algo, cfg, out / f"c{k}" / f"s{seed}"))
    return jobs


SCORES = ("success", "coverage", "env_steps_per_s")


def score(run_dir: Path) -> dict[str, float]:
    """A finished run's final greedy success and coverage and its training env steps/s
    (``spreadlab compare``'s ``run_metrics``); NaN for a run that failed or never trained."""
    try:
        run = load_run(run_dir)
    except (OSError, ValueError):
        run = None
    if run is None or run.status.get("status") != "finished":
        return dict.fromkeys(SCORES, math.nan)
    metrics = run_metrics(run)
    return {key: float(metrics[key]) for key in SCORES}


def _mean(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if len(finite) == len(values) and finite else math.nan


def tune(
    out: Path,
    algo: str,
    configs: int = DEFAULT_CONFIGS,
    seeds: tuple[int, ...] = DEFAULT_SEEDS,
    budget: int = DEFAULT_BUDGET,
    episodes: int = DEFAULT_EPISODES,
    overrides: list[str] | None = None,
    workers: int = 1,
    say: Callable[[str], None] = print,
    argv: list[str] | None = None,
) -> dict[str, Any]:
    """Train what is missing, then write and return ``OUT/tune.json``."""
    if budget < 1 or workers < 1 or episodes < 1 or not seeds:
        raise ConfigError("--budget, --jobs, --episodes and --seeds must be >= 1")
    points = sample_points(algo, configs)
    jobs = plan(out, algo, points, seeds, budget, episodes, overrides or [])
    started = time.perf_counter()
    failures = run_jobs(jobs, say, workers, keep_going=True)
    rows: list[dict[str, Any]] = []
    for k, point in enumerate(points):
        scores = [score(out / f"c{k}" / f"s{seed}") for seed in seeds]
        rows.append({
            "point": f"c{k}", "settings": point,
            "success": _mean([s["success"] for s in scores]),
            "coverage": _mean([s["coverage"] for s in scores]),
            "env_steps_per_s": _mean([s["env_steps_per_s"] for s in scores]),
            "per_seed": dict(zip((str(s) for s in seeds), scores, strict=True)),
        })  # fmt: skip
    ranked = [r for r in rows if math.isfinite(r["success"])]
    best = max(ranked, key=lambda r: (r["success"], r["coverage"])) if ranked else None
    result = {
        "algo": algo,
        "space": {key: list(values) for key, values in SPACES[algo].items()},
        "base": dict(BASE[algo]), "drawn_as": DRAWN_AS.get(algo, algo),
        "defaults": {key: getattr(ALGOS[algo].config(), key) for key in SPACES[algo]},
        "configs": configs, "seeds": list(seeds), "budget": budget, "episodes": episodes,
        "overrides": list(overrides or []), "points": rows,
        "chosen": None if best is None else best["point"],
        "chosen_settings": None if best is None else best["settings"],
        "failures": failures,
        **provenance(argv, jobs[0].cfg.env.device),
    }  # fmt: skip
    result["tables"] = result_tables(result)
    write_json(out / "tune.json", result)
    if best is not None:
        gain = best["success"] - rows[0]["success"]
        say(f"tune {algo}: chose {best['point']} (success {best['success']:.3f}, coverage "
            f"{best['coverage']:.3f}; c0 {rows[0]['success']:.3f}, {gain:+.3f}) in "
            f"{(time.perf_counter() - started) / 60:.1f} min")  # fmt: skip
    return result


def result_tables(data: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The docs table of a ``tune.json`` (``spreadlab.analysis.tables``), ``tune``: every
    point's settings (what differs from the search's starting point ``c0``), its mean final
    greedy success and coverage over the selection seeds and its training env steps/s; the
    chosen point in bold, a failed one "failed"."""
    seeds = ", ".join(str(s) for s in data["seeds"])
    base = data.get("base") or {}
    rows = []
    for r in data["points"]:
        changed = {k: v for k, v in r["settings"].items() if base.get(k, object()) != v}
        failed = missing(r["success"])  # diverged: NaN, saved as null
        rows.append({
            "point": f"**{r['point']}**" if r["point"] == data.get("chosen") else r["point"],
            "settings": ", ".join(f"`{k}={v}`" for k, v in changed.items()) or "the starting point",
            **({"success": "failed"} if failed else {key: r[key] for key in SCORES}),
        })  # fmt: skip
    columns = [
        ("point", "point", TEXT),
        ("settings", "settings", TEXT),
        (f"success (seeds {seeds})", "success", "{:.3f}"),
        ("coverage", "coverage", "{:.3f}"),
        ("env steps/s", "env_steps_per_s", "{:,.0f}"),
    ]
    return {"tune": table(columns, rows)}
