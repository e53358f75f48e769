"""Every algorithm's training throughput and time to success, in one run.

    python benchmarks/algos.py [--seconds 15] [--budget 2000000] [--skip-success]
                               [--out runs/bench/algos.json]

Prints, measured here one after the other on this machine (nothing else should run beside it):
1. env steps/s of training (rollouts + updates, evaluation excluded) of each learning algorithm
   with its default settings on the default env, over ``--seconds`` after one warm-up iteration;
2. each trained for ``--budget`` env steps (seed 0) with a greedy evaluation of 1,000 episodes
   every ~100,000 env steps: training seconds and env steps until success first reached 0.5, 0.8
   and 0.9, and the final success; the references (scripted, random) for scale.
Both go to the results file ``--out`` too (with the command, commit, date and machine), which
the docs' ``algos-throughput`` and ``algos-success`` tables render.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from spreadlab.analysis.tables import TEXT, table
from spreadlab.common.provenance import write_results
from spreadlab.compare import DEFAULT_ALGOS, EVAL_EVERY_STEPS, REFERENCES, steps_per_iteration
from spreadlab.config import resolve
from train_throughput import throughput, train_to_success  # the sibling script (same folder)

LEVELS = (0.5, 0.8, 0.9)


def time_to_success(algo: str, budget: int) -> tuple[dict[float, tuple[float, int]], float, float]:
    """Seconds and env steps to each level, the final success and the training seconds."""
    overrides = [f"algo={algo}", f"train.env_steps={budget}"]
    every = max(1, round(EVAL_EVERY_STEPS / steps_per_iteration(resolve({}, overrides))))
    reached, success, seconds, _ = train_to_success(overrides, every, 1000, LEVELS)
    return reached, success, seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--budget", type=int, default=2_000_000)
    parser.add_argument("--algos", default=",".join(DEFAULT_ALGOS))
    parser.add_argument("--skip-success", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("runs/bench/algos.json"))
    args = parser.parse_args()
    if args.out.is_dir():
        parser.error(f"--out {args.out}: a folder; name the results file")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    figures: dict[str, Any] = {"seconds": args.seconds, "budget": args.budget, "throughput": []}
    algos = [a for a in args.algos.split(",") if a]
    learners = [a for a in algos if a not in REFERENCES]
    print(f"training env steps/s (rollouts + updates), default settings, {args.seconds:g} s each")
    for algo in learners:
        rate, _ = throughput([f"algo={algo}", "train.env_steps=1000000000"], args.seconds)
        print(f"  {algo:<8} {rate:>9,.0f}", flush=True)
        figures["throughput"].append({"algo": algo, "steps_per_s": rate})
    if args.skip_success:
        print(write_results(args.out, {**figures, "tables": result_tables(figures)}))
        return
    print(f"\ntime to greedy success (1,000 episodes), seed 0, budget {args.budget:,} env steps")
    header = "".join(f"  to {level:g}: s / env steps   " for level in LEVELS)
    print(f"  {'algo':<8}{header}final   training s")
    figures["to_success"] = []
    for algo in algos:
        reached, success, seconds = time_to_success(algo, args.budget)
        cells = "".join(
            f"  {reached[lv][0]:>7.0f} / {reached[lv][1]:>10,}  " if lv in reached
            else f"  {'not reached':>20}  "
            for lv in LEVELS
        )  # fmt: skip
        print(f"  {algo:<8}{cells}{success:.3f}   {seconds:.0f}", flush=True)
        figures["to_success"].append({
            "algo": algo, "final_success": success, "train_s": seconds,
            "reached": [{"level": lv, "seconds": reached[lv][0], "env_steps": reached[lv][1]}
                        for lv in LEVELS if lv in reached],
        })  # fmt: skip
    print(write_results(args.out, {**figures, "tables": result_tables(figures)}))


def result_tables(figures: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The docs' tables of a results file: ``algos-throughput`` (each learner's training env
    steps/s) and ``algos-success`` (training seconds and env steps until the greedy success
    first reached each level, the final success and training seconds), for the parts measured."""
    out = {"algos-throughput": table(
        [("algo", "algo", TEXT), ("training env steps/s", "steps_per_s", "{:,.0f}")],
        figures["throughput"],
    )}  # fmt: skip
    if figures.get("to_success"):
        levels = [(f"to {lv:g}: s / env steps", f"to {lv:g}", "{seconds:,.0f} / {env_steps:,}")
                  for lv in LEVELS]  # fmt: skip
        rows = [{**r, **{f"to {hit['level']:g}": hit for hit in r["reached"]}}
                for r in figures["to_success"]]  # fmt: skip
        columns = [("algo", "algo", TEXT), *levels, ("final success", "final_success", "{:.3f}"),
                   ("training s", "train_s", "{:,.0f}")]  # fmt: skip
        out["algos-success"] = table(columns, rows)
    return out


if __name__ == "__main__":
    main()
