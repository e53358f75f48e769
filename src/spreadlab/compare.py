"""``spreadlab compare``: every algorithm on the same env, budget, seeds and evaluation.

Each (algorithm, seed) is an ordinary run directory ``OUT/<algo>/s<seed>`` trained with the same
env settings and the same ``train.env_steps`` (references train nothing), evaluated at the end on
the same 1,000 greedy episodes per seed (evaluation episodes depend on the seed only), and
evaluated every ~``eval_every_steps`` env steps on the way for the learning curves and the
time to reach a success level. The table aggregates the final evaluations over seeds (mean ± std,
IQM with a bootstrap 95% CI); ``OUT/compare.json`` holds it as
``{algo: {metric: {"mean", "std", "iqm", "ci_low", "ci_high", "n"}}}`` and ``OUT/report.html`` has
it beside every figure. Runs that finished are kept and interrupted ones resumed, so the command
can be rerun; a folder holding runs of other settings is refused.
"""

from __future__ import annotations

import dataclasses
import html
import itertools
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from spreadlab.algos import ALGOS, VARIANTS
from spreadlab.analysis import tables
from spreadlab.analysis.aggregate import Stats, probability_of_improvement, summarize
from spreadlab.analysis.report import build_report, html_table
from spreadlab.analysis.runs import Run, load_run
from spreadlab.common.errors import first_line
from spreadlab.common.provenance import provenance
from spreadlab.config import ConfigError, RunConfig, resolve
from spreadlab.jobs import Job, run_jobs
from spreadlab.rundir import write_json
from spreadlab.training import RunError, eval_path, evaluate_run

MPE2 = "env.backend=pettingzoo"
REFERENCES = ("scripted", "random")
"""Algorithms that train nothing (no budget, no learning curve)."""
DEFAULT_ALGOS = ("ippo", "mappo", "qmix", "vdn", "iql", "maddpg", "scripted", "random")
DEFAULT_BUDGET = 2_000_000
"""Env steps per learning run: as many as each point of ``spreadlab tune``'s searches trained
for (``tune.DEFAULT_BUDGET`` is this), so the defaults are compared at the budget they were
chosen at."""
EVAL_EVERY_STEPS = 100_000
THRESHOLDS = (0.8, 0.9)
FINAL_METRICS = (
    "success",
    "success_any",
    "coverage",
    "agent_return",
    "team_return",
    "collisions",
    "inter_agent_distance",
    "entropy",
    "time_to_success",
    "failure/far",
    "failure/contention",
    "failure/indecision",
)
"""From each run's final evaluation (docs/metrics.md names; ``failure/*``: the share of the failed
episodes in each class, which says why a learner falls short)."""
TRAINING_METRICS = (
    "env_steps_to_0.8",
    "seconds_to_0.8",
    "env_steps_to_0.9",
    "seconds_to_0.9",
    "env_steps_per_s",
    "train_minutes",
    "critic_loss",
)
"""From each run's training log: env steps and training seconds (rollouts and updates) until a
greedy evaluation first reached the success level (over the seeds that reached it), and training
throughput."""
CRITIC_LOSSES = ("loss/td", "loss/critic", "loss/value")
"""The value-learning loss each learner logs: the Q-learners' TD loss, MADDPG's critic loss,
PPO's value loss, each a mean squared error of its own targets: its trend says whether the
values settle or diverge; its size depends on the reward scale and discount (``gamma``,
``normalize_rewards``), so levels compare only between runs of the same such settings."""
MPE2_METRICS = ("success_mpe2", "coverage_mpe2")
"""The same policy's greedy success and coverage on mpe2 itself (``env.backend=pettingzoo``, the
same number of episodes), beside its batched-env scores: the check that the fast env taught
nothing the reference env would not. NaN where mpe2 cannot run the env (a torch-only scenario)."""
COLUMNS = (
    ("success", "success", 3),
    ("success_mpe2", "success on mpe2", 3),
    ("success_any", "success (any step)", 3),
    ("coverage", "coverage", 3),
    ("coverage_mpe2", "coverage on mpe2", 3),
    ("agent_return", "agent return", 2),
    ("team_return", "team return", 2),
    ("collisions", "collisions", 2),
    ("inter_agent_distance", "inter-agent distance", 3),
    ("entropy", "entropy (nats)", 3),
    ("time_to_success", "time to success (steps)", 1),
    ("failure/far", "failed: far", 2),
    ("failure/contention", "failed: contention", 2),
    ("failure/indecision", "failed: indecision", 2),
    ("env_steps_to_0.8", "env steps to 0.8", 0),
    ("seconds_to_0.8", "seconds to 0.8", 0),
    ("env_steps_to_0.9", "env steps to 0.9", 0),
    ("seconds_to_0.9", "seconds to 0.9", 0),
    ("env_steps_per_s", "training env steps/s", 0),
    ("train_minutes", "training minutes", 1),
    ("critic_loss", "critic/TD loss, last 10%", 2),
)
DOCS_COLUMNS = (
    ("success", "success"),
    ("success_mpe2", "success on mpe2"),
    ("coverage", "coverage"),
    ("agent_return", "agent return"),
    ("env_steps_to_0.8", "env steps to 0.8"),
    ("seconds_to_0.8", "s to 0.8"),
    ("env_steps_per_s", "train env steps/s"),
    ("train_minutes", "train min"),
)
"""The ``compare`` docs table: a subset of ``COLUMNS`` (their digits), with shorter headers."""
DOCS_DETAIL_COLUMNS = (
    ("success_any", "success (any step)"),
    ("coverage_mpe2", "coverage on mpe2"),
    ("collisions", "collisions"),
    ("failure/far", "failed: far"),
    ("failure/contention", "failed: contention"),
    ("failure/indecision", "failed: indecision"),
    ("critic_loss", "critic/TD loss, last 10%"),
)
"""The ``compare-detail`` docs table: other readings of success, and why episodes fail."""


