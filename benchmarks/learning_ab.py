"""Does a change alter what a preset learns? Each preset trained both ways, seed by seed.

    python benchmarks/learning_ab.py (--before COMMIT | --set KEY=VALUE [KEY=VALUE ...])
        [--presets fast wide] [--seeds 0 1] [--budgets 3000000 20000000] [--eval-every 10]
        [--episodes 1000] [--speed SECONDS [--rounds 3]] [--out runs/bench/learning_ab.json]

Two sides, for each preset and seed:
- ``--before COMMIT``: the library as it was at COMMIT (its ``src/`` exported from this
  repository's history into a temporary folder) against the working tree's: does a code change
  (a faster update, say) learn what the code before it learnt?
- ``--set KEY=VALUE ...``: the working tree's library without and with those overrides (e.g.
  ``--set algo.compile=true``): does a setting that should only change the speed change the
  learning?
Each run trains in a process of its own (this script, ``--worker``, with the side's library
first on the path: the same measuring code for both), for its budget (one ``--budgets`` entry
per preset), with a greedy check on ``--episodes`` episodes every ``--eval-every`` iterations.
Every check (env steps, training seconds, success), the final success and the training
throughput go to ``--out`` with the command, commit, date and machine (the docs' ``learning-ab``
table). The two sides may compute in another order of float operations, so their runs need not
be bit-equal: the question is whether they learn alike within the spread between seeds. Run it
alone on the machine: the training seconds are wall-clock.

``--speed SECONDS`` asks the other question, how fast: each preset's training env steps/s for
about SECONDS after a warm-up iteration (seed 0, no evaluation), the two sides in turn,
``--rounds`` times, each in a process of its own (the docs' ``speed-ab`` table: each side's rate
in every round, the ratio within each round and its median).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent


def worker(spec: dict[str, Any]) -> None:
    """One run (``spec``: overrides, eval_every, episodes): its curve as one JSON line on stdout,
    progress on stderr. With ``check`` in the spec, only whether this library can run each of
    ``spec["check"]`` (the overrides of every run of its side): imports and settings."""
    import spreadlab
    from spreadlab.config import ConfigError, resolve
    from train_throughput import train_to_success  # the sibling script (same folder)

    if "seconds" in spec:
        from train_throughput import throughput

        rate, steps = throughput(spec["overrides"], spec["seconds"])
        print(json.dumps({"steps_per_s": rate, "env_steps": steps}))
        return
    if "check" in spec:
        for overrides in spec["check"]:
            try:
                resolve({}, overrides)
            except ConfigError as error:
                sys.exit(f"{' '.join(overrides)}: {error}")
        return
    print(f"  library {Path(spreadlab.__file__).parent}", file=sys.stderr, flush=True)
    curve: list[dict[str, float]] = []
    with contextlib.redirect_stdout(sys.stderr):  # the progress lines
        _, success, seconds, steps = train_to_success(
            spec["overrides"], spec["eval_every"], spec["episodes"], progress=True, curve=curve
        )
    print(json.dumps({"env_steps": steps, "train_s": seconds, "final_success": success,
                      "curve": curve}))  # fmt: skip


def export_src(commit: str, into: Path) -> Path:
    """The repository's ``src/`` at ``commit``, written under ``into``; a one-line error if git
    does not know the commit."""
    root = HERE.parent
    archive = into / "src.tar"
    with archive.open("wb") as f:
        done = subprocess.run(["git", "-C", str(root), "archive", commit, "src"], stdout=f,
                              stderr=subprocess.PIPE, text=False)  # fmt: skip
    if done.returncode:
        message = done.stderr.decode(errors="replace").strip().splitlines()
        sys.exit(f"learning_ab.py: --before {commit}: {message[-1] if message else 'git failed'}")
    with tarfile.open(archive) as tar:  # this repository's own files
        if hasattr(tarfile, "data_filter"):  # Python 3.11.4 on
            tar.extractall(into, filter="data")
        else:
            tar.extractall(into)
    return into / "src"


def in_process(src: Path, spec: dict[str, Any], stderr: int | None = None) -> Any:
    """This script as a worker (``spec``), ``src``'s library first on its path."""
    path = os.pathsep.join(p for p in (str(src), os.environ.get("PYTHONPATH")) if p)
    return subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(spec)],
        env={**os.environ, "PYTHONPATH": path}, stdout=subprocess.PIPE, stderr=stderr,
        text=True, check=False,
    )  # fmt: skip


