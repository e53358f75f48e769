"""``spreadlab reproduce``: the paper's protocol end to end, and its claims beside what we measure.

Five seeds of ``preset=paper`` (the paper's IPPO, 1,500 episodes on mpe2) and five of
``preset=fast``, each an ordinary run directory under one folder; their final evaluations (1,000
greedy episodes) feed the metric table, the first 25 of them the trajectory figure and the first
100 the heatmap, as in the paper. A random policy, scored on the same evaluation episodes, frames
the rewards. The report's first table puts each of the paper's claims beside the measured value;
every measured number is computed here from the run directories, never written in.

Runs that already finished are kept; interrupted ones are resumed, so the command can be rerun.
"""

from __future__ import annotations

import html
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spreadlab.algos.references import RandomConfig, ReferenceTrainer
from spreadlab.analysis.aggregate import moving_average, summarize
from spreadlab.analysis.report import build_report
from spreadlab.analysis.runs import Run, load_run
from spreadlab.compare import mpe2_scores, score_on_mpe2
from spreadlab.config import RunConfig, resolve
from spreadlab.envs.spread import SpreadEnv
from spreadlab.eval.metrics import compute_metrics
from spreadlab.eval.rollout import rollout_episodes
from spreadlab.jobs import Job, run_jobs
from spreadlab.rundir import write_json

PRESETS = ("paper", "fast")
FAST_ENV_STEPS = 5_000_000
"""reproduce's budget for the fast preset: half of ``spreadlab train``'s, so the whole protocol
fits in about half an hour on 2 cores (pass ``--fast-env-steps 10000000`` for the full one)."""


@dataclass(frozen=True)
class Claim:
    """One number the paper states (section and figure given), and how we measure it."""

    name: str
    paper: str
    where: str
    how: str
    """How the measured column is computed (shown under the table)."""


CLAIMS = (
    Claim("success rate", "91% ± 3.5% (5 seeds)", "Table 6, section 5",
          "final greedy evaluation, 1,000 episodes per seed; docs/metrics.md success (final step)"),
    Claim("success rate, scored on mpe2", "91% ± 3.5% (5 seeds)", "Table 6, section 5",
          "the same policies on mpe2 itself (env.backend=pettingzoo), 1,000 greedy episodes per "
          "seed: a run trained on mpe2 is scored there already, a run trained on the batched env "
          "is scored there once more"),
    Claim("final policy entropy (nats)", "0.406 ± 0.025, from 1.58", "Figure 9",
          "training-rollout entropy of the last iteration (first iteration in brackets)"),
    Claim("inter-agent distance", "0.651 ± 0.005", "Figure 7",
          "final greedy evaluation, mean pairwise distance per step"),
    Claim("reward plateau (team return per episode)", "about -110", "Figure 3",
          "training team return (sum over agents and 25 steps), mean of the last 10% of "
          "iterations; a random policy's team return in the last column"),
    Claim("coordination emerges within", "30-40 episodes", "section 5",
          "training episodes (env steps / 25, all parallel envs) until the 20-iteration "
          "moving average of the team return has made half of its total improvement"),
)  # fmt: skip


def plan(
    seeds: int, paper_steps: int | None, fast_steps: int, episodes: int = 1000
) -> list[RunConfig]:
    """The configs of every run, paper seeds first (they are quick)."""
    configs = []
    for preset in PRESETS:
        for seed in range(seeds):
            overrides = [
                f"preset={preset}",
                f"seed={seed}",
                f"train.final_eval_episodes={episodes}",
            ]
            if preset == "paper" and paper_steps is not None:
                overrides.append(f"train.env_steps={paper_steps}")
            if preset == "fast":
                overrides.append(f"train.env_steps={fast_steps}")
            configs.append(resolve({}, overrides))
    return configs


def run_dir(out: Path, cfg: RunConfig) -> Path:
    return out / f"{cfg.preset}-s{cfg.seed}"


def _measured(runs: list[Run], random_team_return: float) -> list[list[str]]:
    """One row per claim: the paper preset's and the fast preset's measured values."""
    by_preset = {p: [r for r in runs if r.preset == p] for p in PRESETS}
    rows = []
    for claim in CLAIMS:
        row = [claim.name, claim.paper]
        for preset in PRESETS:
            row.append(_claim_value(claim.name, by_preset[preset]))
        row.append(f"{random_team_return:.1f}" if claim.name.startswith("reward") else "")
        rows.append(row)
    return rows


