"""``spreadlab reproduce``: the paper's protocol end to end, and its claims beside what we measure.

Five seeds of ``preset=paper`` (the paper's IPPO, 1,500 episodes on mpe2), five of the same
preset on the batched env for 100x that budget (the same algorithm: is it the budget or the
algorithm that fails?) and five of ``preset=fast``, each an ordinary run directory under one
folder; their final evaluations (1,000 greedy episodes, and once more on mpe2 for runs trained on
the batched env) feed the metric table, the first 25 of them the trajectory figure and the first
100 the heatmap, as in the paper. A random policy, scored on the same evaluation episodes, frames
the rewards. The report's first table puts each of the paper's claims beside the measured value,
read the ways a reader might (success at the last step or at any step, coverage; team, per-agent
or N-times team return); every measured number is computed here from the run directories, never
written in.

Runs that already finished are kept; interrupted ones are resumed, so the command can be rerun.
"""

from __future__ import annotations

import html
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spreadlab.algos.references import RandomConfig, ReferenceTrainer
from spreadlab.analysis.aggregate import moving_average, summarize
from spreadlab.analysis.report import build_report, html_table
from spreadlab.analysis.runs import Run, load_run
from spreadlab.analysis.tables import TEXT, table
from spreadlab.common.provenance import provenance
from spreadlab.compare import mpe2_scores, score_on_mpe2
from spreadlab.config import ConfigError, RunConfig, resolve
from spreadlab.envs.spread import SpreadEnv
from spreadlab.eval.metrics import compute_metrics
from spreadlab.eval.rollout import rollout_episodes
from spreadlab.jobs import Job, run_jobs
from spreadlab.rundir import write_json

FAST_ENV_STEPS = 5_000_000
"""reproduce's budget for the fast preset: half of ``spreadlab train``'s (the paper and fast
columns took 38.7 min on 2 cores at 5 seeds; the paper-long column, 5 x 3.75M env steps with one
env, takes hours more; pass ``--fast-env-steps 10000000`` for the fast preset's full budget)."""
LONG_PAPER_FACTOR = 100
"""The paper's own IPPO is also trained for this many times its budget on the batched env (the
same algorithm and settings), so the table shows whether the budget or the algorithm fails."""


@dataclass(frozen=True)
class Arm:
    """One column of measured values: a preset, with settings of its own, over the seeds."""

    name: str
    """Run directories ``OUT/<name>-s<seed>``."""
    key: str
    """Its column in claims.json."""
    label: str
    settings: tuple[str, ...]


ARMS = (
    Arm("paper", "paper_preset", "paper preset", ("preset=paper",)),
    Arm("paper-long", "paper_preset_long", "paper preset on the batched env, longer",
        ("preset=paper", "env.backend=torch")),
    Arm("fast", "fast_preset", "fast preset", ("preset=fast",)),
)  # fmt: skip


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
    Claim("success rate, any step", "91% ± 3.5% (5 seeds)", "Table 6, section 5",
          "another reading of the claim: the share of evaluation episodes in which every "
          "landmark was covered at some step (docs/metrics.md success_any)"),
    Claim("coverage", "91% ± 3.5% (5 seeds)", "Table 6, section 5",
          "another reading: the mean share of landmarks covered at the final step"),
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
    Claim("reward plateau, per agent", "about -110", "Figure 3",
          "another reading: the training agent return (team return / N), as the same window"),
    Claim("reward plateau, N x team return", "about -110", "Figure 3",
          "another reading: the team return times N, the scale of a log that sums every "
          "agent's copy of a shared team reward"),
    Claim("coordination emerges within", "30-40 episodes", "section 5",
          "training episodes (env steps / 25, all parallel envs) until the 20-iteration "
          "moving average of the team return has made half of its total improvement"),
)  # fmt: skip


