"""The figures of a run, or of several seeds of a run: each function reads ``Run`` objects (run
directories on disk) and returns a ``FigureSpec`` with the arrays it plots.

Reward scale, everywhere: per-agent rewards exactly as simple_spread_v3 pays them (no rescaling);
an episode's agent return is its team return (the sum over agents and steps) divided by N. A
random policy scores about -27 per agent over 25 steps at the default settings (``algo=random``).
Distances are in the env's world units (agents and landmarks start in [-1, 1]^2, or the run's
grown world: axes follow ``Run.arena``).
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any

import numpy as np

from spreadlab.analysis.aggregate import band, moving_average
from spreadlab.analysis.figure import FigureSpec, Panel, Trace, color
from spreadlab.analysis.runs import Run
from spreadlab.envs.config import VIEW_MARGIN
from spreadlab.eval.metrics import (
    FAILURE_CLASSES,
    VISITATION_BINS,
    VISITATION_RANGE,
    Episodes,
    compute_metrics,
)

STEPS = "env steps (millions, over all parallel envs)"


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


def by_group(runs: list[Run]) -> dict[str, list[Run]]:
    """Runs grouped by their config apart from the seed, in first-seen order, keyed by a display
    name: ``algo (preset)``, numbered when two different configs share one."""
    by_key: dict[str, list[Run]] = defaultdict(list)
    for run in runs:  # a run given a group name (compare, sweep --by) is grouped by it
        by_key[run.config_key if run.group is None else f"group:{run.group}"].append(run)
    named: dict[str, list[Run]] = {}
    for members in by_key.values():
        name, number = members[0].name, 1
        while name in named:
            number += 1
            name = f"{members[0].name} #{number}"
        named[name] = members
    return named


def _return_label(runs: list[Run]) -> str:
    cycles = {int(r.config.get("env", {}).get("max_cycles", 25)) for r in runs}
    ratio = {float(r.config.get("env", {}).get("local_ratio", 0.5)) for r in runs}
    steps = "/".join(str(c) for c in sorted(cycles))
    lr = "/".join(f"{v:g}" for v in sorted(ratio))
    return f"agent return per {steps}-step episode (local_ratio {lr})"


def _seed_band(name: str, runs: list[Run], key: str, index: int, smooth: int = 1) -> list[Trace]:
    """Mean over the group's seeds (line) and mean -+ std (band) of ``key`` against env steps."""
    curves = []
    for run in runs:
        x, y = run.series(key)
        if x.size:
            curves.append((x / 1e6, moving_average(y, smooth) if smooth > 1 else y))
    if not curves:
        return []
    x, mean, low, high = band(curves)
    name += f" ({len(curves)} seeds)" if len(curves) > 1 else ""
    c = color(index)
    if x.size == 1:  # one evaluation (a reference policy that does not train): a marker
        return [Trace("scatter", x, mean, name=name, color=c)]
    return [
        Trace("band", x, low, y_high=high, color=c, name=name),
        Trace("line", x, mean, name=name, color=c, width=2.0),
    ]


def curve_over_training(
    runs: list[Run],
    key: str,
    name: str,
    title: str,
    ylabel: str,
    smooth: int = 1,
    ylim: tuple[float, float] | None = None,
) -> FigureSpec:
    """Any logged ``key`` against env steps, one mean-and-band per group of seeds."""
    traces: list[Trace] = []
    for i, (group, members) in enumerate(by_group(runs).items()):
        traces += _seed_band(group, members, key, i, smooth)
    where = "greedy evaluation" if key.startswith("eval/") else "training rollouts"
    smoothing = f", trailing mean over {smooth} points" if smooth > 1 else ""
    panel = Panel(traces, "", STEPS, ylabel, ylim=ylim)
    caption = f"{key} from {where}{smoothing}; band: mean ± std over seeds."
    return FigureSpec(name, title, [panel], caption=caption)


def training_curve(runs: list[Run], windows: tuple[int, ...] = (20, 100)) -> FigureSpec:
    """Training agent return per iteration and its trailing moving averages (windows in rows)."""
    traces: list[Trace] = []
    for i, (group, members) in enumerate(by_group(runs).items()):
        run = members[0]
        x, y = run.series("train/agent_return")
        x = x / 1e6
        traces.append(Trace("line", x, y, f"{group} seed {run.seed}", color(i), width=0.8,
                            opacity=0.35))  # fmt: skip
        for j, window in enumerate(windows):
            traces.append(
                Trace("line", x, moving_average(y, window), f"moving average {window}",
                      color(i), width=1.2 + j)
            )  # fmt: skip
    caption = (
        "Mean agent return of the episodes finished in each training iteration (first seed of each "
        f"group), with trailing moving averages over {', '.join(map(str, windows))} iterations."
    )
    panel = Panel(traces, "", STEPS, _return_label(runs))
    return FigureSpec("training_curve", "Training curve", [panel], caption=caption)