def _claim_value(name: str, runs: list[Run]) -> str:
    if not runs:
        return "not run"
    if name == "success rate":
        s = summarize([r.final_eval.get("success", math.nan) for r in runs])
        return f"{100 * s.mean:.1f}% ± {100 * s.std:.1f}%"
    if name == "success rate, scored on mpe2":
        s = summarize([mpe2_scores(r)["success_mpe2"] for r in runs])
        return f"{100 * s.mean:.1f}% ± {100 * s.std:.1f}%"
    if name.startswith("final policy entropy"):
        last = summarize([r.series("loss/entropy")[1][-1] for r in runs])
        first = summarize([r.series("loss/entropy")[1][0] for r in runs])
        return f"{last.mean_std()} (from {first.mean:.3f})"
    if name == "inter-agent distance":
        return summarize(
            [r.final_eval.get("inter_agent_distance", math.nan) for r in runs]
        ).mean_std()
    if name.startswith("reward plateau"):
        values = []
        for run in runs:
            _, team = run.series("train/team_return")
            values.append(float(np.nanmean(team[-max(1, len(team) // 10) :])))
        return summarize(values).mean_std(1)
    if name.startswith("coordination"):
        return summarize([_half_improvement_episodes(r) for r in runs]).mean_std(0) + " episodes"
    raise ValueError(f"no measurement for claim {name!r}")


def _half_improvement_episodes(run: Run) -> float:
    steps, team = run.series("train/team_return")
    if steps.size < 2:
        return math.nan
    smooth = moving_average(team, 20)
    start, end = smooth[0], smooth[-1]
    if not end > start:
        return math.nan  # it never improved
    reached = np.nonzero(smooth >= start + 0.5 * (end - start))[0]
    max_cycles = int(run.config.get("env", {}).get("max_cycles", 25))
    return float(steps[reached[0]] / max_cycles)


def random_team_return(cfg: RunConfig, episodes: int = 1000) -> float:
    """``algo=random``'s mean team return on the evaluation episodes of seed 0."""
    task = cfg.env.task()
    policy = ReferenceTrainer(SpreadEnv(task, 1), RandomConfig(), seed=0).policy(greedy=True)
    recorded = rollout_episodes(policy, task, episodes, seed=0)
    return compute_metrics(recorded).summary()["team_return"]


def claims_html(rows: list[list[str]], seeds: dict[str, int], budgets: dict[str, str]) -> str:
    header = ["claim", "paper says", f"measured: paper preset ({seeds['paper']} seeds, "
              f"{budgets['paper']})", f"measured: fast preset ({seeds['fast']} seeds, "
              f"{budgets['fast']})", "random policy"]  # fmt: skip
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in rows
    )
    notes = "".join(
        f"<li><b>{html.escape(c.name)}</b> ({html.escape(c.where)}): {html.escape(c.how)}</li>"
        for c in CLAIMS
    )
    return (
        "<h2>The paper's claims beside what we measured</h2>"
        '<p class="caption">Env: mpe2 simple_spread_v3 defaults (N = 3, 25-step episodes, '
        "local_ratio 0.5), rewards unscaled; budgets in episodes of 25 env steps. Measured values "
        "are mean ± std over seeds.</p>"
        f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
        f'<ul class="caption">{notes}</ul>'
    )


def reproduce(
    out: Path,
    seeds: int = 5,
    paper_steps: int | None = None,
    fast_steps: int = FAST_ENV_STEPS,
    say: Callable[[str], None] = print,
    episodes: int = 1000,
) -> Path:
    """Train what is missing, then write ``out/report.html`` and ``out/claims.json``.
    ``episodes``: of each final evaluation (and of its mpe2 score); the claims are stated for
    1,000, fewer are for quick checks."""
    configs = plan(seeds, paper_steps, fast_steps, episodes)
    started = time.perf_counter()
    jobs = [Job(f"{c.preset} seed {c.seed}", c.preset, c, run_dir(out, c)) for c in configs]
    run_jobs(jobs, say)
    score_on_mpe2(jobs, say)
    runs = [load_run(run_dir(out, cfg)) for cfg in configs]
    rows = _measured(runs, random_team_return(configs[0]))
    budgets = {p: _budget(next(c for c in configs if c.preset == p)) for p in PRESETS}
    intro = claims_html(rows, {p: seeds for p in PRESETS}, budgets)
    claims = {row[0]: {"paper": row[1], "paper_preset": row[2], "fast_preset": row[3],
                       "random": row[4]} for row in rows}  # fmt: skip
    write_json(out / "claims.json", claims)
    page = build_report(
        [run_dir(out, c) for c in configs],
        out / "report.html",
        title="spreadlab reproduce: the paper's IPPO protocol",
        intro_html=intro,
        say=say,
    )
    say(f"reproduce finished in {(time.perf_counter() - started) / 60:.1f} min")
    for row in rows:
        say(" | ".join(row))
    return page


def _budget(cfg: RunConfig) -> str:
    episodes = cfg.train.env_steps // cfg.env.max_cycles
    return f"{cfg.train.env_steps:,} env steps = {episodes:,} episodes"


__all__ = ["CLAIMS", "reproduce"]