def plan(
    seeds: int,
    paper_steps: int | None,
    fast_steps: int,
    episodes: int = 1000,
    long_paper_steps: int | None = None,
    long_paper_seeds: int | None = None,
) -> list[tuple[Arm, RunConfig]]:
    """The configs of every run, paper seeds first (they are quick). ``long_paper_steps``: the
    budget of the paper preset on the batched env (default ``LONG_PAPER_FACTOR`` x the paper
    preset's; 0 leaves that column out); ``long_paper_seeds``: that column's seeds (default
    ``seeds``; its one-env runs are the longest by far)."""
    if long_paper_seeds is not None and not 1 <= long_paper_seeds <= seeds:
        raise ConfigError(
            f"--long-paper-seeds must be 1..--seeds ({seeds}), got {long_paper_seeds}"
        )
    if long_paper_seeds is not None and long_paper_steps == 0:
        raise ConfigError("--long-paper-seeds: the paper-long column is left out (steps 0)")
    configs = []
    for arm in ARMS:
        count = long_paper_seeds if arm.name == "paper-long" and long_paper_seeds else seeds
        for seed in range(count):
            overrides = [*arm.settings, f"seed={seed}", f"train.final_eval_episodes={episodes}"]
            if arm.name == "paper" and paper_steps is not None:
                overrides.append(f"train.env_steps={paper_steps}")
            if arm.name == "paper-long":
                if long_paper_steps == 0:
                    continue
                if long_paper_steps is None:
                    base = paper_steps or resolve({}, ["preset=paper"]).train.env_steps
                    long_paper_steps = LONG_PAPER_FACTOR * base
                overrides.append(f"train.env_steps={long_paper_steps}")
            if arm.name == "fast":
                overrides.append(f"train.env_steps={fast_steps}")
            configs.append((arm, resolve({}, overrides)))
    return configs


def run_dir(out: Path, arm: Arm, cfg: RunConfig) -> Path:
    return out / f"{arm.name}-s{cfg.seed}"


def _measured(
    runs: dict[Arm, list[Run]], random_team_return: float, n_agents: int
) -> list[list[str]]:
    """One row per claim: each arm's measured value, then the random policy's (rewards)."""
    rows = []
    for claim in CLAIMS:
        row = [claim.name, claim.paper]
        for arm_runs in runs.values():
            row.append(_claim_value(claim.name, arm_runs))
        random = ""
        if claim.name == "reward plateau, per agent":
            random = f"{random_team_return / n_agents:.1f}"
        elif claim.name == "reward plateau, N x team return":
            random = f"{random_team_return * n_agents:.1f}"
        elif claim.name.startswith("reward"):
            random = f"{random_team_return:.1f}"
        rows.append([*row, random])
    return rows


