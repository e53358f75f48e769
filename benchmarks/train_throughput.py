"""Training throughput and time-to-success, in one run.

    python benchmarks/train_throughput.py [--seconds 20] [--success-budget 8000000]
        [--skip-success] [--skip-throughput] [--preset fast]
        [--out runs/bench/train_throughput.json]

Measures here, one after the other (nothing else should run beside it):
1. env steps/s of training (rollouts + updates, evaluation excluded) for the paper preset on the
   pettingzoo backend and on the torch backend, the fast preset and wider variants;
2. for ``--preset`` trained with its full budget: the wall-clock (training only) and env steps
   at which the greedy policy first reaches each success level on 1,000 evaluation episodes
   (checked every ``--eval-every`` iterations), and the final success.
Prints both as it goes and writes them to the results file ``--out`` (with the command, commit,
date and machine), which the docs' ``train-throughput`` and ``train-to-success`` tables render.
Beside a peer on the same schedule: benchmarks/jaxmarl_side_by_side.py.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from spreadlab.common import memory
from spreadlab.common.provenance import write_results
from spreadlab.config import resolve
from spreadlab.training import build_trainer, evaluate


def throughput(overrides: list[str], seconds: float) -> tuple[float, int]:
    """Training env steps/s over about ``seconds`` of iterations (after one warm-up iteration)."""
    cfg = resolve({}, overrides)
    trainer = build_trainer(cfg)
    trainer.iterate()  # compile, allocate
    start, steps0 = time.perf_counter(), trainer.env_steps
    while time.perf_counter() - start < seconds and trainer.iteration < trainer.iterations:
        trainer.iterate()
    return (trainer.env_steps - steps0) / (time.perf_counter() - start), trainer.env_steps - steps0


def train_to_success(
    overrides: list[str],
    eval_every: int,
    episodes: int,
    levels: tuple[float, ...] = (0.8, 0.9),
    progress: bool = False,
    curve: list[dict[str, float]] | None = None,
) -> tuple[dict[float, tuple[float, int]], float, float, int]:
    """Train ``overrides`` to its budget, evaluating greedily every ``eval_every`` iterations:
    ``(level -> (training seconds, env steps) when first reached, final success, training
    seconds, env steps)``; evaluation time is not counted. Each check is appended to ``curve``
    (``env_steps``, ``seconds``, ``success``) when given."""
    cfg = resolve({}, overrides)
    trainer = build_trainer(cfg)
    train_time = 0.0
    reached: dict[float, tuple[float, int]] = {}
    success = 0.0
    while trainer.iteration < trainer.iterations:
        t0 = time.perf_counter()
        trainer.iterate()
        train_time += time.perf_counter() - t0
        if trainer.iteration % eval_every and trainer.iteration != trainer.iterations:
            continue
        _, summary = evaluate(trainer, cfg, episodes, greedy=True, salt=0)
        success = summary["success"]
        if curve is not None:
            curve.append({"env_steps": trainer.env_steps, "seconds": train_time,
                          "success": success})  # fmt: skip
        for level in levels:
            if success >= level and level not in reached:
                reached[level] = (train_time, trainer.env_steps)
        if progress:
            print(
                f"  {trainer.env_steps:>10,} steps  {train_time:7.1f} s  greedy success "
                f"{success:.3f}",
                flush=True,
            )
    return reached, success, train_time, trainer.env_steps


LEVELS = (0.5, 0.8, 0.85, 0.9)


def time_to_success(overrides: list[str], eval_every: int, episodes: int) -> dict[str, Any]:
    """Train to the budget, print the checks and the levels reached; the figures."""
    curve: list[dict[str, float]] = []
    reached, success, train_time, steps = train_to_success(
        overrides, eval_every, episodes, LEVELS, progress=True, curve=curve
    )
    preset = overrides[0].removeprefix("preset=")
    print(
        f"\n{preset} preset, budget {steps:,} env steps, {train_time:.0f} s of training;"
        f" final greedy success {success:.3f} ({episodes} episodes)"
    )
    for target in (0.8, 0.9):
        if target in reached:
            seconds, at = reached[target]
            print(f"  success >= {target}: after {seconds:.0f} s, {at:,} env steps")
        else:
            print(f"  success >= {target}: not reached within the budget")
    return {
        "preset": preset, "overrides": overrides, "env_steps": steps, "train_s": train_time,
        "final_success": success, "eval_every": eval_every, "episodes": episodes,
        "reached": [{"level": lv, "seconds": reached[lv][0], "env_steps": reached[lv][1]}
                    for lv in LEVELS if lv in reached],
        "curve": curve,
    }  # fmt: skip


def main() -> None:
    memory.keep_freed_memory()  # as `spreadlab train` does: the speed measured is its speed
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="timing per throughput row")
    parser.add_argument(
        "--success-budget",
        type=int,
        default=None,
        help="train.env_steps for the time-to-success run (preset default)",
    )
    parser.add_argument("--eval-every", type=int, default=20, help="iterations between checks")
    parser.add_argument("--episodes", type=int, default=1000, help="evaluation episodes")
    parser.add_argument("--skip-success", action="store_true", help="throughput rows only")
    parser.add_argument("--skip-throughput", action="store_true", help="time-to-success only")
    parser.add_argument("--preset", default="fast", help="preset of the time-to-success run (fast)")
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("runs/bench/train_throughput.json"),
        help="the results file (runs/bench/train_throughput.json; scripts/results.sh writes the "
        "docs' one under results/)",
    )
    args = parser.parse_args()
    if args.skip_success and args.skip_throughput:
        parser.error("--skip-success and --skip-throughput together leave nothing to measure")
    if args.out.is_dir():
        parser.error(f"--out {args.out}: a folder; name the results file")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    rows = [
        ("paper preset, pettingzoo backend", ["preset=paper"]),
        ("paper preset, torch backend", ["preset=paper", "env.backend=torch", "env.compile=false"]),
        ("fast preset (torch, compiled)", ["preset=fast"]),
        ("fast preset, entities in index order", ["preset=fast", "algo.sort_entities=false"]),
        (
            "wide preset (4,096 envs, 1 epoch x 4 minibatches, critic heads, lr 2e-3)",
            ["preset=wide"],
        ),
        (
            "fast preset with 2,048 envs, 4 epochs, critic heads, lr 2e-3",
            [
                "preset=fast",
                "algo.num_envs=2048",
                "algo.epochs=4",
                "algo.critic_heads=true",
                "algo.lr=2e-3",
            ],
        ),
        (
            "2,048 envs, 4 epochs x 4 minibatches, critic on own obs (JaxMARL's update shape)",
            ["preset=fast", "algo.num_envs=2048", "algo.epochs=4", "algo.centralized_critic=false"],
        ),
    ]
    figures: dict[str, Any] = {"seconds": args.seconds}
    if not args.skip_throughput:
        print("| configuration | training env steps/s | steps timed |")
        print("|---|---:|---:|")
        figures["throughput"] = []
        for name, overrides in rows:
            rate, steps = throughput(overrides, args.seconds)
            print(f"| {name} | {rate:,.0f} | {steps:,} |", flush=True)
            figures["throughput"].append({"configuration": name, "overrides": overrides,
                                          "steps_per_s": rate, "steps_timed": steps})  # fmt: skip
    if not args.skip_success:
        print(f"\ntime to success, {args.preset} preset:")
        extra = [f"train.env_steps={args.success_budget}"] if args.success_budget else []
        figures["to_success"] = time_to_success(
            [f"preset={args.preset}", *extra], args.eval_every, args.episodes
        )
    figures["tables"] = result_tables(figures)
    print(write_results(args.out, figures))


def result_tables(figures: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The docs' tables of a results file: ``train-throughput`` (env steps/s per configuration)
    and ``train-to-success`` (the first greedy check that reached each success level, the best
    check and the last), for the parts measured."""
    # Imported here: benchmarks/learning_ab.py runs this script's training with older libraries.
    from spreadlab.analysis.tables import TEXT, missing, table

    out = {}
    if figures.get("throughput"):
        columns = [("configuration", "configuration", TEXT),
                   ("training env steps/s", "steps_per_s", "{:,.0f}"),
                   ("env steps timed", "steps_timed", "{:,}")]  # fmt: skip
        out["train-throughput"] = table(columns, figures["throughput"])
    run = figures.get("to_success")
    if run:
        curve = run["curve"]
        rows = []
        for hit in sorted(run["reached"], key=lambda r: r["level"]):
            check = next(c for c in curve if c["env_steps"] == hit["env_steps"])
            rows.append({**check, "check": f"first >= {hit['level']:g}"})
        scored = [c for c in curve if not missing(c["success"])]
        if scored:
            rows.append({**max(scored, key=lambda c: c["success"]), "check": "best"})
        rows.append({**curve[-1], "check": "last"})
        columns = [(f"{run['preset']} preset, greedy check", "check", TEXT),
                   ("env steps", "env_steps", "{:,}"), ("training s", "seconds", "{:,.0f}"),
                   ("success", "success", "{:.3f}")]  # fmt: skip
        out["train-to-success"] = table(columns, rows)
    return out


if __name__ == "__main__":
    main()
