"""How far SpreadEnv drifts from mpe2 over whole episodes, by dtype, N and episode length.

    python benchmarks/parity_drift.py [--seeds 20] [--out runs/bench/parity_drift.json]

For each setting, runs mpe2's simple_spread_v3 and SpreadEnv from the same start with the same
random actions, without re-syncing, and prints the largest observation/reward gap over all steps
and seeds, plus the largest gap of single re-synced transitions, and writes them to the results
file ``--out`` (with the command, commit, date and machine) that docs/env.md's ``parity-drift``
table renders.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from spreadlab.analysis.tables import TEXT, table
from spreadlab.common.provenance import write_results
from spreadlab.envs.parity import compare_episode
from spreadlab.envs.spread import SpreadConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="episodes per setting (20)")
    parser.add_argument("--out", type=Path, default=Path("runs/bench/parity_drift.json"))
    args = parser.parse_args()
    if args.out.is_dir():
        parser.error(f"--out {args.out}: a folder; name the results file")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    print("| dtype | N | steps | whole episode, max gap | one transition, max gap |")
    print("|---|---:|---:|---:|---:|")
    for dtype in ("float64", "float32"):
        for n in (1, 2, 3, 5, 10):
            for steps in (25, 100):
                cfg = SpreadConfig(n_agents=n, max_cycles=steps)
                free = [compare_episode(cfg, s, dtype) for s in range(args.seeds)]
                synced = [compare_episode(cfg, s, dtype, resync=True) for s in range(args.seeds)]
                gap = max(max(g.obs, g.reward) for g in free)
                step_gap = max(max(g.obs, g.reward) for g in synced)
                print(f"| {dtype} | {n} | {steps} | {gap:.1e} | {step_gap:.1e} |", flush=True)
                rows.append({"dtype": dtype, "n_agents": n, "steps": steps, "episode_gap": gap,
                             "transition_gap": step_gap})  # fmt: skip
    figures = {"seeds": args.seeds, "drift": rows}
    print(write_results(args.out, {**figures, "tables": result_tables(figures)}))


def result_tables(figures: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The docs' ``parity-drift`` table: the largest observation/reward gap to mpe2 over whole
    free-running episodes, and over single re-synced transitions."""
    columns = [("dtype", "dtype", TEXT), ("N", "n_agents", "{:d}"), ("steps", "steps", "{:d}"),
               ("whole episode, max gap", "episode_gap", "{:.1e}"),
               ("one transition, max gap", "transition_gap", "{:.1e}")]  # fmt: skip
    return {"parity-drift": table(columns, figures["drift"])}


if __name__ == "__main__":
    main()