def check_side(side: str, src: Path, runs: list[list[str]]) -> None:
    """Every run of a side can start with its library (found before an hour of runs, not in)."""
    done = in_process(src, {"check": runs}, stderr=subprocess.PIPE)
    if done.returncode:
        lines = done.stderr.strip().splitlines()
        sys.exit(f"learning_ab.py: {side} cannot run: {lines[-1] if lines else 'it failed'}")


def run_side(src: Path, overrides: list[str], eval_every: int, episodes: int) -> dict[str, Any]:
    return run_spec(src, {"overrides": overrides, "eval_every": eval_every, "episodes": episodes})


def run_spec(src: Path, spec: dict[str, Any]) -> dict[str, Any]:
    overrides = spec["overrides"]
    done = in_process(src, spec)
    if done.returncode:
        sys.exit(f"learning_ab.py: a run failed (exit {done.returncode}): {' '.join(overrides)}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sides = parser.add_mutually_exclusive_group(required=True)
    sides.add_argument("--before", metavar="COMMIT", help="the library at COMMIT against now")
    sides.add_argument("--set", nargs="+", metavar="KEY=VALUE", help="now, without and with these")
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
        "--speed",
        type=float,
        metavar="SECONDS",
        help="measure env steps/s for this long per run instead of learning",
    )
    parser.add_argument("--rounds", type=int, default=3, help="with --speed: rounds (3)")
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("runs/bench/learning_ab.json"),
        help="the results file (runs/bench/learning_ab.json)",
    )
    args = parser.parse_args()
    if len(args.budgets) != len(args.presets):
        parser.error(f"--budgets: {len(args.presets)} presets need as many budgets")
    if args.out.is_dir():
        parser.error(f"--out {args.out}: a folder; name the results file")
    from spreadlab.common.provenance import write_results

    now = HERE.parent / "src"  # this checkout's library, whatever the interpreter imports first
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="learning_ab-") as tmp:
        plan: list[tuple[str, Path, list[str]]]  # (side, its library, its extra overrides)
        if args.before:
            before_src = export_src(args.before, Path(tmp))
            plan = [(f"before ({args.before})", before_src, []), ("now", now, [])]
        else:
            plan = [("without", now, []), (f"with {' '.join(args.set)}", now, list(args.set))]
        planned = [(preset, seed, budget)
                   for preset, budget in zip(args.presets, args.budgets, strict=True)
                   for seed in args.seeds]  # fmt: skip

        def settings(preset: str, seed: int, budget: int, extra: list[str]) -> list[str]:
            return [f"preset={preset}", f"seed={seed}", f"train.env_steps={budget}", *extra]

        for variant, src, extra in plan:  # every run of each side can start, before any trains
            check_side(variant, src, [settings(*run, extra) for run in planned])
        runs: list[dict[str, Any]] = []
        if args.speed:
            for round_ in range(1, args.rounds + 1):
                for preset, budget in zip(args.presets, args.budgets, strict=True):
                    for variant, src, extra in plan:
                        overrides = settings(preset, 0, budget, extra)
                        print(f"round {round_}, {preset}, {variant}", flush=True)
                        spec = {"overrides": overrides, "seconds": args.speed}
                        run = run_spec(src, spec)
                        print(f"  {run['steps_per_s']:,.0f} env steps/s", flush=True)
                        runs.append({"preset": preset, "variant": variant, "round": round_,
                                     "overrides": overrides, **run})  # fmt: skip
            planned = []
        for preset, seed, budget in planned:
            for variant, src, extra in plan:
                overrides = settings(preset, seed, budget, extra)
                print(f"{preset} preset, seed {seed}, {variant}, {budget:,} env steps", flush=True)
                run = run_side(src, overrides, args.eval_every, args.episodes)
                runs.append({"preset": preset, "seed": seed, "variant": variant,
                             "overrides": overrides, **run,
                             "steps_per_s": run["env_steps"] / run["train_s"]})  # fmt: skip
    figures = {"before": args.before, "set": args.set, "eval_every": args.eval_every,
               "episodes": args.episodes, "speed_s": args.speed, "runs": runs}  # fmt: skip
    figures["tables"] = result_tables(figures)
    print(write_results(args.out, figures))