def parse_algos(text: str) -> list[str]:
    """``"ippo,qmix"`` -> names, each a registered algorithm or a ``VARIANTS`` name."""
    names = [part.strip() for part in text.split(",") if part.strip()]
    known = [*ALGOS, *VARIANTS]
    if not names:
        raise ConfigError(
            f"--algos: expected names separated by commas (known: {', '.join(known)})"
        )
    for name in names:
        if name not in known:
            raise ConfigError(f"--algos: unknown algorithm {name!r} (known: {', '.join(known)})")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ConfigError(f"--algos: {repeated[0]} is listed twice")
    return names


def plan(out: Path, algos: list[str], seeds: int, budget: int, overrides: list[str]) -> list[Job]:
    """The runs: every algorithm x seeds 0..seeds-1, with the same env and budget."""
    check_overrides(overrides, "compare")
    jobs = []
    for name in algos:
        algo, extra, _ = VARIANTS.get(name, (name, (), ""))
        for seed in range(seeds):
            args = [f"algo={algo}", *extra, f"seed={seed}", f"train.env_steps={budget}"]
            cfg = eval_cadence(resolve({}, [*args, *overrides]), overrides)
            jobs.append(Job(f"{name} seed {seed}", name, cfg, out / name / f"s{seed}"))
    return jobs


def check_overrides(overrides: list[str], command: str, own: tuple[str, ...] = ()) -> None:
    """``compare`` and ``tune`` take env.*, train.* and log.* settings, the same for every run;
    the budget and seeds are their own options (and the ``own`` keys a command sets itself)."""
    for pair in overrides:
        key = pair.partition("=")[0].strip()
        if key in own:
            raise ConfigError(f"{key}: set by {command} itself (its options)")
        if not key.startswith(("env.", "train.", "log.")) or key == "train.env_steps":
            raise ConfigError(
                f"{key}: {command} takes env.*, train.* and log.* settings (the same for every "
                "run); the budget is --budget and seeds are --seeds"
            )