def _claim_value(name: str, runs: list[Run]) -> str:
    if not runs:
        return "not run"
    if name == "success rate":
        s = summarize([r.final_eval.get("success", math.nan) for r in runs])
        return f"{100 * s.mean:.1f}% ± {100 * s.std:.1f}%"
    if name in ("success rate, any step", "coverage"):
        key = "success_any" if name.endswith("any step") else "coverage"
        s = summarize([r.final_eval.get(key, math.nan) for r in runs])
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
            plateau = float(np.nanmean(team[-max(1, len(team) // 10) :]))
            n = int(run.config.get("env", {}).get("n_agents", 3))
            if name.endswith("per agent"):
                plateau /= n
            elif name.endswith("N x team return"):
                plateau *= n
            values.append(plateau)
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


def claims_html(rows: list[list[str]], columns: list[str]) -> str:
    header = ["claim", "paper says", *(f"measured: {c}" for c in columns), "random policy"]
    notes = "".join(
        f"<li><b>{html.escape(c.name)}</b> ({html.escape(c.where)}): {html.escape(c.how)}</li>"
        for c in CLAIMS
    )
    return (
        "<h2>The paper's claims beside what we measured</h2>"
        '<p class="caption">Env: mpe2 simple_spread_v3 defaults (N = 3, 25-step episodes, '
        "local_ratio 0.5), rewards unscaled; budgets in episodes of 25 env steps. Measured values "
        "are mean ± std over seeds.</p>"
        + html_table(header, rows)
        + f'<ul class="caption">{notes}</ul>'
    )


def reproduce(
    out: Path,
    seeds: int = 5,
    paper_steps: int | None = None,
    fast_steps: int = FAST_ENV_STEPS,
    say: Callable[[str], None] = print,
    episodes: int = 1000,
    long_paper_steps: int | None = None,
    argv: list[str] | None = None,
    workers: int = 1,
    long_paper_seeds: int | None = None,
) -> Path:
    """Train what is missing, then write ``out/report.html``, ``out/claims.json`` and
    ``out/results.json`` (the claims with the command, commit, date and machine).
    ``episodes``: of each final evaluation (and of its mpe2 score); the claims are stated for
    1,000, fewer are for quick checks. ``long_paper_steps``: see ``plan``. ``argv``: the command
    as typed, for the results file (default: this process's). ``workers``: runs trained at
    once."""
    planned = plan(seeds, paper_steps, fast_steps, episodes, long_paper_steps, long_paper_seeds)
    started = time.perf_counter()
    jobs = [Job(f"{arm.name} seed {c.seed}", arm.name, c, run_dir(out, arm, c))
            for arm, c in planned]  # fmt: skip
    run_jobs(jobs, say, workers)
    score_on_mpe2(jobs, say)
    arms = list(dict.fromkeys(arm for arm, _ in planned))
    runs = {arm: [load_run(run_dir(out, a, c)) for a, c in planned if a == arm] for arm in arms}
    first = planned[0][1]
    rows = _measured(runs, random_team_return(first), first.env.n_agents)
    columns = [f"{arm.label} ({len(runs[arm])} seeds, "
               f"{_budget(next(c for a, c in planned if a == arm))})" for arm in arms]  # fmt: skip
    intro = claims_html(rows, columns)
    keys = [arm.key for arm in arms]
    claims = {row[0]: {"paper": row[1], **dict(zip(keys, row[2:-1], strict=True)),
                       "random": row[-1]} for row in rows}  # fmt: skip
    write_json(out / "claims.json", claims)
    results = {
        "claims": claims, "columns": dict(zip(keys, columns, strict=True)), "seeds": seeds,
        "episodes": episodes, "jobs": workers, "long_paper_seeds": long_paper_seeds or seeds,
        "invocation_s": time.perf_counter() - started,
        **provenance(argv, first.env.device),
    }  # fmt: skip
    results["tables"] = result_tables(results)
    write_json(out / "results.json", results)
    page = build_report(
        [run_dir(out, arm, c) for arm, c in planned],
        out / "report.html",
        title="spreadlab reproduce: the paper's IPPO protocol",
        intro_html=intro,
        say=say,
    )
    say(f"reproduce finished in {(time.perf_counter() - started) / 60:.1f} min")
    for row in rows:
        say(" | ".join(row))
    return page


def result_tables(data: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The docs table of a ``results.json`` (``spreadlab.analysis.tables``), ``reproduce``:
    each claim, the paper's figure, each arm's measurement and the random policy's, the cells
    as ``_measured`` wrote them."""
    columns = [
        ("claim", "claim", TEXT),
        ("paper says", "paper", TEXT),
        *((label, key, TEXT) for key, label in data["columns"].items()),
        ("random policy", "random", TEXT),
    ]
    rows = [{"claim": claim, **cells} for claim, cells in data["claims"].items()]
    return {"reproduce": table(columns, rows)}


def _budget(cfg: RunConfig) -> str:
    episodes = cfg.train.env_steps // cfg.env.max_cycles
    return f"{cfg.train.env_steps:,} env steps = {episodes:,} episodes"


__all__ = ["CLAIMS", "reproduce"]