def agent_rewards(runs: list[Run]) -> FigureSpec:
    """Per-agent training returns (``train/agent_return/<i>``), one panel per group."""
    panels = []
    for group, members in by_group(runs).items():
        traces: list[Trace] = []
        for i in range(members[0].n_agents):
            curve = _seed_band(group, members, f"train/agent_return/{i}", i, smooth=20)
            for t in curve:
                t.name, t.color = f"agent {i}", color(i)
            traces += curve
        panels.append(Panel(traces, group, STEPS, _return_label(members)))
    caption = (
        "Each agent's return in training rollouts (trailing mean over 20 iterations); "
        "band: mean ± std over seeds."
    )
    return FigureSpec("agent_rewards", "Per-agent reward", panels, caption=caption)


def trajectories(run: Run, episodes: Episodes, count: int = 25, cols: int = 5) -> FigureSpec:
    """The first ``count`` evaluation episodes, one panel each: agent paths (circle at the
    start), landmarks as X."""
    panels = []
    success = compute_metrics(episodes.first(count)).success
    edge = VIEW_MARGIN * run.arena(episodes.n_agents)
    limits = (-edge, edge)  # every episode on the same scale
    for e in range(min(count, episodes.num_episodes)):
        traces = []
        for i in range(episodes.n_agents):
            path = episodes.agent_pos[e, :, i]
            traces.append(Trace("line", path[:, 0], path[:, 1], f"agent {i}", color(i)))
            traces.append(Trace("scatter", path[:1, 0], path[:1, 1], f"agent {i}", color(i),
                                width=0.6, legend=False))  # fmt: skip
        marks = episodes.landmark_track[e, -1]  # where they are at the end, if they move
        traces.append(Trace("scatter", marks[:, 0], marks[:, 1], "landmark", "#000000", marker="x"))
        title = f"episode {e} ({'success' if success[e] else 'fail'})"
        panels.append(Panel(traces, title, "x", "y", equal_aspect=True, xlim=limits, ylim=limits))
    caption = (
        f"{run.label}: the first {len(panels)} saved evaluation episodes, one colour per agent, "
        "circles at the start, X at the landmarks; success as in docs/metrics.md (final step)."
    )
    return FigureSpec("trajectories", "Evaluation trajectories", panels, cols=cols, caption=caption)


def visitation_heatmap(run: Run, episodes: Episodes, count: int = 100) -> FigureSpec:
    """Counts of agent positions over the first ``count`` evaluation episodes (every step)."""
    shown = episodes.first(count)
    extent = VISITATION_RANGE * run.arena(episodes.n_agents)
    counts = compute_metrics(shown, arena=run.arena(episodes.n_agents)).visitation
    edges = np.linspace(-extent, extent, VISITATION_BINS + 1)
    trace = Trace("heatmap", edges, edges, "agent-steps", z=counts, legend=False)
    panel = Panel([trace], "", "x (world units)", "y (world units)", equal_aspect=True)
    caption = (
        f"{run.label}: where the agents were, all agents and steps of {shown.num_episodes} "
        f"evaluation episodes, {VISITATION_BINS}x{VISITATION_BINS} bins over "
        f"[-{extent:g}, {extent:g}]^2."
    )
    return FigureSpec("visitation", "Visitation heatmap", [panel], caption=caption)


def action_distribution(run: Run, episodes: Episodes) -> FigureSpec:
    """Fraction of each action per agent over the saved evaluation episodes."""
    hist = compute_metrics(episodes).action_hist.astype(float)  # [N, 5]
    freq = hist / np.maximum(hist.sum(axis=1, keepdims=True), 1)
    n = freq.shape[0]
    width = 0.8 / n
    traces = [
        Trace("bar", np.arange(5) + (i - (n - 1) / 2) * width, freq[i], f"agent {i}", color(i),
              width=width)
        for i in range(n)
    ]  # fmt: skip
    panel = Panel(traces, "", "action (0 no-op, 1 -x, 2 +x, 3 -y, 4 +y)", "fraction of steps")
    caption = f"{run.label}: actions taken in {episodes.num_episodes} evaluation episodes."
    return FigureSpec("actions", "Action distribution", [panel], caption=caption)