def eval_cadence(cfg: RunConfig, overrides: list[str]) -> RunConfig:
    """A greedy evaluation about every ``EVAL_EVERY_STEPS`` env steps (for the learning curves
    and the time to a success level), unless ``overrides`` set ``train.eval_every``."""
    if any(o.partition("=")[0].strip() == "train.eval_every" for o in overrides):
        return cfg
    every = max(1, round(EVAL_EVERY_STEPS / steps_per_iteration(cfg)))
    return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, eval_every=every))


def steps_per_iteration(cfg: RunConfig) -> int:
    rollout = getattr(cfg.algo, "rollout_steps", cfg.env.max_cycles)
    return int(cfg.algo.num_envs * rollout)


def reached(run: Run, level: float) -> tuple[float, float]:
    """Env steps and training seconds until a greedy evaluation first scored ``level``; NaN
    when none did."""
    seconds = 0.0
    for row in run.rows:
        seconds += row.get("time/rollout_s", 0.0) + row.get("time/update_s", 0.0)
        value = row.get("eval/success")
        if value is not None and value >= level:
            return float(row.get("train/env_steps", 0)), seconds
    return math.nan, math.nan


def critic_loss(run: Run, share: float = 0.1) -> float:
    """The mean value-learning loss (``CRITIC_LOSSES``) over the last ``share`` of the training
    rows that log one: where it ended (a diverging learner's grows without bound); NaN if none."""
    values = [v for row in run.rows for k in CRITIC_LOSSES if (v := row.get(k)) is not None]
    if not values:
        return math.nan
    tail = values[-max(1, math.ceil(share * len(values))) :]
    return float(sum(tail) / len(tail))


CURVE_PARTS = 5
"""The results file's learning curve: each learning run's greedy evaluations during training
averaged over each fifth of the budget, then over seeds; a last fifth above the one before says
the learner still climbs at the end of its budget."""


def curve_bounds(budget: int, parts: int = CURVE_PARTS) -> list[tuple[int, int]]:
    """The env-step ranges ``(low, high]`` of the ``parts`` equal shares of ``budget``."""
    edges = [round(budget * i / parts) for i in range(parts + 1)]
    return list(itertools.pairwise(edges))


def curve(run: Run, budget: int, parts: int = CURVE_PARTS) -> list[float]:
    """The mean greedy success (``eval/success``) of the evaluations whose env steps fall in
    each share of ``curve_bounds`` (one past the budget, as a last iteration can end, counts in
    the last); NaN for a share with none."""
    highs = [high for _, high in curve_bounds(budget, parts)]
    steps, values = run.series("eval/success")
    measured = np.isfinite(values)
    share = np.minimum(np.searchsorted(highs, steps[measured], side="left"), parts - 1)
    values = values[measured]
    return [float(values[share == i].mean()) if np.any(share == i) else math.nan
            for i in range(parts)]  # fmt: skip


def curves(groups: dict[str, list[Run]], budget: int) -> dict[str, Any]:
    """``{"bounds": curve_bounds, "algos": {algo: [Stats of each share over seeds]},
    "last_change": {algo: Stats over seeds of (last share - the one before)}}``, for the
    algorithms that trained and evaluated on the way (not the references, which train nothing
    and are evaluated at step 0)."""
    bounds = curve_bounds(budget)
    algos, change = {}, {}
    for name, runs in groups.items():
        per_seed = [curve(run, budget) for run in runs]
        trained = any(run.env_steps for run in runs)
        if not trained or not any(math.isfinite(v) for values in per_seed for v in values):
            continue
        algos[name] = [summarize([c[i] for c in per_seed]).as_dict() for i in range(len(bounds))]
        change[name] = summarize([c[-1] - c[-2] for c in per_seed]).as_dict()
    return {"bounds": [list(b) for b in bounds], "algos": algos, "last_change": change}