FRACTIONS = (0.25, 0.5, 1.0)
"""Where the ``learning-ab`` table reads each curve: the last check at or before these shares of
the budget."""


def result_tables(figures: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The docs' table of a results file: ``speed-ab`` for a ``--speed`` run, else
    ``learning-ab``."""
    if figures.get("speed_s"):
        return {"speed-ab": speed_table(figures["runs"])}
    return {"learning-ab": learning_table(figures["runs"])}


def learning_table(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Each preset and seed trained both ways: the greedy success at shares of the budget, the
    first check at 0.8, training seconds and env steps/s."""
    from spreadlab.analysis.tables import TEXT, table

    rows = []
    for r in runs:
        row = {k: r[k] for k in ("preset", "seed", "variant", "env_steps", "train_s")}
        for share in FRACTIONS:
            seen = [c for c in r["curve"] if c["env_steps"] <= share * r["env_steps"]]
            row[f"at {share:.0%}"] = seen[-1]["success"] if seen else None
        first = next((c for c in r["curve"] if (c["success"] or 0.0) >= 0.8), None)
        row["first"] = "not reached" if first is None else first["env_steps"]
        rows.append({**row, "steps_per_s": r["steps_per_s"]})
    columns = [("preset", "preset", TEXT), ("seed", "seed", "{:d}"), ("trained", "variant", TEXT),
               ("env steps", "env_steps", "{:,}"),
               *((f"success at {f:.0%}", f"at {f:.0%}", "{:.3f}") for f in FRACTIONS),
               ("first >= 0.8 (env steps)", "first", "{:,}"), ("training s", "train_s", "{:,.0f}"),
               ("env steps/s", "steps_per_s", "{:,.0f}")]  # fmt: skip
    return table(columns, rows)


def speed_table(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Each preset's training env steps/s on both sides in every round, and the second side's
    ratio to the first within each round and its median (the machine drifts between rounds: a
    ratio within a round compares like with like)."""
    from spreadlab.analysis.tables import TEXT, table

    rows = []
    for preset in dict.fromkeys(r["preset"] for r in runs):
        mine = [r for r in runs if r["preset"] == preset]
        variants = list(dict.fromkeys(r["variant"] for r in mine))
        rates = {v: {r["round"]: r["steps_per_s"] for r in mine if r["variant"] == v}
                 for v in variants}  # fmt: skip
        first = rates[variants[0]]
        for v in variants:
            rounds = sorted(k for k in rates[v] if k in first)
            ratios = [rates[v][k] / first[k] for k in rounds]
            rows.append({"preset": preset, "variant": v,
                         "rates": ", ".join(f"{rates[v][k]:,.0f}" for k in rounds),
                         "ratios": ", ".join(f"{x:.2f}" for x in ratios),
                         "median": statistics.median(ratios) if ratios else None})  # fmt: skip
    columns = [("preset", "preset", TEXT), ("trained", "variant", TEXT),
               ("env steps/s in each round", "rates", TEXT),
               ("x first side in each round", "ratios", TEXT),
               ("x first side, median round", "median", "{:.2f}")]  # fmt: skip
    return table(columns, rows)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--worker"]:  # one run, in its own process (run_side)
        worker(json.loads(sys.argv[2]))
    else:
        main()
