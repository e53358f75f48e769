"""The ``spreadlab`` command.

Commands: ``train`` (a run directory from a config), ``eval`` (score a run's policy),
``report`` (one offline page for run directories), ``render`` (an animation of episodes),
``reproduce`` (the paper's protocol end to end), ``bench env`` (environment throughput beside
mpe2 and VMAS), ``compare`` (every algorithm on the same env, budget and seeds), ``tune`` (the
same hyperparameter search for any learner) and ``sweep`` (a grid of runs from one YAML).

Bad input (a ``UserError``: a config value, the command line, a run directory's state) ends with
one line on stderr (``spreadlab: error: ...``) and exit status 2, never a traceback. Running out of
memory is one line too, exit status 1. Anything else is a bug: its traceback is printed, exit
status 1.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import asdict
from typing import Any, NoReturn

from spreadlab import __version__
from spreadlab.common.errors import UserError, first_line

EXIT_USAGE = 2
EXIT_FAILURE = 1


class UsageError(UserError):
    """Bad input from the command line: reported as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse, but errors are one line (no usage dump) and go through ``UsageError``."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see '{self.prog} --help')")


def _int_list(text: str) -> list[int]:
    try:
        values = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected integers separated by commas, got {text!r}"
        ) from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected integers >= 1, got {text!r}")
    return values