def run_metrics(run: Run) -> dict[str, float]:
    """Every table metric of one run."""
    out = {k: run.final_eval.get(k, math.nan) for k in FINAL_METRICS}
    for level in THRESHOLDS:
        steps, seconds = reached(run, level)
        out[f"env_steps_to_{level:g}"], out[f"seconds_to_{level:g}"] = steps, seconds
    clock = run.wall_clock_s
    out["env_steps_per_s"] = run.env_steps / clock if run.env_steps and clock > 0 else math.nan
    out["train_minutes"] = clock / 60 if run.env_steps and clock > 0 else math.nan
    out["critic_loss"] = critic_loss(run)
    out.update(mpe2_scores(run))
    return out


def mpe2_scores(run: Run) -> dict[str, float]:
    """``success_mpe2`` and ``coverage_mpe2`` of a run: its final evaluation if it trained on
    mpe2, else what ``score_on_mpe2`` wrote (NaN before that, or where mpe2 cannot run it)."""
    if run.config.get("env", {}).get("backend") == "pettingzoo":
        scored = run.final_eval
    else:
        path = _mpe2_path(run.root, run.config)
        scored = json.loads(path.read_text()) if path.is_file() else {}
    return {key: scored.get(key.removesuffix("_mpe2"), math.nan) for key in MPE2_METRICS}


def _mpe2_path(run_dir: Path, config: dict[str, Any]) -> Path:
    episodes = int(config.get("train", {}).get("final_eval_episodes", 1000))
    return eval_path(run_dir, episodes, True, [MPE2])


def score_on_mpe2(jobs: list[Job], say: Callable[[str], None]) -> None:
    """Evaluate every finished run trained on the batched env on mpe2 too, once (kept on disk
    as ``eval/greedy_<episodes>_env.backend=pettingzoo.json``). A run mpe2 cannot play (a
    torch-only scenario) or whose evaluation fails is said in one line and left out (NaN): the
    finished comparison is never lost to it."""
    from spreadlab.envs.pettingzoo import check_reference_supports

    for job in jobs:
        cfg = job.cfg
        if cfg.env.backend != "torch" or _mpe2_path(job.run_dir, cfg.to_dict()).is_file():
            continue
        try:
            check_reference_supports(cfg.env.task())
            say(f"scoring {job.run_dir} on mpe2 ({cfg.train.final_eval_episodes:,} episodes)")
            evaluate_run(job.run_dir, cfg.train.final_eval_episodes, True, [MPE2])
        except (RunError, ValueError, RuntimeError, MemoryError) as err:
            say(f"{job.run_dir}: not scored on mpe2 ({first_line(err)})")


def table(
    groups: dict[str, list[Run]], per_run: dict[str, list[dict[str, float]]] | None = None
) -> dict[str, dict[str, Stats]]:
    """``{algo: {metric: Stats over seeds}}``; a metric no seed has (entropy of a Q-learner,
    the time to a level no seed reached) is NaN with n = 0. ``per_run``: each group's
    ``run_metrics``, when the caller has them already."""
    per_run = per_run or {name: [run_metrics(r) for r in runs] for name, runs in groups.items()}
    return {
        name: {
            k: summarize([m[k] for m in per_run[name]])
            for k in (*FINAL_METRICS, *MPE2_METRICS, *TRAINING_METRICS)
        }
        for name in groups
    }


def as_json(stats: dict[str, dict[str, Stats]]) -> dict[str, Any]:
    return {
        algo: {metric: s.as_dict() for metric, s in metrics.items()}
        for algo, metrics in stats.items()
    }


def _cell(s: Stats, digits: int, seeds: int) -> str:
    if s.n == 0:
        return "n/a"
    text = f"{s.mean:,.{digits}f} ± {s.std:,.{digits}f}"
    return text + (f" ({s.n}/{seeds})" if s.n < seeds else "")


def table_rows(stats: dict[str, dict[str, Stats]], seeds: dict[str, int]) -> list[list[str]]:
    return [
        [algo, *(_cell(metrics[key], digits, seeds[algo]) for key, _, digits in COLUMNS)]
        for algo, metrics in stats.items()
    ]


