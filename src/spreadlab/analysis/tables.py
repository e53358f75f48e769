"""Tables in README.md and docs/ generated from the results files the measuring commands wrote.

A generated table sits between two comment lines in a Markdown file::

    <!-- table: scaling-targets results/scaling_targets.json -->
    ...written by this module, never by hand...
    <!-- /table -->

``python scripts/tables.py`` rewrites every such region from its results file (a JSON object with
the figures and ``command``, ``commit``, ``date``, ``machine``), and ``--check`` lists the regions
that differ from what their files give (a test runs it over the repository, so a table edited by
hand, or a results file changed without its table, fails the suite). Each table opens with the
line naming the command, commit, date and machine that measured it.
"""

from __future__ import annotations

import json
import re
import statistics
from collections.abc import Callable
from pathlib import Path
from typing import Any

from spreadlab.common.errors import UserError

REGION = re.compile(
    r"^<!-- table: (?P<name>\S+) (?P<source>\S+) -->\n(?P<body>.*?)^<!-- /table -->$",
    re.MULTILINE | re.DOTALL,
)
DOCS = ("README.md", "docs/*.md")
"""Where regions are looked for, relative to the repository root."""


def source_line(data: dict[str, Any], source: str) -> str:
    """Which command, commit, date and machine gave a results file's figures."""
    machine = data.get("machine") or {}
    where = ", ".join(
        part
        for part in (
            f"{machine['cpus']} CPU cores" if "cpus" in machine else "",
            str(machine["cpu_model"]) if machine.get("cpu_model") else "",
            f"torch {machine['torch']}" if "torch" in machine else "",
            f"device {machine['device']}" if "device" in machine else "",
        )
        if part
    )
    commit = short(data.get("commit")) or "unknown"
    date = str(data.get("date") or "unknown")[:10]
    return (
        f"From `{source}`, written by `{data.get('command', '?')}` at commit {commit} on {date}"
        + (f" ({where})." if where else ".")
    )


def short(commit: str | None) -> str:
    """A commit as 7 hex digits, keeping the ``+dirty`` mark of an uncommitted tree."""
    if not commit:
        return ""
    sha, plus, rest = str(commit).partition("+")
    return sha[:7] + plus + rest


def _pair(success: float, coverage: float) -> str:
    return f"{success:.3f} / {coverage:.3f}"