def _int_at_least(minimum: int, not_int: str) -> Callable[[str], int]:
    """An argparse type: an integer >= ``minimum``; ``not_int`` names what a non-integer is
    told it should have been."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {not_int}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}")
        return value

    return parse


_non_negative_int = _int_at_least(0, "an integer >= 0")
_positive_int = _int_at_least(1, "an integer")


def _keys_help() -> str:
    """Every config key with its default and meaning, for ``spreadlab train --help``."""
    import dataclasses

    from spreadlab.algos import ALGOS
    from spreadlab.config import (
        DEFAULT_PRESET,
        PRESETS,
        EnvSettings,
        LogSettings,
        TrainSettings,
        field_docs,
    )

    lines = [
        "top-level keys:",
        f"  algo=NAME            algorithm: {', '.join(ALGOS)} (default ippo)",
        f"  preset=NAME          {', '.join(PRESETS)} (default {DEFAULT_PRESET}; fast where "
        "algo= is given)",
        "  seed=INT             seeds networks, envs and evaluation (default 0)",
    ]
    sections: list[tuple[str, type, str]] = [
        ("env", EnvSettings, ""),
        ("train", TrainSettings, ""),
        ("log", LogSettings, ""),
    ]
    sections += [("algo", algo.config, f" with algo={key}") for key, algo in ALGOS.items()]
    for name, cls, which in sections:
        lines.append(f"\n{name}.*{which} ({cls.__name__}):")
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            default = f.default if f.default is not dataclasses.MISSING else "?"
            lines.append(f"  {name}.{f.name}={default}")
            if f.name in docs:
                lines.append(f"      {docs[f.name]}")
    lines.append(
        "\npreset=paper changes: "
        + ", ".join(
            f"{section}.{k}={v}"
            for section, values in PRESETS["paper"].items()
            for k, v in values.items()
            if k != "name"
        )
    )
    return "\n".join(lines)


def _train(args: argparse.Namespace) -> int:
    from pathlib import Path

    from spreadlab.config import load_saved, load_yaml, resolve, resume_changes
    from spreadlab.rundir import RunPaths, read_status
    from spreadlab.training import train_run

    if args.restart and not args.resume:
        raise UsageError("--restart goes with --resume RUN_DIR")
    if args.resume:
        if args.config or args.run_dir:
            raise UsageError("--resume takes the run's own config; drop --config and --run-dir")
        paths = RunPaths(Path(args.resume))
        if not paths.config.is_file():
            raise UsageError(f"{args.resume}: not a run directory (no config.yaml)")
        saved = resolve(load_saved(paths.config), [])
        cfg = resolve(load_saved(paths.config), args.overrides)
        changed = resume_changes(saved, cfg)
        if changed:
            raise UsageError(
                f"cannot resume with changed keys {', '.join(changed)}: they define "
                "the networks or the env; start a new run instead"
            )
        status = read_status(paths).get("status")
        if status == "finished" and cfg == saved:
            print(f"spreadlab: {args.resume} has finished; nothing to resume", file=sys.stderr)
            return 0
        return train_run(
            cfg, paths.root, resume=True, write_config=cfg != saved, restart=args.restart
        )
    cfg = resolve(load_yaml(args.config) if args.config else {}, args.overrides)
    run_dir = (
        Path(args.run_dir)
        if args.run_dir
        else Path("runs")
        / (f"{cfg.algo_name}-{cfg.preset}-s{cfg.seed}-{time.strftime('%Y%m%d-%H%M%S')}")
    )
    return train_run(cfg, run_dir)


def _eval(args: argparse.Namespace) -> int:
    from pathlib import Path

    from spreadlab.training import evaluate_run

    summary = evaluate_run(
        Path(args.run_dir), args.episodes, greedy=not args.sampled, env_overrides=args.overrides
    )
    if args.json:
        from spreadlab.rundir import to_json

        print(to_json(summary))
        return 0
    width = max(len(k) for k in summary)
    for key, value in summary.items():
        print(f"{key:<{width}}  {value:.4f}")
    return 0


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="spreadlab",
        description="Cooperative multi-agent RL on coverage (simple_spread): envs, training, "
        "evaluation and reports.",
    )
    parser.add_argument("--version", action="version", version=f"spreadlab {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    commands.required = True

    train = commands.add_parser(
        "train",
        help="train a policy into a run directory",
        description="Train into a run directory (config.yaml, metrics.jsonl, checkpoints/, "
        "eval/, status.json). Settings come from the preset, then --config, then KEY=VALUE "
        "overrides (dotted keys, e.g. env.n_agents=5 algo.lr=3e-4 seed=2).",
        epilog=_keys_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    train.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides")
    train.add_argument("--config", help="a YAML file of settings")
    train.add_argument(
        "--run-dir", help="where the run goes (default: runs/<algo>-<preset>-s<seed>-<time>)"
    )
    train.add_argument(
        "--resume",
        metavar="RUN_DIR",
        help="continue a run from its last valid checkpoint (exactly)",
    )
    train.add_argument(
        "--restart",
        action="store_true",
        help="with --resume, when the run has no usable checkpoint: train it again from the "
        "start (its old metrics rows are kept in metrics.jsonl.before-restart-<time>)",
    )
    train.set_defaults(handler=_train)

    evaluate = commands.add_parser(
        "eval",
        help="evaluate a run's policy and save the episodes",
        description="Roll out a run's latest valid checkpoint on fresh seeded episodes, print the "
        "metrics (docs/metrics.md) and save the episodes under RUN_DIR/eval/.",
    )
    evaluate.add_argument("run_dir", metavar="RUN_DIR")
    evaluate.add_argument(
        "overrides",
        nargs="*",
        metavar="KEY=VALUE",
        help="evaluate on another env (env.* only, e.g. env.n_agents=10: zero-shot transfer)",
    )
    evaluate.add_argument("--episodes", type=_positive_int, default=1000, help="episodes (1000)")
    evaluate.add_argument(
        "--sampled",
        action="store_true",
        help="sample actions from the policy instead of taking the most likely",
    )
    evaluate.add_argument(
        "--json", action="store_true", help="print one JSON object of metrics on stdout"
    )
    evaluate.set_defaults(handler=_eval)

    report = commands.add_parser(
        "report",
        help="one offline HTML page (figures, metrics over seeds) for run directories",
        description="Write one self-contained page for the given run directories: settings, "
        "budget and wall-clock, every figure (interactive; PNGs under figures/ beside the page) "
        "and the final-evaluation metrics aggregated over seeds (mean +- std, IQM with a "
        "bootstrap 95% CI). Runs whose configs differ only by seed are one group.",
    )
    report.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    report.add_argument(
        "-o",
        "--output",
        help="the page (default: RUN_DIR/report.html for one run, ./report.html for several)",
    )
    report.add_argument("--title", default="spreadlab report", help="page title")
    report.add_argument(
        "--by",
        help="for a sweep folder (holding sweep.json): the swept dimensions that make a group, "
        "separated by commas (default: all); the others are pooled with the seeds",
    )
    report.set_defaults(handler=_report)

    render = commands.add_parser(
        "render",
        help="animate evaluation episodes (GIF, or MP4 with ffmpeg)",
        description="Animate a run's evaluation episodes: agents as discs of their true size, "
        "landmarks, fading trails, a step counter and a success marker. Uses the saved final "
        "evaluation (eval/final_greedy.npz) or, when there is none or with --rollout, rolls out "
        "the latest valid checkpoint on fresh seeded episodes.",
    )
    render.add_argument("run_dir", metavar="RUN_DIR")
    render.add_argument("--episodes", type=_positive_int, default=3, help="episodes to show (3)")
    render.add_argument(
        "-o", "--output", help="a .gif or .mp4 (default: RUN_DIR/figures/episodes.gif)"
    )
    render.add_argument(
        "--rollout", action="store_true", help="roll out the checkpoint even if episodes are saved"
    )
    render.add_argument(
        "--sampled", action="store_true", help="roll out sampling actions (implies --rollout)"
    )
    render.add_argument("--fps", type=_positive_int, default=8, help="frames per second (8)")
    render.set_defaults(handler=_render)

    repro = commands.add_parser(
        "reproduce",
        help="the paper's protocol end to end: 5 seeds of preset=paper and preset=fast, a report",
        description="Train 5 seeds of preset=paper (1,500 episodes on mpe2), 5 of the same "
        "preset on the batched env for 100x its budget, and 5 of preset=fast into "
        "OUT/<paper|paper-long|fast>-s<seed>, evaluate each on 1,000 episodes (and on mpe2), and "
        "write OUT/report.html whose first table puts the paper's claims, read several ways, "
        "beside the measured values, plus OUT/claims.json and OUT/results.json. Finished runs "
        "are kept and interrupted ones resumed, so it can be rerun after a stop.",
    )
    repro.add_argument("--out", default="runs/reproduce", help="folder (runs/reproduce)")
    repro.add_argument("--seeds", type=_positive_int, default=5, help="seeds per preset (5)")
    repro.add_argument(
        "--paper-env-steps",
        type=_positive_int,
        default=None,
        help="budget of the paper preset (its default: 37,500 = 1,500 episodes)",
    )
    repro.add_argument(
        "--fast-env-steps",
        type=_positive_int,
        default=None,
        help="budget of the fast preset (5,000,000: the paper and fast columns in about 40 "
        "minutes on 2 cores; the paper-long column takes hours more)",
    )
    repro.add_argument(
        "--long-paper-env-steps",
        type=_non_negative_int,
        default=None,
        help="budget of the paper preset on the batched env (default: 100 x the paper preset's "
        "budget, 3,750,000; 0 leaves that column out)",
    )
    repro.add_argument(
        "--long-paper-seeds",
        type=_positive_int,
        default=None,
        help="seeds of the paper-long column (default: --seeds; its one-env runs take longest)",
    )
    repro.add_argument(
        "--episodes",
        type=_positive_int,
        default=1000,
        help="episodes of each final evaluation and of its mpe2 score (1,000, as the claims "
        "are stated; fewer for a quick check)",
    )
    repro.add_argument(
        "--jobs",
        type=_positive_int,
        default=1,
        help="runs trained at once, each on its share of the CPU threads (1)",
    )
    repro.set_defaults(handler=_reproduce)

    from spreadlab.compare import DEFAULT_ALGOS, DEFAULT_BUDGET, VARIANTS

    comp = commands.add_parser(
        "compare",
        help="every algorithm on the same env, budget, seeds and evaluation; a comparison report",
        description="Train each algorithm for the same --budget of env steps on seeds "
        "0..SEEDS-1 into OUT/<algo>/s<seed> (scripted and random train nothing), evaluate each "
        "on the same greedy episodes per seed (train.final_eval_episodes, 1,000), and write "
        "OUT/report.html (the comparison table, learning curves and every figure) and "
        "OUT/compare.json. Finished runs are kept "
        "and interrupted ones resumed, so it can be rerun after a stop. KEY=VALUE settings "
        "(env.*, train.*, log.*) apply to every algorithm.",
    )
    comp.add_argument(
        "--algos",
        default=",".join(DEFAULT_ALGOS),
        help=f"names separated by commas ({','.join(DEFAULT_ALGOS)}); also {', '.join(VARIANTS)}",
    )
    comp.add_argument("--seeds", type=_positive_int, default=5, help="seeds per algorithm (5)")
    comp.add_argument(
        "--budget",
        type=_positive_int,
        default=DEFAULT_BUDGET,
        help=f"env steps per learning run ({DEFAULT_BUDGET:,})",
    )
    comp.add_argument("--out", default="runs/compare", help="folder (runs/compare)")
    comp.add_argument(
        "--jobs",
        type=_positive_int,
        default=1,
        help="runs trained at once, each on its share of the CPU threads (1)",
    )
    comp.add_argument(
        "--json", action="store_true", help="print the table as one JSON object on stdout"
    )
    comp.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="env/train/log settings")
    comp.set_defaults(handler=_compare)

    from spreadlab import tune

    tun = commands.add_parser(
        "tune",
        help="the same hyperparameter search for any learner: its settings for a fair comparison",
        description="Train CONFIGS points of ALGO's search space (its starting point first: the "
        "defaults before any search; then points drawn at random without repeats, the same draw "
        "every time) on each selection seed for "
        "--budget env steps, into OUT/c<k>/s<seed>, and write OUT/tune.json: every point's "
        "settings, mean final greedy success and coverage over the seeds, and the chosen point "
        "(highest success, then coverage). The selection seed defaults to 100, which "
        "'spreadlab compare' (seeds 0..4) never uses. Finished runs are kept and interrupted ones "
        "resumed; a point whose run fails scores nothing and the others go on. KEY=VALUE settings "
        "(env.*, train.*, log.*) apply to every run.",
    )
    tun.add_argument("algo", metavar="ALGO", help=f"the learner ({', '.join(tune.SPACES)})")
    tun.add_argument(
        "--configs",
        type=_positive_int,
        default=tune.DEFAULT_CONFIGS,
        help=f"points of the search space, the starting point included ({tune.DEFAULT_CONFIGS})",
    )
    tun.add_argument(
        "--seeds",
        type=_int_list,
        default=list(tune.DEFAULT_SEEDS),
        help=f"selection seeds, separated by commas ({','.join(map(str, tune.DEFAULT_SEEDS))})",
    )
    tun.add_argument(
        "--budget",
        type=_positive_int,
        default=tune.DEFAULT_BUDGET,
        help=f"env steps per run ({tune.DEFAULT_BUDGET:,})",
    )
    tun.add_argument(
        "--episodes",
        type=_positive_int,
        default=tune.DEFAULT_EPISODES,
        help=f"greedy episodes of each run's final evaluation ({tune.DEFAULT_EPISODES})",
    )
    tun.add_argument("--out", help="folder (default: runs/tune/ALGO)")
    tun.add_argument(
        "--jobs",
        type=_positive_int,
        default=1,
        help="runs trained at once, each on its share of the CPU threads (1)",
    )
    tun.add_argument("--json", action="store_true", help="print OUT/tune.json on stdout")
    tun.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="env/train/log settings")
    tun.set_defaults(handler=_tune)

    sweep = commands.add_parser(
        "sweep",
        help="a grid of algorithms x seeds x scenarios x settings, as ordinary run directories",
        description="Train every run of SWEEP.yaml (keys: algos, seeds, budget, scenarios, grid, "
        "settings; docs/sweeps.md) into OUT/<algo>/<scenario>/<key=value,...>/s<seed>, with "
        "OUT/sweep.json listing them. Finished runs are kept and interrupted ones resumed; a "
        "failing run does not stop the others and is reported at the end (exit status 1). "
        "'spreadlab report OUT --by KEY' aggregates by any swept key.",
    )
    sweep.add_argument("spec", metavar="SWEEP.yaml")
    sweep.add_argument("--out", help="folder (default: runs/sweep-<name of the YAML file>)")
    sweep.add_argument(
        "--jobs",
        type=_positive_int,
        default=None,
        help="runs at once, each on its share of the CPU threads (default: one per CPU, of "
        "the Ray cluster with --backend ray)",
    )
    sweep.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="where runs train: a local process per run, or Ray tasks (pip install "
        "'spreadlab[ray]'; a local Ray is started unless --address names a cluster)",
    )
    sweep.add_argument(
        "--address",
        help="join the Ray cluster at this address (e.g. ray://head:10001 or head:6379); its "
        "nodes need spreadlab installed and --out on a shared file system",
    )
    sweep.set_defaults(handler=_sweep)

    bench = commands.add_parser("bench", help="measure throughput (prints figures)")
    targets = bench.add_subparsers(dest="target", metavar="TARGET", parser_class=_Parser)
    targets.required = True
    env = targets.add_parser(
        "env",
        help="random-action joint steps/s: mpe2, our pettingzoo backend, SpreadEnv, VMAS",
        description="Random-action joint steps/s of mpe2's parallel_env, our pettingzoo "
        "backend, SpreadEnv (eager and compiled) and VMAS (when installed), in one run, "
        "with each figure's ratio to mpe2.",
    )
    env.add_argument("--agents", type=_int_list, default=[3, 10], help="agent counts (3,10)")
    env.add_argument(
        "--envs",
        type=_int_list,
        default=[1, 1024, 4096, 16384, 65536],
        help="batch sizes E for SpreadEnv and VMAS (1,1024,4096,16384,65536)",
    )
    env.add_argument(
        "--seconds", type=_positive_float, default=2.0, help="timing per figure, after warm-up (2)"
    )
    env.add_argument("--device", default="cpu", help="torch device for SpreadEnv/VMAS (cpu)")
    env.add_argument(
        "--compile",
        choices=["both", "on", "off"],
        default="both",
        help="SpreadEnv with torch.compile, without, or both (both)",
    )
    env.add_argument("--no-vmas", action="store_true", help="skip VMAS even if installed")
    env.add_argument("--json", action="store_true", help="print the rows as JSON on stdout")
    env.add_argument(
        "--out",
        default="runs/bench/env_throughput.json",
        help="the results file: rows, targets, command, commit, date, machine "
        "(runs/bench/env_throughput.json; the docs' figures are results/env_throughput.json, "
        "which scripts/results.sh writes)",
    )
    env.set_defaults(handler=_bench_env)
    return parser


def _say(message: str) -> None:
    """Progress of report, render, reproduce and compare: on stderr, so stdout holds only the
    result."""
    from spreadlab.progress import write

    write(sys.stderr, f"spreadlab: {message}\n")  # nothing raised if stderr's reader has gone


def _report(args: argparse.Namespace) -> int:
    from pathlib import Path

    from spreadlab.analysis.report import build_report
    from spreadlab.analysis.runs import load_sweep

    if args.output:
        out = Path(args.output)
    elif len(args.run_dirs) == 1:
        out = Path(args.run_dirs[0]) / "report.html"
    else:
        out = Path("report.html")
    if out.suffix.lower() not in (".html", ".htm"):
        raise UsageError(f"--output must end in .html, got {str(out)!r}")
    sweep = len(args.run_dirs) == 1 and (Path(args.run_dirs[0]) / "sweep.json").is_file()
    if args.by and not sweep:
        raise UsageError("--by needs one sweep folder (a folder with sweep.json)")
    runs = None
    if sweep:
        by = [k.strip() for k in args.by.split(",") if k.strip()] if args.by else None
        runs = load_sweep(args.run_dirs[0], by)
    extra = []
    scaling = Path(args.run_dirs[0]) / "scaling.json"
    if len(args.run_dirs) == 1 and scaling.is_file():  # benchmarks/scaling.py's figures
        from spreadlab.analysis.plots import scaling as scaling_figures

        try:
            extra = scaling_figures(json.loads(scaling.read_text()))
        except (ValueError, KeyError, TypeError, AttributeError) as err:
            raise UsageError(f"{scaling}: not a scaling benchmark's output ({err})") from None
        # Its learning targets are runs of their own (OUT/learning/<case>), beside any sweep.
        learning = scaling.parent / "learning"
        cases = sorted(p for p in learning.iterdir() if (p / "config.yaml").is_file()) if (
            learning.is_dir()) else []  # fmt: skip
        if cases:
            from spreadlab.analysis.runs import load_run

            runs = [*(runs or []), *(load_run(p) for p in cases)]
    path = build_report(args.run_dirs, out, title=args.title, say=_say, runs=runs, extra=extra)
    print(path)
    return 0


def _render(args: argparse.Namespace) -> int:
    from pathlib import Path

    from spreadlab.analysis.render import render
    from spreadlab.analysis.runs import load_run
    from spreadlab.training import rollout_run

    run = load_run(args.run_dir)
    out = Path(args.output) if args.output else run.root / "figures" / "episodes.gif"
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise UsageError(f"--output must end in .gif or .mp4, got {str(out)!r}")
    episodes = None if args.rollout or args.sampled else run.episodes()
    source = "saved final evaluation"
    if episodes is None:
        episodes = rollout_run(run.root, args.episodes, greedy=not args.sampled)
        source = f"{'sampled' if args.sampled else 'greedy'} rollout of the latest checkpoint"

    title = f"{run.label}: {source}"
    arena = run.arena(episodes.n_agents)
    print(render(episodes, out, count=args.episodes, fps=args.fps, title=title, say=_say,
                 arena=arena))  # fmt: skip
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from pathlib import Path

    from spreadlab.reproduce import FAST_ENV_STEPS, reproduce

    fast = args.fast_env_steps or FAST_ENV_STEPS
    page = reproduce(
        Path(args.out),
        args.seeds,
        args.paper_env_steps,
        fast,
        say=_say,
        episodes=args.episodes,
        long_paper_steps=args.long_paper_env_steps,
        argv=args.argv,
        workers=args.jobs,
        long_paper_seeds=args.long_paper_seeds,
    )
    print(page)
    return 0


def _compare(args: argparse.Namespace) -> int:
    from pathlib import Path

    from spreadlab.compare import compare, parse_algos, summary_lines
    from spreadlab.rundir import to_json

    algos = parse_algos(args.algos)
    result, page = compare(
        Path(args.out),
        algos,
        args.seeds,
        args.budget,
        args.overrides,
        args.jobs,
        say=_say,
        argv=args.argv,
    )
    if args.json:
        print(to_json(result))
    else:
        print("\n".join(summary_lines(result)))
        print(page)
    return 0


def _tune(args: argparse.Namespace) -> int:
    from pathlib import Path

    from spreadlab.rundir import to_json
    from spreadlab.tune import tune

    out = Path(args.out) if args.out else Path("runs") / "tune" / args.algo
    result = tune(out, args.algo, args.configs, tuple(args.seeds), args.budget, args.episodes,
                  args.overrides, args.jobs, say=_say, argv=args.argv)  # fmt: skip
    if args.json:
        print(to_json(result))
    else:
        base = result["base"]
        for row in result["points"]:
            changed = {k: v for k, v in row["settings"].items() if base.get(k) != v}
            settings = " ".join(f"{k}={v}" for k, v in changed.items()) or "(the starting point)"
            mark = "*" if row["point"] == result["chosen"] else " "
            print(f"{mark} {row['point']:<4} success {row['success']:.3f}  coverage "
                  f"{row['coverage']:.3f}  {settings}")  # fmt: skip
        print(out / "tune.json")
    if result["failures"]:
        print(f"{len(result['failures'])} run(s) failed:", file=sys.stderr)
        for line in result["failures"]:
            print(f"  {line}", file=sys.stderr)
        return EXIT_FAILURE
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from pathlib import Path

    from spreadlab.sweep import load_spec, run_sweep

    spec = load_spec(args.spec)
    out = Path(args.out) if args.out else Path("runs") / f"sweep-{Path(args.spec).stem}"
    failures = run_sweep(spec, out, args.jobs, _say, args.backend, args.address)
    if failures:
        print(f"{len(failures)} run(s) failed:", file=sys.stderr)
        for line in failures:
            print(f"  {line}", file=sys.stderr)
        return EXIT_FAILURE
    print(out)
    return 0


def _bench_env(args: argparse.Namespace) -> int:
    from pathlib import Path

    from spreadlab.analysis.tables import markdown
    from spreadlab.bench import check_targets, result_tables, run_env_throughput
    from spreadlab.common.provenance import write_results

    modes = {"both": (False, True), "on": (True,), "off": (False,)}[args.compile]
    out = Path(args.out)
    if out.is_dir():
        raise UsageError(f"--out {out}: a folder; name the results file (e.g. {out}/env.json)")
    out.parent.mkdir(parents=True, exist_ok=True)  # fails now, not after the measurement
    start = time.perf_counter()

    def progress(message: str) -> None:
        print(f"[{time.perf_counter() - start:6.1f}s] {message}", file=sys.stderr, flush=True)

    rows = run_env_throughput(
        agent_counts=args.agents,
        env_counts=args.envs,
        seconds=args.seconds,
        compile_modes=modes,
        device=args.device,
        with_vmas=False if args.no_vmas else None,
        progress=progress,
    )
    verdicts = check_targets(rows)
    found = [asdict(r) for r in rows]
    settings = {"agents": args.agents, "envs": args.envs, "seconds": args.seconds,
                "compile": args.compile,
                "vmas": any(r.system.startswith("VMAS") for r in rows)}  # fmt: skip
    figures: dict[str, Any] = {"rows": found, "targets": verdicts, "settings": settings}
    figures["tables"] = result_tables(figures)
    written = write_results(out, figures, args.argv, args.device)
    if args.json:
        print(json.dumps(found, indent=2))
    else:
        print("\n".join(markdown(figures["tables"]["env-throughput"])))
    print(f"results: {written}", file=sys.stderr)
    return 0


TRAINING_COMMANDS = (_train, _reproduce, _compare, _tune, _sweep)
"""The commands that train in this process or in workers it starts: they set malloc to keep
freed memory for the process's life (``common/memory.py``; ``SPREADLAB_KEEP_FREED_MEMORY=0``
opts out). Nothing else does, so eval, render and a notebook or a Ray worker that imports
spreadlab keep glibc's own behaviour."""


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="spreadlab: %(levelname)s: %(message)s")
    parser = build_parser()
    try:
        args, unknown = parser.parse_known_args(argv)
        # The command as typed, for results files (None: this process's own sys.argv).
        args.argv = None if argv is None else ["spreadlab", *argv]
        # KEY=VALUE settings may follow options (``eval RUN --json env.n_agents=10``).
        settings = [a for a in unknown if "=" in a and not a.startswith("-")]
        if unknown and (len(settings) < len(unknown) or not hasattr(args, "overrides")):
            parser.error(f"unrecognized arguments: {' '.join(unknown)}")
        if settings:
            args.overrides = [*args.overrides, *settings]
        if args.handler in TRAINING_COMMANDS:
            from spreadlab.common.memory import keep_freed_memory

            keep_freed_memory()  # this process trains: it keeps freed memory (docs/performance.md)
        if getattr(args, "device", None) is not None:
            from spreadlab.envs.spread import resolve_device

            try:
                resolve_device(args.device)
            except ValueError as err:
                raise UsageError(f"--device: {err}") from None
        return int(args.handler(args))
    except UserError as err:
        print(f"spreadlab: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as err:  # a path that cannot be read or written
        print(f"spreadlab: error: {err}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print("spreadlab: interrupted", file=sys.stderr)
        return 130
    except Exception as err:
        if out_of_memory(err):
            print(f"spreadlab: error: out of memory (try fewer envs or agents): "
                  f"{first_line(err)}", file=sys.stderr)  # fmt: skip
            return EXIT_FAILURE
        traceback.print_exc()
        print("spreadlab: internal error (a bug: please report it with the traceback above)",
              file=sys.stderr)  # fmt: skip
        return EXIT_FAILURE


def out_of_memory(err: BaseException) -> bool:
    """Whether ``err`` says an allocation failed: Python's MemoryError, torch's
    OutOfMemoryError (a device), or the RuntimeError torch's CPU allocator raises."""
    torch = sys.modules.get("torch")  # not imported by commands that need no torch
    if isinstance(err, MemoryError):
        return True
    if torch is not None and isinstance(err, torch.OutOfMemoryError):
        return True
    return isinstance(err, RuntimeError) and "can't allocate memory" in str(err)


if __name__ == "__main__":
    sys.exit(main())