def caption(jobs: list[Job], budget: int, seeds: int, workers: int) -> str:
    """The table's caption, from the settings the runs actually used."""
    cfg = jobs[0].cfg
    env = cfg.env
    landmarks = env.n_landmarks or env.n_agents
    every = sorted({j.cfg.train.eval_every * steps_per_iteration(j.cfg) for j in jobs
                    if j.cfg.algo_name not in REFERENCES})  # fmt: skip
    cadence = f"every {every[0]:,}-{every[-1]:,} env steps" if every else "at the end"
    together = (
        f"; runs trained {workers} at a time, so seconds are per process, not of the machine alone"
        if workers > 1
        else ""
    )
    return (
        f"simple_spread (batched torch env, mpe2 dynamics): N = {env.n_agents} agents, "
        f"{landmarks} landmarks, {env.max_cycles}-step episodes, local_ratio {env.local_ratio}; "
        f"rewards unscaled (agent return = team return / N, per episode). Budget {budget:,} env "
        f"steps per learning run (references train nothing); seeds 0-{seeds - 1}; the final "
        f"evaluation is {cfg.train.final_eval_episodes:,} greedy episodes per seed, the same "
        "episodes for every algorithm. Mean ± std over seeds; (k/n): over the k seeds that have "
        f"the value. Time to a success level: the first greedy evaluation ({cadence}, "
        f"{cfg.train.eval_episodes:,} episodes) that reached it; seconds count rollouts and "
        f"updates, evaluation excluded{together}."
    )


def table_html(rows: list[list[str]], text: str, iqm_rows: list[list[str]]) -> str:
    header = ["algorithm", *(label for _, label, _ in COLUMNS)]

    return (
        "<h2>Comparison</h2>"
        f'<p class="caption">{html.escape(text)}</p>{html_table(header, rows)}'
        "<h3>IQM [bootstrap 95% CI] over seeds</h3>" + html_table(header, iqm_rows)
    )


def _iqm_rows(stats: dict[str, dict[str, Stats]]) -> list[list[str]]:
    return [
        [algo, *(metrics[key].iqm_ci(digits) for key, _, digits in COLUMNS)]
        for algo, metrics in stats.items()
    ]


IMPROVEMENT_METRICS = ("success", "coverage", "agent_return")


def improvement(per_run: dict[str, list[dict[str, float]]]) -> dict[str, Any]:
    """P(reference > algorithm) over seeds for each other algorithm and each of
    ``IMPROVEMENT_METRICS``, from each group's ``run_metrics``, the reference being IPPO when
    compared (else the first algorithm): ``{"reference": name, "rows": {algo: {metric: {"p",
    "ci_low", ...}}}}``."""
    names = list(per_run)
    reference = "ippo" if "ippo" in per_run else names[0]
    rows = {
        name: {
            metric: probability_of_improvement(
                [m[metric] for m in per_run[reference]], [m[metric] for m in per_run[name]]
            )
            for metric in IMPROVEMENT_METRICS
        }
        for name in names
        if name != reference
    }
    return {"reference": reference, "rows": rows}


def improvement_html(better: dict[str, Any]) -> str:
    if not better["rows"]:
        return ""
    ref = better["reference"]
    header = ["algorithm", *(f"P({ref} > algorithm): {m}" for m in IMPROVEMENT_METRICS)]

    def cell(p: dict[str, float]) -> str:
        if not math.isfinite(p["p"]):
            return "n/a"
        if not math.isfinite(p["ci_low"]):
            return f"{p['p']:.2f}"  # one seed on a side: no interval
        return f"{p['p']:.2f} [{p['ci_low']:.2f}, {p['ci_high']:.2f}]"

    rows = [[name, *(cell(row[m]) for m in IMPROVEMENT_METRICS)]
            for name, row in better["rows"].items()]  # fmt: skip
    return (
        "<h3>Probability of improvement over seeds [bootstrap 95% CI]</h3>"
        f'<p class="caption">The chance that a seed of {html.escape(ref)} scores above a seed '
        "of the algorithm (ties count one half; Agarwal et al. 2021).</p>"
        + html_table(header, rows)
    )