def success_and_coverage(runs: list[Run]) -> FigureSpec:
    panels = []
    for key, label in (("eval/success", "success (final step)"), ("eval/coverage", "coverage")):
        traces: list[Trace] = []
        for i, (group, members) in enumerate(by_group(runs).items()):
            traces += _seed_band(group, members, key, i)
        panels.append(Panel(traces, label, STEPS, label, ylim=(0.0, 1.0)))
    caption = (
        "Greedy evaluation during training (docs/metrics.md definitions, delta 0.1); "
        "band: mean ± std over seeds."
    )
    return FigureSpec("success_coverage", "Success and coverage", panels, cols=2, caption=caption)


def transfer(runs: list[Run]) -> FigureSpec:
    """Zero-shot transfer: greedy success (and coverage) of each group's policy at the agent
    counts it was evaluated at (``spreadlab eval RUN env.n_agents=K``), mean over seeds."""
    panels = []
    for key, label in (("success", "success (final step)"), ("coverage", "coverage")):
        traces: list[Trace] = []
        for i, (group, members) in enumerate(by_group(runs).items()):
            by_n: dict[int, list[float]] = defaultdict(list)
            trained = sorted({r.n_agents for r in members})
            for run in members:
                for n, summary in run.transfer_evals().items():
                    by_n[n].append(summary.get(key, np.nan))
            if len(by_n) < 2:
                continue
            ns = np.array(sorted(by_n), dtype=float)
            mean = np.array([np.nanmean(by_n[int(n)]) for n in ns])
            name = f"{group} (trained at N = {'/'.join(map(str, trained))})"
            traces.append(Trace("line", ns, mean, name, color(i), width=2.0))
            traces.append(Trace("scatter", ns, mean, name, color(i), legend=False))
        panels.append(Panel(traces, label, "agents N (landmarks follow N)", label, ylim=(0, 1)))
    caption = (
        "Greedy evaluation of each trained policy at other agent counts, without retraining "
        "(partial observability keeps the observation size fixed); mean over seeds."
    )
    return FigureSpec("transfer", "Zero-shot transfer across N", panels, cols=2, caption=caption)


def scaling(data: dict[str, Any]) -> list[FigureSpec]:
    """The figures of ``benchmarks/scaling.py``'s ``scaling.json``: env cost against N and E,
    training throughput and final success against N, and a sweep on 1 vs 2 workers (each
    figure only where the file holds its part)."""
    specs = []
    env = data.get("env") or []
    if env:
        traces: list[Trace] = []
        series = sorted(
            {(r["variant"], r["num_envs"]) for r in env}, key=lambda v: (v[0] != "full view", v)
        )
        for i, (variant, e) in enumerate(series):
            rows = sorted((r for r in env if (r["variant"], r["num_envs"]) == (variant, e)),
                          key=lambda r: r["n_agents"])  # fmt: skip
            ns = np.array([r["n_agents"] for r in rows], dtype=float)
            us = np.array([r["us_per_step"] for r in rows])
            name = f"{variant}, E = {e:,}"
            traces.append(Trace("line", ns, us, name, color(i), width=2.0))
            traces.append(Trace("scatter", ns, us, name, color(i), legend=False))
        growth = data.get("env_growth") or {}
        slopes = "; ".join(f"{k}: N^{v:.2f}" for k, v in growth.items())
        caption = (
            "Microseconds per joint step (one env, every agent acting once) of random-action "
            "SpreadEnv on this machine, log-log, at N agents and E batched envs; lower is better. "
            f"Least-squares growth over N >= 10: {slopes or 'n/a'}."
        )
        panel = Panel(traces, "time per joint step", "agents N (log)", "µs per joint step (log)",
                      log=True)  # fmt: skip
        specs.append(FigureSpec("scaling_env", "Env step cost against N", [panel], caption=caption))
    train = data.get("training") or []
    if train:
        panels = []
        for key, label in (
            ("steps_per_s", "training env steps/s"),
            ("success", "success (final step)"),
            ("coverage", "coverage"),
        ):
            traces = []
            for i, algo in enumerate(sorted({r["algo"] for r in train})):
                rows = sorted((r for r in train if r["algo"] == algo), key=lambda r: r["n_agents"])
                ns = np.array([r["n_agents"] for r in rows], dtype=float)
                ys = np.array([r[key] for r in rows], dtype=float)
                traces.append(Trace("line", ns, ys, algo, color(i), width=2.0))
                traces.append(Trace("scatter", ns, ys, algo, color(i), legend=False))
            ylim = None if key == "steps_per_s" else (0.0, 1.0)
            panels.append(Panel(traces, label, "agents N", label, ylim=ylim))
        k = data.get("training_neighbors", "k")
        budget = max(r["env_steps"] for r in train)
        caption = (
            f"Fast-preset IPPO and MAPPO seeing the {k} nearest landmarks and agents, one seed "
            f"per N, {budget:,} env steps each, trained one at a time on this machine; "
            "throughput is env steps per second of training (rollouts and updates); success and "
            "coverage: greedy final evaluation, 1,000 episodes."
        )
        specs.append(
            FigureSpec("scaling_training", "Training against N", panels, cols=3, caption=caption)
        )
    specs += _learning_figures(data)
    workers = data.get("workers") or []
    if workers:
        xs = np.array([r["workers"] for r in workers], dtype=float)
        ys = np.array([r["wall_s"] for r in workers])
        panel = Panel([Trace("bar", xs, ys, "wall-clock", color(0), width=0.6)], "sweep wall-clock",
                      "workers", "seconds")  # fmt: skip
        first = workers[0]
        caption = (
            f"The same sweep ({first['runs']} IPPO runs of {first['env_steps']:,} env steps, "
            "from scratch each time) on 1 and on 2 local workers; "
            + ", ".join(f"{r['workers']}: {r['wall_s']:.1f} s" for r in workers)
            + f" (machine: {data.get('machine', {}).get('cpus', '?')} CPUs)."
        )
        specs.append(
            FigureSpec("scaling_workers", "Sweep wall-clock by workers", [panel], caption=caption)
        )
    return specs


