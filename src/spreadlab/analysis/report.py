"""``spreadlab report``: one page for one or more run directories, readable offline.

The page holds the configuration and env settings, the budget in env steps and wall-clock, every
figure (interactive; PNGs beside it under ``figures/``), and the final-evaluation metrics
aggregated over seeds (mean ± std and IQM with a bootstrap 95% CI). ``plotly.min.js`` is written
once beside the page; nothing is fetched from a network. Every text that comes from a config, a
run name or a path is HTML-escaped.
"""

from __future__ import annotations

import html
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import yaml

from spreadlab.analysis import plots
from spreadlab.analysis.aggregate import BOOTSTRAP_RESAMPLES, summarize
from spreadlab.analysis.figure import FigureSpec, save, to_plotly, write_plotly_bundle
from spreadlab.analysis.runs import Run, load_runs
from spreadlab.common.files import atomic_write
from spreadlab.eval.metrics import DELTA

TABLE_METRICS = (
    ("success", "success (final step)"),
    ("success_any", "success at any step"),
    ("coverage", "coverage"),
    ("occupied", "occupied (no uniqueness)"),
    ("agent_return", "agent return"),
    ("team_return", "team return"),
    ("collisions", "collisions per episode"),
    ("inter_agent_distance", "inter-agent distance"),
    ("entropy", "policy entropy (nats)"),
    ("time_to_success", "time to success (steps)"),
    ("deliveries", "deliveries per episode"),
    ("time_per_delivery", "steps from spawn to delivery"),
)
"""Rows of the metrics table: metric names (docs/metrics.md) and how the page calls them."""

STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
pre { background: #f6f6f6; padding: 0.8em; overflow-x: auto; font-size: 0.85em; }
.caption { color: #555; font-size: 0.9em; margin-top: 0; }
.figure { margin: 2em 0; }
"""


def metrics_table(groups: dict[str, list[Run]]) -> tuple[list[str], list[list[str]]]:
    """Header and rows (already formatted) of the final-evaluation table, one column pair per
    group: mean ± std and IQM [95% CI] over its seeds."""
    header = ["metric"]
    for name, members in groups.items():
        done = [r for r in members if r.final_eval]
        # A group pooled over other settings (a sweep's --by) repeats seeds: count runs then.
        unit = "seeds" if len({r.seed for r in done}) == len(done) else "runs"
        header += [f"{name}: mean ± std ({len(done)} {unit})", f"{name}: IQM [95% CI]"]
    rows = []
    for key, label in TABLE_METRICS:
        row = [label]
        present = False
        for members in groups.values():
            values = [r.final_eval.get(key, math.nan) for r in members if r.final_eval]
            stats = summarize(values)
            present |= stats.n > 0
            digits = 2 if key in ("agent_return", "team_return", "collisions") else 3
            # A metric with no value for some seeds (time to success where none succeeded)
            # says over how many it is taken.
            fewer = f" (n = {stats.n})" if 0 < stats.n < len(values) else ""
            row += [stats.mean_std(digits) + fewer, stats.iqm_ci(digits) + fewer]
        if present:
            rows.append(row)
    return header, rows


def html_table(header: list[str], rows: list[list[str]]) -> str:
    """An HTML table of plain-text cells (escaped here); every report page's tables."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(cell)}</td>" for cell in row) + "</tr>" for row in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _runs_table(runs: list[Run]) -> str:
    header = ["run", "directory", "status", "env steps", "training wall-clock (s)",
              "final episodes"]  # fmt: skip
    rows = [
        [
            run.label,
            str(run.root),
            str(run.status.get("status", "unknown")),
            f"{run.env_steps:,}",
            f"{run.wall_clock_s:,.0f}",
            _count(run.final_eval.get("episodes", math.nan)) if run.final_eval else "none",
        ]
        for run in runs
    ]
    return html_table(header, rows)


def _count(value: float) -> str:
    return f"{int(value):,}" if math.isfinite(value) else "?"


def _settings(groups: dict[str, list[Run]]) -> str:
    parts = []
    for name, members in groups.items():
        config = dict(members[0].config)
        config.pop("seed", None)
        env = config.get("env", {})
        budget = config.get("train", {}).get("env_steps", "?")
        seeds = ", ".join(str(r.seed) for r in members)
        landmarks = env.get("n_landmarks") or env.get("n_agents", "?")
        summary = (
            f"N = {env.get('n_agents', '?')} agents, {landmarks}"
            f" landmarks, {env.get('max_cycles', '?')}-step episodes, local_ratio "
            f"{env.get('local_ratio', '?')}, backend {env.get('backend', '?')}; budget "
            f"{budget:,} env steps; seeds {seeds}"
            if isinstance(budget, int)
            else f"seeds {seeds}"
        )
        text = yaml.safe_dump(config, sort_keys=False)
        parts.append(
            f"<h3>{html.escape(name)}</h3><p>{html.escape(summary)}</p>"
            f"<details><summary>resolved config</summary><pre>{html.escape(text)}</pre></details>"
        )
    return "".join(parts)


def _figure_html(spec: FigureSpec, figure: Any, index: int) -> str:
    div = figure.to_html(full_html=False, include_plotlyjs=False, div_id=f"fig{index}")
    return (
        f'<div class="figure" id="{html.escape(spec.name)}"><h3>{html.escape(spec.title)}</h3>'
        f'<p class="caption">{html.escape(spec.caption)}</p>{div}'
        f'<p class="caption">PNG: <a href="figures/{html.escape(spec.name)}.png">'
        f"figures/{html.escape(spec.name)}.png</a></p></div>"
    )


def build_report(
    run_dirs: Sequence[str | Path],
    out: Path,
    title: str = "spreadlab report",
    intro_html: str = "",
    say: Callable[[str], None] | None = None,
    runs: list[Run] | None = None,
    extra: Sequence[FigureSpec] = (),
) -> Path:
    """Write ``out`` (the page), ``plotly.min.js`` and ``figures/`` beside it; returns ``out``.

    ``intro_html`` (trusted markup from our own code, e.g. reproduce's claims table) goes first.
    ``runs``: the runs already loaded (with their group names), instead of ``run_dirs``.
    ``extra``: figures of something other than the runs (e.g. a scaling benchmark's), drawn first.
    """
    runs = runs if runs is not None else load_runs(list(run_dirs))
    groups = plots.by_group(runs)
    specs = [*extra, *plots.all_figures(runs)]
    out.parent.mkdir(parents=True, exist_ok=True)
    figures_dir = out.parent / "figures"
    figures = []
    for spec in specs:
        if say:
            say(f"figure {spec.name}")
        figures.append(to_plotly(spec))  # once: for its own page and for the report
        save(spec, figures_dir, figure=figures[-1])
    write_plotly_bundle(out.parent)
    header, rows = metrics_table(groups)
    body = [
        f"<h1>{html.escape(title)}</h1>",
        intro_html,
        "<h2>Final evaluation, aggregated over seeds</h2>",
        '<p class="caption">Greedy policy, the final evaluation episodes of each run '
        f"(eval/final_greedy.json); metrics as in docs/metrics.md, delta {DELTA:g}. Returns are "
        "sums of the env's per-agent rewards, unscaled (agent return = team return / N); a "
        "random policy scores about -27 per agent at N = 3, 25 steps, local_ratio 0.5. IQM: "
        "mean of the middle 50% of seeds; CI: percentile bootstrap of the IQM, "
        f"{BOOTSTRAP_RESAMPLES:,} resamples.</p>",
        html_table(header, rows),
        "<h2>Runs</h2>",
        '<p class="caption">Wall-clock counts rollouts and updates (evaluation excluded).</p>',
        _runs_table(runs),
        "<h2>Settings</h2>",
        _settings(groups),
        "<h2>Figures</h2>",
        "".join(
            _figure_html(spec, figure, i)
            for i, (spec, figure) in enumerate(zip(specs, figures, strict=True))
        ),
    ]
    page = (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{html.escape(title)}</title><style>{STYLE}</style>"
        '<script src="plotly.min.js"></script></head><body>' + "\n".join(body) + "</body></html>\n"
    )
    atomic_write(out, page.encode())
    return out