def curve_html(spec: dict[str, Any]) -> str:
    header = [head for head, _, _ in spec["columns"]]
    rows = [[tables.cell(row.get(key), fmt) for _, key, fmt in spec["columns"]]
            for row in spec["rows"]]  # fmt: skip
    return (
        "<h3>Greedy success during training, by fifth of the budget</h3>"
        '<p class="caption">Mean ± std over seeds of each run\'s mean greedy evaluation in each '
        "fifth; the last column: its last fifth minus the one before (above 0: still "
        "climbing).</p>" + html_table(header, rows)
    )


def compare(
    out: Path,
    algos: list[str],
    seeds: int = 5,
    budget: int = DEFAULT_BUDGET,
    overrides: list[str] | None = None,
    workers: int = 1,
    say: Callable[[str], None] = print,
    argv: list[str] | None = None,
) -> tuple[dict[str, Any], Path]:
    """Train what is missing, then write ``OUT/compare.json`` (the table), ``OUT/results.json``
    (the table, the probabilities of improvement, the learning curves by fifth of the budget
    (``curves``), the docs tables drawn from them,
    ``result_tables``, and where they come from: command, commit, date, machine) and
    ``OUT/report.html``."""
    if seeds < 1 or budget < 1 or workers < 1:
        raise ConfigError(f"seeds, budget and jobs must be >= 1, got {seeds}, {budget}, {workers}")
    jobs = plan(out, algos, seeds, budget, overrides or [])
    started = time.perf_counter()
    run_jobs(jobs, say, workers)
    score_on_mpe2(jobs, say)
    groups: dict[str, list[Run]] = {}
    for job in jobs:
        groups.setdefault(job.group, []).append(
            dataclasses.replace(load_run(job.run_dir), group=job.group)
        )
    per_run = {name: [run_metrics(r) for r in runs] for name, runs in groups.items()}
    stats = table(groups, per_run)
    result = as_json(stats)
    write_json(out / "compare.json", result)
    counts = {name: len(runs) for name, runs in groups.items()}
    text = caption(jobs, budget, seeds, workers)
    better = improvement(per_run)
    results = {
        "algos": algos, "seeds": seeds, "budget": budget, "overrides": list(overrides or []),
        "jobs": workers, "caption": text, "table": result, "improvement": better,
        "curve": curves(groups, budget), "invocation_s": time.perf_counter() - started,
        **provenance(argv, jobs[0].cfg.env.device),
    }  # fmt: skip
    results["tables"] = result_tables(results)
    write_json(out / "results.json", results)
    intro = table_html(table_rows(stats, counts), text, _iqm_rows(stats)) + improvement_html(better)
    if "compare-curve" in results["tables"]:
        intro += curve_html(results["tables"]["compare-curve"])
    page = build_report(
        [],
        out / "report.html",
        title="spreadlab compare",
        intro_html=intro,
        say=say,
        runs=[r for runs in groups.values() for r in runs],
    )
    say(f"compare finished in {(time.perf_counter() - started) / 60:.1f} min")
    return result, page