METRICS_AGAINST_N = (("success", "success (final step)"), ("coverage", "coverage"))


def _against_n(
    rows: list[dict[str, Any]],
    series: list[tuple[str, str]],
    key: str,
    label: str,
    first_color: int = 0,
) -> Panel:
    """One panel of ``key`` against N: a line per (prefix, name) series, ``prefix + key``, in
    colours from ``first_color`` on."""
    rows = sorted(rows, key=lambda r: r["n_agents"])
    ns = np.array([r["n_agents"] for r in rows], dtype=float)
    traces = []
    for i, (prefix, name) in enumerate(series, start=first_color):
        ys = np.array([r.get(f"{prefix}{key}", np.nan) for r in rows], dtype=float)
        traces.append(Trace("line", ns, ys, name, color(i), width=2.0))
        traces.append(Trace("scatter", ns, ys, name, color(i), legend=False))
    return Panel(traces, label, "agents N", label, ylim=(0.0, 1.0))


def _series(rows: list[dict[str, Any]], learned: str = "learned") -> list[tuple[str, str]]:
    """Learned, scripted, scripted with the policy's view (where measured), random."""
    series = [("", learned), ("scripted_", "scripted")]
    if any("scripted_view_success" in r for r in rows):
        series.append(("scripted_view_", "scripted, same view"))
    return [*series, ("random_", "random")]


def _by_method(rows: list[dict[str, Any]], key: str, label: str) -> Panel:
    """One panel of ``key`` against N for learning cases of one world: a line per method, then
    the references (one value per N: every case at an N plays the same world)."""
    panels = [
        _against_n(members, [("", method)], key, label, i)
        for i, method in enumerate(m for m in METHODS if any(learning_method(r) == m for r in rows))
        if (members := [r for r in rows if learning_method(r) == method])
    ]
    at_n = {r["n_agents"]: r for r in rows}  # the references of each N (the last case's)
    panels.append(_against_n(list(at_n.values()), _series(rows)[1:], key, label, len(panels)))
    traces = [t for p in panels for t in p.traces]
    return Panel(traces, label, "agents N", label, ylim=(0.0, 1.0))


