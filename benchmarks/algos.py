"""Every algorithm's training throughput and time to success, in one run.

    python benchmarks/algos.py [--seconds 15] [--budget 2000000] [--skip-success]

Prints, measured here one after the other on this machine (nothing else should run beside it):
1. env steps/s of training (rollouts + updates, evaluation excluded) of each learning algorithm
   with its default settings on the default env, over ``--seconds`` after one warm-up iteration;
2. each trained for ``--budget`` env steps (seed 0) with a greedy evaluation of 1,000 episodes
   every ~100,000 env steps: training seconds and env steps until success first reached 0.5, 0.8
   and 0.9, and the final success; the references (scripted, random) for scale.
"""

from __future__ import annotations

import argparse
import math
import time

from spreadlab.compare import DEFAULT_ALGOS, EVAL_EVERY_STEPS, REFERENCES
from spreadlab.config import resolve
from spreadlab.training import build_trainer, evaluate

LEVELS = (0.5, 0.8, 0.9)


def throughput(algo: str, seconds: float) -> float:
    trainer = build_trainer(resolve({}, [f"algo={algo}", "train.env_steps=1000000000"]))
    trainer.iterate()  # compile, allocate
    start, steps0 = time.perf_counter(), trainer.env_steps
    while time.perf_counter() - start < seconds:
        trainer.iterate()
    return (trainer.env_steps - steps0) / (time.perf_counter() - start)


def time_to_success(algo: str, budget: int) -> tuple[dict[float, tuple[float, int]], float, float]:
    """Seconds and env steps to each level, the final success and the training seconds."""
    cfg = resolve({}, [f"algo={algo}", f"train.env_steps={budget}"])
    trainer = build_trainer(cfg)
    every = max(1, round(EVAL_EVERY_STEPS / max(1, trainer.steps_per_iteration)))
    train_time, success = 0.0, math.nan
    reached: dict[float, tuple[float, int]] = {}
    while trainer.iteration < trainer.iterations:
        t0 = time.perf_counter()
        trainer.iterate()
        train_time += time.perf_counter() - t0
        if trainer.iteration % every and trainer.iteration != trainer.iterations:
            continue
        success = evaluate(trainer, cfg, 1000, greedy=True, salt=0)[1]["success"]
        for level in LEVELS:
            if success >= level and level not in reached:
                reached[level] = (train_time, trainer.env_steps)
    return reached, success, train_time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--budget", type=int, default=2_000_000)
    parser.add_argument("--algos", default=",".join(DEFAULT_ALGOS))
    parser.add_argument("--skip-success", action="store_true")
    args = parser.parse_args()
    algos = [a for a in args.algos.split(",") if a]
    learners = [a for a in algos if a not in REFERENCES]
    print(f"training env steps/s (rollouts + updates), default settings, {args.seconds:g} s each")
    for algo in learners:
        print(f"  {algo:<8} {throughput(algo, args.seconds):>9,.0f}", flush=True)
    if args.skip_success:
        return
    print(f"\ntime to greedy success (1,000 episodes), seed 0, budget {args.budget:,} env steps")
    header = "".join(f"  to {level:g}: s / env steps   " for level in LEVELS)
    print(f"  {'algo':<8}{header}final   training s")
    for algo in algos:
        reached, success, seconds = time_to_success(algo, args.budget)
        cells = "".join(
            f"  {reached[lv][0]:>7.0f} / {reached[lv][1]:>10,}  " if lv in reached
            else f"  {'not reached':>20}  "
            for lv in LEVELS
        )  # fmt: skip
        print(f"  {algo:<8}{cells}{success:.3f}   {seconds:.0f}", flush=True)


if __name__ == "__main__":
    main()