def result_tables(data: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The docs tables of a ``results.json`` (``spreadlab.analysis.tables``): ``compare``, mean
    ± std over seeds of ``DOCS_COLUMNS`` and the success IQM with its bootstrap 95% CI;
    ``compare-detail``, ``DOCS_DETAIL_COLUMNS``; where more than one algorithm was compared,
    ``compare-improvement``, P(reference > algorithm) per metric with its CI; and where the file
    has learning curves, ``compare-curve`` (``curve_table``)."""
    digits = {key: d for key, _, d in COLUMNS}
    seeds = int(data["seeds"])
    algos = data["table"]

    def spread(columns: tuple[tuple[str, str], ...]) -> tuple[list[Any], list[dict[str, Any]]]:
        """``columns`` of mean ± std cells, and each algorithm's row of them."""
        heads = [(label, key, _spread_format(digits[key])) for key, label in columns]
        rows = [{"algo": algo, **{key: _spread(metrics.get(key), seeds) for key, _ in columns}}
                for algo, metrics in algos.items()]  # fmt: skip
        return [("algo", "algo", tables.TEXT), *heads], rows

    heads, rows = spread(DOCS_COLUMNS)
    for row, metrics in zip(rows, algos.values(), strict=True):
        row["iqm"] = _interval(metrics["success"], "iqm", 3)
    iqm = ("success IQM [95% CI]", "iqm", "{iqm:.3f} [{ci_low:.3f}, {ci_high:.3f}]")
    out = {
        "compare": tables.table([*heads, iqm], rows),
        "compare-detail": tables.table(*spread(DOCS_DETAIL_COLUMNS)),
    }
    better = data["improvement"]
    if better["rows"]:
        ref = better["reference"]
        names = list(next(iter(better["rows"].values())))
        p = "{p:.2f} [{ci_low:.2f}, {ci_high:.2f}]"
        out["compare-improvement"] = tables.table(
            [("algorithm", "algo", tables.TEXT), *((f"P({ref} > it): {m}", m, p) for m in names)],
            [{"algo": algo, **{m: _interval(ps[m], "p", 2) for m in names}}
             for algo, ps in better["rows"].items()],
        )  # fmt: skip
    if data.get("curve", {}).get("algos"):  # results files of before the curve have none
        out["compare-curve"] = curve_table(data["curve"], seeds)
    return out


def curve_table(found: dict[str, Any], seeds: int) -> dict[str, Any]:
    """The ``compare-curve`` docs table: mean ± std over seeds of each share's greedy success
    during training, and of the last share's change from the one before."""
    shares = [f"success {_steps(low)}-{_steps(high)}" for low, high in found["bounds"]]
    fmt = _spread_format(3)
    heads = [("algo", "algo", tables.TEXT), *((h, f"s{i}", fmt) for i, h in enumerate(shares))]
    heads.append(("last share - the one before", "change", "{mean:+.3f} ± {std:.3f}{over}"))
    rows = [{"algo": algo, **{f"s{i}": _spread(s, seeds) for i, s in enumerate(values)},
             "change": _spread(found["last_change"][algo], seeds)}
            for algo, values in found["algos"].items()]  # fmt: skip
    return tables.table(heads, rows)


def _steps(n: int) -> str:
    """Env steps in short: 2M, 1.2M, 400k, 950."""
    if n >= 1_000_000:
        return f"{n / 1_000_000:g}M"
    if n >= 1_000:
        return f"{n / 1_000:g}k"
    return f"{n}"


def _spread_format(digits: int) -> str:
    return f"{{mean:,.{digits}f}} ± {{std:,.{digits}f}}{{over}}"


def _spread(stats: dict[str, Any] | None, seeds: int) -> dict[str, Any] | str:
    """A mean ± std cell: the mean and std, and ``over`` " (k/n)" where only k of the n seeds
    have the value; "n/a" where none has it."""
    if not stats or not stats.get("n"):
        return "n/a"
    n = int(stats["n"])
    return {"mean": stats["mean"], "std": stats["std"],
            "over": f" ({n}/{seeds})" if n < seeds else ""}  # fmt: skip


def _interval(value: dict[str, Any], center: str, digits: int) -> dict[str, Any] | str:
    """An interval cell, ``center [ci_low, ci_high]``: ``value`` itself where it has all three,
    the center alone where it has no interval (one seed on a side), "n/a" without a center."""
    if tables.missing(value.get(center)):
        return "n/a"
    if tables.missing(value.get("ci_low")) or tables.missing(value.get("ci_high")):
        return f"{value[center]:.{digits}f}"
    return {key: value[key] for key in (center, "ci_low", "ci_high")}


def summary_lines(result: dict[str, Any]) -> list[str]:
    """A plain-text table for the terminal: success and agent return per algorithm."""
    lines = []
    for algo, metrics in result.items():
        s, r = metrics["success"], metrics["agent_return"]
        lines.append(f"{algo:<12} success {_pm(s, 3)}   agent return {_pm(r, 2)}")
    return lines


def _pm(stats: dict[str, float], digits: int) -> str:
    mean, std = stats["mean"], stats["std"]
    if not np.isfinite(mean):
        return "n/a"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"
