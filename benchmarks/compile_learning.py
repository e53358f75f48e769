"""Does ``algo.compile`` change what a preset learns? Each preset trained eager and compiled.

    python benchmarks/compile_learning.py [--presets fast wide] [--seeds 0 1]
        [--budgets 3000000 20000000] [--eval-every 10] [--episodes 1000]
        [--out runs/bench/compile_learning.json]

For each preset and seed, trains the preset with ``algo.compile=false`` and then ``true`` for its
budget (one ``--budgets`` entry per preset), checks the greedy success on ``--episodes`` episodes
every ``--eval-every`` iterations, and writes every check (env steps, training seconds, success),
the final success and the training throughput to ``--out`` with the command, commit, date and
machine (the docs' ``compile-learning`` table). The compiled passes compute the same functions in
another order of float operations (and tanh through the sigmoid), so the runs are not bit-equal:
the question is whether they learn alike within the spread between seeds. Run it alone on the
machine: the training seconds are wall-clock.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from spreadlab.common.provenance import write_results
from train_throughput import train_to_success  # the sibling script (same folder)

VARIANTS = (("eager", "false"), ("compiled", "true"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["fast", "wide"], help="(fast wide)")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1], help="(0 1)")
    parser.add_argument(
        "--budgets",
        nargs="+",
        type=int,
        default=[3_000_000, 20_000_000],
        help="env steps per run, one per preset (3,000,000 20,000,000: past where each "
        "reached 0.8 at seeds 0 and 1)",
    )
    parser.add_argument("--eval-every", type=int, default=10, help="iterations between checks")
    parser.add_argument("--episodes", type=int, default=1000, help="evaluation episodes")
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("runs/bench/compile_learning.json"),
        help="the results file (runs/bench/compile_learning.json)",
    )
    args = parser.parse_args()
    if len(args.budgets) != len(args.presets):
        parser.error(f"--budgets: {len(args.presets)} presets need as many budgets")
    if args.out.is_dir():
        parser.error(f"--out {args.out}: a folder; name the results file")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    runs: list[dict[str, Any]] = []
    for preset, budget in zip(args.presets, args.budgets, strict=True):
        for seed in args.seeds:
            for variant, flag in VARIANTS:
                print(f"{preset} preset, seed {seed}, {variant}, {budget:,} env steps", flush=True)
                overrides = [
                    f"preset={preset}", f"seed={seed}", f"algo.compile={flag}",
                    f"train.env_steps={budget}",
                ]  # fmt: skip
                curve: list[dict[str, float]] = []
                _, success, seconds, steps = train_to_success(
                    overrides, args.eval_every, args.episodes, progress=True, curve=curve
                )
                runs.append({
                    "preset": preset, "seed": seed, "variant": variant, "overrides": overrides,
                    "env_steps": steps, "train_s": seconds, "steps_per_s": steps / seconds,
                    "final_success": success, "curve": curve,
                })  # fmt: skip
    figures = {"eval_every": args.eval_every, "episodes": args.episodes, "runs": runs}
    print(write_results(args.out, figures))


if __name__ == "__main__":
    main()