def scaling_targets(data: dict[str, Any]) -> list[str]:
    """The learning targets of ``benchmarks/scaling.py --cases``: one row per case, with the
    commit it was trained at (a case trained by an earlier invocation keeps its own)."""
    lines = [
        "| case | trained at | env steps | training | limit | env steps/s | peak RSS "
        "| success / coverage | scripted | scripted, same view | random |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in data.get("learning", []):
        rss = "-" if r.get("peak_rss_mb") is None else f"{r['peak_rss_mb']:,.0f} MB"
        commit = short(r.get("commit")) or "-"
        lines.append(
            f"| {r['label']} | {commit} | {r['env_steps']:,} | {r['train_s'] / 60:.1f} min | "
            f"{r['limit_s'] / 60:.0f} min | {r['steps_per_s']:,.0f} | {rss} | "
            f"{_pair(r['success'], r['coverage'])} | "
            f"{_pair(r['scripted_success'], r['scripted_coverage'])} | {_seen(r)} | "
            f"{_pair(r['random_success'], r['random_coverage'])} |"
        )
    return lines


METHODS = ("PPO alone", "DAgger", "imitation + PPO")
"""How a learning case trains (``learning_method``), in the order tables and figures list them."""


def learning_method(row: dict[str, Any]) -> str:
    """A ``scaling.json`` learning case's method, from its command line: ``algo=imitate``, or
    imitation steps that take the whole budget, is DAgger alone; imitation steps (or
    ``preset=taught``) are imitation then PPO; the rest PPO."""
    args = row.get("args", [])
    values = dict(a.split("=", 1) for a in args if "=" in a)
    imitation, budget = values.get("algo.imitation_steps"), values.get("train.env_steps")
    if "algo=imitate" in args or (imitation is not None and imitation == budget):
        return METHODS[1]
    if "preset=taught" in args or imitation is not None:
        return METHODS[2]
    return METHODS[0]


def learning_world(row: dict[str, Any]) -> str:
    """A learning case's world: "moving targets" (``env.landmark_speed``) or "static targets"."""
    moving = any(a.startswith("env.landmark_speed=") for a in row.get("args", []))
    return "moving targets" if moving else "static targets"


def scaling_methods(data: dict[str, Any]) -> list[str]:
    """The learning cases side by side, one row per world and N: each method's success /
    coverage (where several cases were measured, the best of those that kept to their
    wall-clock limit), the scripted oracle with the full view and with the students' views,
    random."""
    groups: dict[tuple[str, int, bool], list[dict[str, Any]]] = {}
    for r in data.get("learning", []):
        key = (learning_world(r), r["n_agents"], bool(r.get("scale_world")))
        groups.setdefault(key, []).append(r)
    lines = [
        "| world | N | " + " | ".join(METHODS) + " | scripted, full view | scripted, same view "
        "| random |",
        "|---|---:|" + "---:|" * (len(METHODS) + 3),
    ]
    order = sorted(groups, key=lambda g: (g[0] != "static targets", g[1]))  # static first, by N
    for world, n, grown in order:
        rows = groups[(world, n, grown)]
        by_method: dict[str, dict[str, Any]] = {}  # the best case of each method here
        for r in sorted(rows, key=_in_time, reverse=True):  # cases within their limit first
            best = by_method.get(learning_method(r))
            if best is None or (_in_time(r) == _in_time(best) and r["success"] > best["success"]):
                by_method[learning_method(r)] = r
        cells = [
            _pair(by_method[m]["success"], by_method[m]["coverage"]) if m in by_method else "-"
            for m in METHODS
        ]
        seen = "; ".join(dict.fromkeys(_seen(r) for r in rows if _seen(r) != "-")) or "-"
        first = rows[0]
        where = world + (", scale_world" if grown else "")
        lines.append(
            f"| {where} | {n} | " + " | ".join(cells) + " | "
            f"{_pair(first['scripted_success'], first['scripted_coverage'])} | {seen} | "
            f"{_pair(first['random_success'], first['random_coverage'])} |"
        )
    return lines


def _in_time(row: dict[str, Any]) -> bool:
    """Whether a learning case trained within its wall-clock limit (unknown: yes)."""
    return row.get("train_s", 0.0) <= row.get("limit_s", float("inf"))


def scaling_stages(data: dict[str, Any]) -> list[str]:
    """Each learning case's training evaluations, stage by stage (greedy coverage on the
    training checks' episodes): at the stage's first and last evaluation, and its best."""
    lines = [
        "| case | N | evaluated from - to (env steps) | coverage: first | best | last |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r in data.get("learning", []):
        for st in r.get("stages", []):
            lines.append(
                f"| {r['label']} | {st['n_agents']} | {st['first_steps']:,} - "
                f"{st['last_steps']:,} | {st['first']:.3f} | {st['best']:.3f} | {st['last']:.3f} |"
            )
    return lines


def scaling_failures(data: dict[str, Any]) -> list[str]:
    """How each learning case's failed final evaluation episodes failed (docs/metrics.md
    failure classes: shares of the failed episodes)."""
    lines = [
        "| case | success | far | contention | indecision |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in data.get("learning", []):
        f = r.get("failures")
        if f:
            lines.append(
                f"| {r['label']} | {r['success']:.3f} | {f.get('far', 0.0):.2f} | "
                f"{f.get('contention', 0.0):.2f} | {f.get('indecision', 0.0):.2f} |"
            )
    return lines


def scaling_zero_shot(data: dict[str, Any]) -> list[str]:
    """One curriculum policy scored at every N of ``--zero-shot-agents`` (grown worlds)."""
    lines = [
        "| N (scale_world) | policy | success / coverage | scripted | scripted, same view "
        "| random |",
        "|---:|---|---:|---:|---:|---:|",
    ]
    for r in data.get("zero_shot", []):
        lines.append(
            f"| {r['n_agents']} | {r['policy']} | {_pair(r['success'], r['coverage'])} | "
            f"{_pair(r['scripted_success'], r['scripted_coverage'])} | {_seen(r)} | "
            f"{_pair(r['random_success'], r['random_coverage'])} |"
        )
    return lines


def _seen(r: dict[str, Any]) -> str:
    """The scripted oracle with the row's view, or "-" (a full view, or measured before it)."""
    if "scripted_view_success" not in r:
        return "-"
    return f"{_pair(r['scripted_view_success'], r['scripted_view_coverage'])} ({r['view']})"


def scaling_networks(data: dict[str, Any]) -> list[str]:
    """ms per PPO minibatch and the activation MB autograd keeps, per N, net and view."""
    rows = data.get("networks", [])
    columns = list(dict.fromkeys((r["net"], r["view"]) for r in rows))
    label = {"mlp": "MLP", "attention": "attention"}
    lines = [
        "| N | " + " | ".join(f"{label.get(n, n)}, {v}" for n, v in columns) + " |",
        "|---:|" + "---:|" * len(columns),
    ]
    cells = {(r["n_agents"], r["net"], r["view"]): r for r in rows}
    for n in sorted({r["n_agents"] for r in rows}):
        out = []
        for net, view in columns:
            r = cells.get((n, net, view))
            out.append(
                "-" if r is None else f"{r['step_s'] * 1000:,.0f} ms, {r['saved_mb']:,.0f} MB"
            )
        lines.append(f"| {n} | " + " | ".join(out) + " |")
    return lines


def matched_in_view(data: dict[str, Any]) -> list[str]:
    """``benchmarks/matched_in_view.py``: the share of agent-steps whose landmark in the
    least-total-distance matching is outside the agent's k nearest, per N and policy."""
    lines = [
        "| N (scale_world) | played by | outside the k nearest: first step | middle | last "
        "| episode mean | mean rank of the matched landmark |",
        "|---:|---|---:|---:|---:|---:|---:|",
    ]
    for r in data["matched"]:
        lines.append(
            f"| {r['n_agents']} | {r['policy']} (k = {r['k']}) | {r['outside_first']:.3f} | "
            f"{r['outside_middle']:.3f} | {r['outside_last']:.3f} | {r['outside_mean']:.3f} | "
            f"{r['mean_rank']:.2f} |"
        )
    return lines


# The docs' subset of spreadlab.compare.COLUMNS (same keys and digits; not imported, so that
# this module and scripts/tables.py stay free of torch).
COMPARE_COLUMNS = (
    ("success", "success", 3),
    ("success_mpe2", "success on mpe2", 3),
    ("coverage", "coverage", 3),
    ("agent_return", "agent return", 2),
    ("env_steps_to_0.8", "env steps to 0.8", 0),
    ("seconds_to_0.8", "s to 0.8", 0),
    ("env_steps_per_s", "train env steps/s", 0),
    ("train_minutes", "train min", 1),
)


def _mean_std(s: dict[str, Any] | None, digits: int, seeds: int) -> str:
    """A ``spreadlab compare`` cell: mean ± std over the seeds that have the value."""
    if not s or not s.get("n"):
        return "n/a"
    text = f"{s['mean']:,.{digits}f} ± {s['std']:,.{digits}f}"
    return text + (f" ({int(s['n'])}/{seeds})" if s["n"] < seeds else "")


def _interval(center: float | None, low: float | None, high: float | None, digits: int) -> str:
    """``center [low, high]``; the center alone where there is no interval (one seed)."""
    if center is None:
        return "n/a"
    if low is None or high is None:
        return f"{center:.{digits}f}"
    return f"{center:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def compare_table(data: dict[str, Any]) -> list[str]:
    """``spreadlab compare``'s table (its ``results.json``): mean ± std over seeds per metric,
    and the success IQM with its bootstrap 95% CI."""
    lines = [
        "| algo | " + " | ".join(label for _, label, _ in COMPARE_COLUMNS)
        + " | success IQM [95% CI] |",
        "|---|" + "---:|" * (len(COMPARE_COLUMNS) + 1),
    ]  # fmt: skip
    for algo, metrics in data["table"].items():
        cells = [_mean_std(metrics.get(k), d, data["seeds"]) for k, _, d in COMPARE_COLUMNS]
        s = metrics["success"]
        cells.append(_interval(s.get("iqm"), s.get("ci_low"), s.get("ci_high"), 3))
        lines.append(f"| {algo} | " + " | ".join(cells) + " |")
    return lines


COMPARE_DETAIL_COLUMNS = (
    ("success_any", "success (any step)", 3),
    ("coverage_mpe2", "coverage on mpe2", 3),
    ("collisions", "collisions", 2),
    ("failure/far", "failed: far", 2),
    ("failure/contention", "failed: contention", 2),
    ("failure/indecision", "failed: indecision", 2),
    ("critic_loss", "critic/TD loss, last 10%", 2),
)
"""The second docs table of a comparison: other readings of success, and why episodes fail
(each a ``spreadlab compare`` column, tested)."""


def compare_detail(data: dict[str, Any]) -> list[str]:
    """Mean ± std over seeds of ``COMPARE_DETAIL_COLUMNS``."""
    lines = [
        "| algo | " + " | ".join(label for _, label, _ in COMPARE_DETAIL_COLUMNS) + " |",
        "|---|" + "---:|" * len(COMPARE_DETAIL_COLUMNS),
    ]
    for algo, metrics in data["table"].items():
        cells = [_mean_std(metrics.get(k), d, data["seeds"]) for k, _, d in COMPARE_DETAIL_COLUMNS]
        lines.append(f"| {algo} | " + " | ".join(cells) + " |")
    return lines


def compare_improvement(data: dict[str, Any]) -> list[str]:
    """P(reference > algorithm) over seeds, per metric, with bootstrap 95% CIs."""
    better = data["improvement"]
    if not better["rows"]:
        raise ValueError("one algorithm only: nothing to compare it with")
    metrics = list(next(iter(better["rows"].values())))
    ref = better["reference"]
    lines = [
        "| algorithm | " + " | ".join(f"P({ref} > it): {m}" for m in metrics) + " |",
        "|---|" + "---:|" * len(metrics),
    ]
    for algo, row in better["rows"].items():
        cells = [_interval(row[m]["p"], row[m]["ci_low"], row[m]["ci_high"], 2) for m in metrics]
        lines.append(f"| {algo} | " + " | ".join(cells) + " |")
    return lines


def tune_points(data: dict[str, Any]) -> list[str]:
    """``spreadlab tune``'s search: every point's settings (what differs from the search's
    starting point ``c0``), its mean final greedy success and coverage over the selection seeds
    and its training env steps/s; the chosen point in bold, a failed one "failed"."""
    seeds = ", ".join(str(s) for s in data["seeds"])
    base = data.get("base") or {}
    lines = [
        f"| point | settings | success (seeds {seeds}) | coverage | env steps/s |",
        "|---|---|---:|---:|---:|",
    ]
    for r in data["points"]:
        changed = {k: v for k, v in r["settings"].items() if base.get(k, object()) != v}
        settings = ", ".join(f"`{k}={v}`" for k, v in changed.items()) or "the starting point"
        if r["success"] is None:  # a run of the point failed (NaN, saved as null)
            figures = "failed | - | -"
        else:
            cells = [(r["success"], ".3f"), (r["coverage"], ".3f"), (r["env_steps_per_s"], ",.0f")]
            figures = " | ".join("-" if v is None else format(v, f) for v, f in cells)
        name = f"**{r['point']}**" if r["point"] == data.get("chosen") else r["point"]
        lines.append(f"| {name} | {settings} | {figures} |")
    return lines


def env_throughput(data: dict[str, Any]) -> list[str]:
    """``spreadlab bench env``: joint steps/s of each system, N and batch size E, with its ratio
    to mpe2 measured in the same run; then the env targets, met or missed."""
    lines = [
        "| system | N | E | joint steps/s | x mpe2 | warm-up s |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r in data["rows"]:
        ratio = "" if r["ratio_to_mpe2"] is None else f"{r['ratio_to_mpe2']:,.1f}"
        lines.append(f"| {r['system']} | {r['n_agents']} | {r['num_envs']:,} | "
                     f"{r['steps_per_s']:,.0f} | {ratio} | {r['warmup_s']:.1f} |")  # fmt: skip
    targets = data.get("targets") or []
    return lines + ([""] + [f"- {line}" for line in targets] if targets else [])


def _num(value: float | None, spec: str) -> str:
    """A figure formatted by ``spec``; "n/a" for a value the results file holds as null (NaN)."""
    return "n/a" if value is None else format(value, spec)


def _reached(row: dict[str, Any], level: float) -> dict[str, Any] | None:
    return next((r for r in row.get("reached", []) if r["level"] == level), None)


def train_throughput(data: dict[str, Any]) -> list[str]:
    """``benchmarks/train_throughput.py``: training env steps/s per configuration (beside a peer:
    the ``jaxmarl`` table)."""
    lines = ["| configuration | training env steps/s | env steps timed |", "|---|---:|---:|"]
    for r in data["throughput"]:
        lines.append(f"| {r['configuration']} | {_num(r['steps_per_s'], ',.0f')} | "
                     f"{r['steps_timed']:,} |")  # fmt: skip
    return lines


def jaxmarl_side_by_side(data: dict[str, Any]) -> list[str]:
    """``benchmarks/jaxmarl_side_by_side.py``: per schedule, JaxMARL's IPPO-FF and spreadlab's
    training env steps/s over the same env steps, and each spreadlab row's ratio to JaxMARL's;
    measured in several rounds, each system's median round and the ratio in every round."""
    rounds = int(data.get("rounds", 1))
    per_round = " | x JaxMARL in each round" if rounds > 1 else ""
    lines = [
        "| schedule | envs x steps, epochs x minibatches, lr | system | env steps timed | "
        f"training env steps/s | x JaxMARL{per_round} |",
        "|---|---|---|---:|---:|---:|" + ("---|" if rounds > 1 else ""),
    ]
    for row in data["rows"]:
        shape = (f"{row['num_envs']:,} x {row['rollout_steps']}, {row['epochs']} x "
                 f"{row['minibatches']}, {row['lr']:g}")  # fmt: skip
        peer = row["systems"][0]
        for system in row["systems"]:
            rate = system["steps_per_s"]
            cells = f"{rate / peer['steps_per_s']:.2f}"
            if rounds > 1:
                pairs = zip(system["rounds_steps_per_s"], peer["rounds_steps_per_s"], strict=True)
                cells += " | " + ", ".join(f"{mine / theirs:.2f}" for mine, theirs in pairs)
            lines.append(
                f"| {row['schedule']} | {shape} | {system['system']} | "
                f"{system['env_steps']:,} | {rate:,.0f} | {cells} |"
            )
    return lines


def train_to_success(data: dict[str, Any]) -> list[str]:
    """``benchmarks/train_throughput.py``'s run to its budget: the first greedy check that
    reached each success level, the best check and the last (training seconds, evaluation
    excluded)."""
    run = data["to_success"]
    curve = run["curve"]
    rows: list[tuple[str, dict[str, Any]]] = []
    for hit in sorted(run["reached"], key=lambda r: r["level"]):
        check = next(c for c in curve if c["env_steps"] == hit["env_steps"])
        rows.append((f"first >= {hit['level']:g}", check))
    scored = [c for c in curve if c["success"] is not None]
    if scored:
        rows.append(("best", max(scored, key=lambda c: c["success"])))
    rows.append(("last", curve[-1]))
    lines = [
        f"| {run['preset']} preset, greedy check | env steps | training s | success |",
        "|---|---:|---:|---:|",
    ]
    for name, c in rows:
        lines.append(f"| {name} | {c['env_steps']:,} | {c['seconds']:,.0f} | "
                     f"{_num(c['success'], '.3f')} |")  # fmt: skip
    return lines


def algos_throughput(data: dict[str, Any]) -> list[str]:
    """``benchmarks/algos.py``: each learner's training env steps/s with its defaults."""
    lines = ["| algo | training env steps/s |", "|---|---:|"]
    lines += [f"| {r['algo']} | {_num(r['steps_per_s'], ',.0f')} |" for r in data["throughput"]]
    return lines


ALGOS_LEVELS = (0.5, 0.8, 0.9)


def algos_success(data: dict[str, Any]) -> list[str]:
    """``benchmarks/algos.py``: training seconds and env steps until the greedy success first
    reached each level (seed 0, ``budget`` env steps), the final success and training seconds."""
    levels = " | ".join(f"to {level:g}: s / env steps" for level in ALGOS_LEVELS)
    lines = [
        f"| algo | {levels} | final success | training s |",
        "|---|" + "---:|" * (len(ALGOS_LEVELS) + 2),
    ]
    for r in data["to_success"]:
        cells = []
        for level in ALGOS_LEVELS:
            hit = _reached(r, level)
            cells.append("-" if hit is None else f"{hit['seconds']:,.0f} / {hit['env_steps']:,}")
        lines.append(f"| {r['algo']} | {' | '.join(cells)} | {_num(r['final_success'], '.3f')} | "
                     f"{_num(r['train_s'], ',.0f')} |")  # fmt: skip
    return lines


def benchmarl_side_by_side(data: dict[str, Any]) -> list[str]:
    """``benchmarks/benchmarl_side_by_side.py``: per run (system, algorithm, env), the mean over
    its seeds of training env steps/s and of the greedy success, coverage and agent return
    (success and coverage with their sample std where there are two seeds or more)."""
    lines = [
        "| system | algo | env | seeds | env steps | training s | env steps/s | success | "
        "coverage | agent return |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    runs: dict[str, list[dict[str, Any]]] = {}
    for row in data["rows"]:
        runs.setdefault(row["run"], []).append(row)
    for rows in runs.values():
        first = rows[0]

        def mean(key: str, rows: list[dict[str, Any]] = rows) -> float:
            return statistics.fmean(r[key] for r in rows)

        def spread(key: str, rows: list[dict[str, Any]] = rows) -> str:
            std = f" ± {statistics.stdev(r[key] for r in rows):.3f}" if len(rows) > 1 else ""
            return f"{mean(key, rows):.3f}{std}"

        lines.append(
            f"| {first['system']} | {first['algo']} | {first['env']} | {len(rows)} | "
            f"{first['env_steps']:,} | {mean('train_seconds'):,.0f} | "
            f"{mean('env_steps_per_s'):,.0f} | {spread('success')} | {spread('coverage')} | "
            f"{mean('agent_return'):.1f} |"
        )
    return lines


LEARNING_FRACTIONS = (0.25, 0.5, 1.0)
"""Where ``learning-ab`` reads each curve: the last check at or before these shares of the
budget."""


def learning_ab(data: dict[str, Any]) -> list[str]:
    """``benchmarks/learning_ab.py``: each preset and seed trained both ways (the code before a
    commit and now, or without and with some settings), the greedy success at shares of the
    budget, the first check at 0.8, training seconds and env steps/s."""
    shares = " | ".join(f"success at {f:.0%}" for f in LEARNING_FRACTIONS)
    lines = [
        f"| preset | seed | trained | env steps | {shares} | first >= 0.8 (env steps) "
        "| training s | env steps/s |",
        "|---|---:|---|---:|" + "---:|" * (len(LEARNING_FRACTIONS) + 3),
    ]
    for r in data["runs"]:
        curve = r["curve"]
        cells = []
        for share in LEARNING_FRACTIONS:
            seen = [c for c in curve if c["env_steps"] <= share * r["env_steps"]]
            cells.append(_num(seen[-1]["success"], ".3f") if seen else "n/a")
        first = next((c for c in curve if (c["success"] or 0.0) >= 0.8), None)
        lines.append(
            f"| {r['preset']} | {r['seed']} | {r['variant']} | {r['env_steps']:,} | "
            + " | ".join(cells)
            + f" | {'not reached' if first is None else format(first['env_steps'], ',')} | "
            f"{r['train_s']:,.0f} | {r['steps_per_s']:,.0f} |"
        )
    return lines


def speed_ab(data: dict[str, Any]) -> list[str]:
    """``benchmarks/learning_ab.py --speed``: each preset's training env steps/s on both sides in
    every round, and the second side's ratio to the first within each round and its median
    (this VM drifts between rounds: a ratio within a round compares like with like)."""
    runs = data["runs"]
    lines = ["| preset | trained | env steps/s in each round | x first side in each round "
             "| x first side, median round |", "|---|---|---|---|---:|"]  # fmt: skip
    for preset in dict.fromkeys(r["preset"] for r in runs):
        mine = [r for r in runs if r["preset"] == preset]
        variants = list(dict.fromkeys(r["variant"] for r in mine))
        rates = {v: {r["round"]: r["steps_per_s"] for r in mine if r["variant"] == v}
                 for v in variants}  # fmt: skip
        first = rates[variants[0]]
        for v in variants:
            rounds = sorted(k for k in rates[v] if k in first)
            ratios = [rates[v][k] / first[k] for k in rounds]
            median = statistics.median(ratios) if ratios else float("nan")
            lines.append(f"| {preset} | {v} | {', '.join(f'{rates[v][k]:,.0f}' for k in rounds)} "
                         f"| {', '.join(f'{x:.2f}' for x in ratios)} | {median:.2f} |")  # fmt: skip
    return lines


PROFILE_EXTRAS = (
    ("page_faults_per_iteration", "page faults / iteration"),
    ("products_ms_per_iteration", "matrix products alone, ms"),
)
"""Columns of the profile table that files from later versions of the benchmark have."""


def profile_iteration(data: dict[str, Any]) -> list[str]:
    """``benchmarks/profile_iteration.py``: per case, ms per iteration, env steps/s, page faults
    per iteration and the ms of the iteration's matrix products replayed alone (files that have
    them), and the ms of each part (exclusive; the update's rest is mostly the backward pass)."""
    parts = [p["part"] for p in data["cases"][0]["parts"]]
    extras = [(key, title) for key, title in PROFILE_EXTRAS
              if all(key in case for case in data["cases"])]  # fmt: skip
    lines = [
        "| case | N | envs x steps, epochs x minibatches | ms / iteration | env steps/s | "
        + "".join(f"{title} | " for _, title in extras)
        + " | ".join(parts)
        + " |",
        "|---|---:|---|---:|---:|" + "---:|" * (len(parts) + len(extras)),
    ]
    for case in data["cases"]:
        ms = {p["part"]: p["ms_per_iteration"] for p in case["parts"]}
        shape = (f"{case['num_envs']:,} x {case['rollout_steps']}, {case['epochs']} x "
                 f"{case['minibatches']}")  # fmt: skip
        cells = " | ".join(f"{ms[part]:,.0f}" for part in parts)
        extra_cells = "".join(f"{case[key]:,.0f} | " for key, _ in extras)
        lines.append(
            f"| {case['case']} | {case['n_agents']} | {shape} | "
            f"{case['ms_per_iteration']:,.0f} | {case['steps_per_s']:,.0f} | {extra_cells}{cells} |"
        )
    return lines


def parity_drift(data: dict[str, Any]) -> list[str]:
    """``benchmarks/parity_drift.py``: the largest observation/reward gap to mpe2 over whole
    free-running episodes, and over single re-synced transitions."""
    lines = [
        "| dtype | N | steps | whole episode, max gap | one transition, max gap |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in data["drift"]:
        lines.append(f"| {r['dtype']} | {r['n_agents']} | {r['steps']} | "
                     f"{r['episode_gap']:.1e} | {r['transition_gap']:.1e} |")  # fmt: skip
    return lines


def reproduce_claims(data: dict[str, Any]) -> list[str]:
    """``spreadlab reproduce``: each claim, the paper's figure, each arm's measurement and the
    random policy's (the cells as the command formatted them)."""
    columns = data["columns"]
    lines = [
        "| claim | paper says | " + " | ".join(columns.values()) + " | random policy |",
        "|---|---|" + "---|" * (len(columns) + 1),
    ]
    for claim, cells in data["claims"].items():
        row = [cells["paper"], *(cells[key] for key in columns), cells["random"]]
        lines.append(f"| {claim} | " + " | ".join(row) + " |")
    return lines


def _fig(value: float) -> str:
    """A time per step in µs: whole µs from 100 up (thousands separated), else 3 significant
    digits (trailing zeros dropped)."""
    return f"{value:,.0f}" if value >= 100 else f"{value:.3g}"


def scaling_env(data: dict[str, Any]) -> list[str]:
    """``benchmarks/scaling.py``: µs per joint step by N, for the compiled full view at each E,
    then eager, k-nearest and every scenario at the middle E; the fitted growth over N >= 10."""
    rows = data["env"]
    full = sorted({r["num_envs"] for r in rows if r["variant"] == "full view"})
    others = list(dict.fromkeys(r["variant"] for r in rows if r["variant"] != "full view"))
    middle = full[len(full) // 2]
    heads = [f"E = {e:,}" for e in full] + [f"{v}, E = {middle:,}" for v in others]
    lines = ["| N | " + " | ".join(heads) + " |", "|---:|" + "---:|" * len(heads)]
    cell = {(r["variant"], r["n_agents"], r["num_envs"]): r["us_per_step"] for r in rows}
    for n in sorted({r["n_agents"] for r in rows}):
        keys = [("full view", n, e) for e in full] + [(v, n, middle) for v in others]
        lines.append(f"| {n} | " + " | ".join(
            _fig(cell[k]) if k in cell else "-" for k in keys) + " |")  # fmt: skip
    growth = data.get("env_growth") or {}
    if growth:
        fitted = "; ".join(f"{name} N^{slope:.2f}" for name, slope in growth.items())
        lines += ["", f"Time per joint step grows over N >= 10 as: {fitted}."]
    return lines


def scaling_training(data: dict[str, Any]) -> list[str]:
    """``benchmarks/scaling.py``: env steps/s, success and coverage of each learner by N."""
    rows = data["training"]
    algos = list(dict.fromkeys(r["algo"] for r in rows))
    what = ("env steps/s", "success", "coverage")
    heads = [f"{a.upper()} {w}" for a in algos for w in what]
    lines = ["| N | " + " | ".join(heads) + " |", "|---:|" + "---:|" * len(heads)]
    by = {(r["algo"], r["n_agents"]): r for r in rows}
    for n in sorted({r["n_agents"] for r in rows}):
        cells = []
        for a in algos:
            r = by.get((a, n))
            if r is None:
                cells += ["-"] * 3
            else:
                cells += [_num(r["steps_per_s"], ",.0f"), _num(r["success"], ".3f"),
                          _num(r["coverage"], ".3f")]  # fmt: skip
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return lines


def scaling_transfer(data: dict[str, Any]) -> list[str]:
    """``benchmarks/scaling.py``: each training run's greedy success / coverage at every N of the
    table, its own N in bold."""
    rows = data["training"]
    ns = sorted({r["n_agents"] for r in rows})
    lines = ["| trained at | " + " | ".join(f"at N = {n}" for n in ns) + " |",
             "|---|" + "---|" * len(ns)]  # fmt: skip
    for r in rows:
        cells = []
        for n in ns:
            if n == r["n_agents"]:
                cells.append(f"**{_pair(r['success'], r['coverage'])}**")
            elif str(n) in r.get("at", {}):
                at = r["at"][str(n)]
                cells.append(_pair(at["success"], at["coverage"]))
            else:
                cells.append("-")
        lines.append(f"| {r['algo'].upper()} N = {r['n_agents']} | " + " | ".join(cells) + " |")
    return lines


def scaling_workers(data: dict[str, Any]) -> list[str]:
    """``benchmarks/scaling.py``: the same sweep's wall-clock on 1 and 2 workers."""
    rows = data["workers"]
    base = rows[0]["wall_s"]
    lines = [
        "| workers | runs | env steps each | wall-clock s | speed-up |",
        "|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(f"| {r['workers']} | {r['runs']} | {r['env_steps']:,} | {r['wall_s']:.1f} | "
                     f"{base / r['wall_s']:.2f}x |")  # fmt: skip
    return lines


RENDERERS: dict[str, tuple[str, Callable[[dict[str, Any]], list[str]]]] = {
    "scaling-targets": ("learning", scaling_targets),
    "scaling-methods": ("learning", scaling_methods),
    "scaling-stages": ("learning", scaling_stages),
    "scaling-failures": ("learning", scaling_failures),
    "scaling-zero-shot": ("zero_shot", scaling_zero_shot),
    "scaling-networks": ("networks", scaling_networks),
    "matched-in-view": ("matched", matched_in_view),
    "tune": ("points", tune_points),
    "env-throughput": ("rows", env_throughput),
    "train-throughput": ("throughput", train_throughput),
    "train-to-success": ("to_success", train_to_success),
    "algos-throughput": ("throughput", algos_throughput),
    "algos-success": ("to_success", algos_success),
    "parity-drift": ("drift", parity_drift),
    "benchmarl": ("rows", benchmarl_side_by_side),
    "jaxmarl": ("rows", jaxmarl_side_by_side),
    "profile-iteration": ("cases", profile_iteration),
    "learning-ab": ("runs", learning_ab),
    "speed-ab": ("runs", speed_ab),
    "reproduce": ("claims", reproduce_claims),
    "scaling-env": ("env", scaling_env),
    "scaling-training": ("training", scaling_training),
    "scaling-transfer": ("training", scaling_transfer),
    "scaling-workers": ("workers", scaling_workers),
    "compare": ("table", compare_table),
    "compare-improvement": ("improvement", compare_improvement),
    "compare-detail": ("table", compare_detail),
}
"""Table name -> (the results file's key it needs, its renderer)."""
OPEN, CLOSE = "<!-- table: ", "<!-- /table -->"


class TableError(UserError, ValueError):
    """A region names an unknown table or a results file that is missing or not JSON."""


def render(name: str, source: str, root: Path) -> str:
    """The body of region ``name`` from ``root / source``: the source line, a blank line, the
    table, each line ending in a newline."""
    if name not in RENDERERS:
        raise TableError(f"unknown table {name!r} (known: {', '.join(RENDERERS)})")
    path = root / source
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise TableError(f"{source}: no such results file") from None
    except json.JSONDecodeError as err:
        raise TableError(f"{source}: not JSON ({err})") from None
    section, renderer = RENDERERS[name]
    if not isinstance(data, dict) or not data.get(section):
        raise TableError(f"{source}: no {section!r} figures for table {name}")
    try:
        lines = renderer(data)
    except (LookupError, TypeError, ValueError, ArithmeticError, StopIteration) as err:
        raise TableError(
            f"{source}: a {section!r} row lacks or mistypes a figure ({err})"
        ) from None
    return "\n".join([source_line(data, source), "", *lines]) + "\n"


def _check_markers(text: str, where: str) -> None:
    """Every opening marker has its own closing one before the next opening (else a rewrite
    could swallow the text between two tables)."""
    depth = 0
    for number, line in enumerate(text.splitlines(), start=1):
        if line.startswith(OPEN):
            if depth or not REGION.match(line + "\n" + CLOSE):
                raise TableError(f"{where}:{number}: a table marker is not closed or malformed")
            depth = 1
        elif line == CLOSE:
            if not depth:
                raise TableError(f"{where}:{number}: {CLOSE} without its opening marker")
            depth = 0
    if depth:
        raise TableError(f"{where}: the last table marker is not closed")


def refreshed(text: str, root: Path, where: str = "") -> str:
    """``text`` with every region's body rendered again (a TableError names ``where``)."""
    _check_markers(text, where)

    def one(match: re.Match[str]) -> str:
        body = _render_in(match, root, where)
        return f"<!-- table: {match['name']} {match['source']} -->\n{body}<!-- /table -->"

    return REGION.sub(one, text)


def _render_in(match: re.Match[str], root: Path, where: str) -> str:
    """``render`` for one region of the document ``where`` (named in any TableError)."""
    try:
        return render(match["name"], match["source"], root)
    except TableError as err:
        raise TableError(f"{where}: {err}" if where else str(err)) from None


def documents(root: Path) -> list[Path]:
    """The Markdown files that may hold regions."""
    return sorted({p for pattern in DOCS for p in root.glob(pattern) if p.is_file()})


def stale(root: Path) -> list[str]:
    """``FILE: table NAME`` for every region whose body differs from its results file's."""
    out = []
    for doc in documents(root):
        text = doc.read_text()
        where = str(doc.relative_to(root))
        _check_markers(text, where)
        for match in REGION.finditer(text):
            if match["body"] != _render_in(match, root, where):
                out.append(f"{where}: table {match['name']} ({match['source']})")
    return out


def write_all(root: Path) -> list[str]:
    """Rewrite every region under ``root``; the files that changed. Every region is rendered
    before any file is written, so a bad region leaves every file as it was."""
    texts = {doc: doc.read_text() for doc in documents(root)}
    new = {doc: refreshed(text, root, str(doc.relative_to(root))) for doc, text in texts.items()}
    changed = [doc for doc in texts if new[doc] != texts[doc]]
    for doc in changed:
        doc.write_text(new[doc])
    return [str(doc.relative_to(root)) for doc in changed]