def _learning_figures(data: dict[str, Any]) -> list[FigureSpec]:
    """``scaling.json``'s learning targets and zero-shot scores: success and coverage against
    N, each method's policies (PPO alone, DAgger, imitation then PPO) beside the scripted oracle
    and random actions in the same world; moving targets in a figure of their own."""
    specs = []
    learned = data.get("learning") or []
    for world in ("static targets", "moving targets"):
        rows = [r for r in learned if learning_world(r) == world]
        if not rows:
            continue
        panels = [_by_method(rows, k, label) for k, label in METRICS_AGAINST_N]
        cases = "; ".join(
            f"N = {r['n_agents']} ({r['label']}): {r['train_s'] / 60:.1f} min of "
            f"{r['limit_s'] / 60:g} allowed, {r['steps_per_s']:,.0f} env steps/s"
            + (f", peak RSS {r['peak_rss_mb']:,.0f} MB" if r.get("peak_rss_mb") else "")
            for r in rows
        )
        caption = (
            "Each target trained alone on this machine, greedy final evaluation over 1,000 "
            "episodes; scripted and random in the same world (full view), and scripted with "
            "the policy's own view where that is k-nearest. " + cases + "."
        )
        name, title = (
            ("scaling_learning", "Learning against N") if world == "static targets"
            else ("scaling_moving", "Moving targets: learning against N")
        )  # fmt: skip
        specs.append(FigureSpec(name, title, panels, cols=2, caption=caption))
    shots = data.get("zero_shot") or []
    if shots:
        series = _series(shots)
        panels = [_against_n(shots, series, k, label) for k, label in METRICS_AGAINST_N]
        caption = (
            f"One policy (the {shots[0]['policy']} run's, a curriculum over N) evaluated "
            "zero-shot at every N in worlds grown with N (scale_world), greedy, 1,000 episodes, "
            "beside scripted and random in the same worlds."
        )
        specs.append(FigureSpec("scaling_zero_shot", "One policy at every N", panels, cols=2,
                                caption=caption))  # fmt: skip
    return specs


def failure_classes(runs: list[Run]) -> FigureSpec:
    """Why the failed final-evaluation episodes failed, per group: the fraction of all its seeds'
    failed episodes in each class (seeds weighted by how many episodes they failed)."""
    traces = []
    groups = by_group(runs)
    width = 0.8 / max(len(groups), 1)
    for i, (group, members) in enumerate(groups.items()):
        failed = np.array([_failed_episodes(r) for r in members])
        values = [
            float(
                np.nansum(
                    [
                        r.final_eval.get(f"failure/{c}", 0.0) * f
                        for r, f in zip(members, failed, strict=True)
                    ]
                )
                / failed.sum()
            )
            if failed.sum() > 0
            else 0.0
            for c in FAILURE_CLASSES
        ]
        x = np.arange(len(FAILURE_CLASSES)) + (i - (len(groups) - 1) / 2) * width
        traces.append(Trace("bar", x, np.asarray(values), group, color(i), width=width))
    panel = Panel(traces, "", "0 far, 1 contention, 2 indecision", "fraction of failed episodes")
    caption = (
        "Final evaluation: each unsuccessful episode gets one class (docs/metrics.md): far, "
        "contention, indecision; mean over seeds."
    )
    return FigureSpec("failures", "Failure classes", [panel], caption=caption)


def all_figures(runs: list[Run]) -> list[FigureSpec]:
    """Every figure the runs have data for; the episode figures (trajectories, visitation,
    actions) once per group, from its first run with saved episodes."""
    specs = [training_curve(runs)]
    if any(r.has("train/agent_return/0") for r in runs):
        specs.append(agent_rewards(runs))
    for key, name, title, ylabel, smooth in (
        ("eval/inter_agent_distance", "inter_agent_distance", "Inter-agent distance",
         "mean pairwise distance (world units)", 20),
        ("eval/entropy", "entropy", "Policy entropy", "nats (max ln 5 = 1.609)", 1),
        ("eval/collisions", "collisions", "Collisions", "agent pairs in contact per episode", 1),
    ):  # fmt: skip
        if any(r.has(key) for r in runs):
            specs.append(curve_over_training(runs, key, name, title, ylabel, smooth))
    if any(r.has("eval/success") for r in runs):
        specs.append(success_and_coverage(runs))
    if any(r.final_eval for r in runs):
        specs.append(failure_classes(runs))
    if any(len(r.transfer_evals()) > 1 for r in runs):
        specs.append(transfer(runs))
    groups = by_group(runs)
    for index, members in enumerate(groups.values()):
        found = next(((r, e) for r in members if (e := r.episodes()) is not None), None)
        if found is None:
            continue
        run, episodes = found
        for spec in (
            trajectories(run, episodes),
            visitation_heatmap(run, episodes),
            action_distribution(run, episodes),
        ):
            if len(groups) > 1:  # one set per group: keep the file names apart
                spec.name = f"{spec.name}-{index + 1}"
                spec.title = f"{spec.title}: {run.label}"
            specs.append(spec)
    return specs


def _failed_episodes(run: Run) -> float:
    final = run.final_eval
    episodes, success = final.get("episodes", np.nan), final.get("success", np.nan)
    if not (np.isfinite(episodes) and np.isfinite(success)):
        return 0.0
    return float(round(episodes * (1.0 - success)))
