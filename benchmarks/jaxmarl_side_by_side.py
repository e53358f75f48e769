"""Training speed like with like: JaxMARL's IPPO-FF and spreadlab's IPPO on the same schedule, one
right after the other, with their ratio.

    bash benchmarks/jaxmarl/setup.sh      # once: .venv-jaxmarl (JAX and JaxMARL 0.2.0)
    python benchmarks/jaxmarl_side_by_side.py --jaxmarl-src PATH [--schedules wide fast jaxmarl]
        [--seconds 30] [--rounds 1] [--out runs/bench/jaxmarl.json]

``PATH`` is a JaxMARL source checkout (``git clone https://github.com/FLAIROx/JaxMARL``): its IPPO
baseline, ``baselines/IPPO/ippo_ff_mpe.py``, ships in neither JaxMARL's wheel nor its sdist, and
it is run unchanged from there (benchmarks/jaxmarl/ippo_ff.py, in .venv-jaxmarl).

A schedule is envs x rollout steps per update, epochs x minibatches per update, and the lr:
``wide`` and ``fast`` are those of spreadlab's presets (read from its config), ``jaxmarl`` is the
baseline's own default (16 envs x 128 steps, 4 x 4, lr 2.5e-4). For each schedule every system
trains the same number of updates (as many as spreadlab's preset fits in ``--seconds``), after
compiling: JaxMARL's train function compiled ahead of time, spreadlab's first update
(torch.compile, buffers) run before the clock starts. Each figure is joint env steps per second
of training (rollouts and updates, no evaluation). spreadlab runs its preset as it is (a critic
per agent on the joint view; compiled, as ``algo.compile=auto`` compiles a run this long),
eager (``algo.compile=false``), and with JaxMARL's networks (2 x 64 tanh, the critic on the
agent's own observation).
Nothing else should run beside it: the figures are wall-clock. Prints each row as it is measured
and writes the results file ``--out`` (with the command, commit, date, machine and the JaxMARL
checkout's commit), which the docs' ``jaxmarl`` table renders.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from spreadlab.analysis.tables import TEXT, table
from spreadlab.common import memory
from spreadlab.common.provenance import write_results
from spreadlab.config import ConfigError, resolve
from spreadlab.training import build_trainer

ROOT = Path(__file__).resolve().parent.parent
PEER_PYTHON = ROOT / ".venv-jaxmarl" / "bin" / "python"
PEER_SCRIPT = ROOT / "benchmarks" / "jaxmarl" / "ippo_ff.py"

JAXMARL_DEFAULT = {
    "num_envs": 16, "rollout_steps": 128, "epochs": 4, "minibatches": 4, "lr": 2.5e-4,
}  # fmt: skip
"""The schedule in JaxMARL's baselines/IPPO/config/ippo_ff_mpe.yaml (checked against the checkout
at run time)."""


JAXMARL_NETS = [
    "algo.centralized_critic=false", "algo.critic_heads=false", "algo.hidden=64",
    "algo.layers=2", "algo.activation=tanh",
]  # fmt: skip
"""JaxMARL's IPPO-FF networks: an actor and a critic of 2 x 64 tanh, the critic on the agent's own
observation."""
VARIANTS = [
    ("eager (algo.compile=false)", ["algo.compile=false"]),
    ("JaxMARL's networks (2 x 64, critic on own obs)", JAXMARL_NETS),
]
"""spreadlab's other rows of each schedule: eager, and with JaxMARL's networks."""


def preset_schedule(preset: str) -> dict[str, Any]:
    """A spreadlab preset's schedule, from its config."""
    algo = resolve({}, [f"preset={preset}"]).algo
    keys = ("num_envs", "rollout_steps", "epochs", "minibatches", "lr")
    return {key: getattr(algo, key) for key in keys}


def base_overrides(name: str) -> list[str]:
    """spreadlab's settings for schedule ``name``: its preset (the fast one for JaxMARL's default)
    with the schedule's keys."""
    schedule = JAXMARL_DEFAULT if name == "jaxmarl" else preset_schedule(name)
    preset = "fast" if name == "jaxmarl" else name
    return [f"preset={preset}", *(f"algo.{key}={value}" for key, value in schedule.items())]


def spreadlab_rate(
    overrides: list[str], updates: int | None = None, seconds: float | None = None
) -> dict[str, Any]:
    """Train ``updates`` iterations, or as many as fit in about ``seconds``, after a first,
    untimed one: env steps/s of training."""
    cfg = resolve({}, [*overrides, "train.env_steps=1000000000000"])
    trainer = build_trainer(cfg)
    start = time.perf_counter()
    trainer.iterate()  # compile, allocate
    first_s = time.perf_counter() - start
    steps0, done, start = trainer.env_steps, 0, time.perf_counter()
    while done < (updates or 1) or (seconds is not None and time.perf_counter() - start < seconds):
        trainer.iterate()
        done += 1
        if updates is not None and done == updates:
            break
    train_s = time.perf_counter() - start
    steps = trainer.env_steps - steps0
    return {"env_steps": steps, "updates": done, "train_s": train_s,
            "steps_per_s": steps / train_s, "first_update_s": first_s,
            "overrides": overrides}  # fmt: skip


def jaxmarl_rate(src: Path, schedule: dict[str, Any], updates: int) -> dict[str, Any]:
    """JaxMARL's IPPO-FF for ``updates`` updates of ``schedule``, in its own process and env."""
    command = [
        str(PEER_PYTHON), str(PEER_SCRIPT), "--jaxmarl-src", str(src),
        "--num-envs", str(schedule["num_envs"]), "--num-steps", str(schedule["rollout_steps"]),
        "--epochs", str(schedule["epochs"]), "--minibatches", str(schedule["minibatches"]),
        "--lr", str(schedule["lr"]), "--updates", str(updates),
    ]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True)
    lines = done.stdout.strip().splitlines()
    if done.returncode or not lines:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise SystemExit(f"jaxmarl_side_by_side.py: JaxMARL's run failed: {tail}")
    return dict(json.loads(lines[-1]))


def checkout_commit(src: Path) -> str:
    done = subprocess.run(["git", "-C", str(src), "rev-parse", "HEAD"], capture_output=True,
                          text=True)  # fmt: skip
    return done.stdout.strip() if done.returncode == 0 else "unknown (not a git checkout)"


def check_default(src: Path) -> None:
    """Refuse a checkout whose baseline default is not the schedule the ``jaxmarl`` row names."""
    text = (src / "baselines" / "IPPO" / "config" / "ippo_ff_mpe.yaml").read_text()
    keys = {"NUM_ENVS": "num_envs", "NUM_STEPS": "rollout_steps", "UPDATE_EPOCHS": "epochs",
            "NUM_MINIBATCHES": "minibatches", "LR": "lr"}  # fmt: skip
    found: dict[str, float] = {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip().strip('"') in keys and value.strip():
            found[keys[key.strip().strip('"')]] = float(value.split("#")[0])
    if found != {k: float(v) for k, v in JAXMARL_DEFAULT.items()}:
        raise SystemExit(
            f"jaxmarl_side_by_side.py: {src}'s ippo_ff_mpe.yaml has schedule {found}, not "
            f"{JAXMARL_DEFAULT}: leave the 'jaxmarl' schedule out"
        )


def main() -> None:
    memory.keep_freed_memory()  # as `spreadlab train` does: the speed measured is its speed
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jaxmarl-src", type=Path, required=True, help="a JaxMARL checkout")
    parser.add_argument(
        "--schedules", nargs="+", default=["wide", "fast", "jaxmarl"],
        choices=["wide", "fast", "jaxmarl"], help="the schedules compared (all three)",
    )  # fmt: skip
    parser.add_argument("--seconds", type=float, default=30.0,
                        help="about how long spreadlab's first row of a schedule trains; every "
                        "system then trains its number of updates (30)")  # fmt: skip
    parser.add_argument("--rounds", type=int, default=1,
                        help="times every row is measured, in turn; each system's figure is "
                        "its median round's, the upper one for an even count (1)")  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("runs/bench/jaxmarl.json"),
                        help="the results file (runs/bench/jaxmarl.json)")  # fmt: skip
    args = parser.parse_args()
    script = args.jaxmarl_src / "baselines" / "IPPO" / "ippo_ff_mpe.py"
    if not script.is_file():
        parser.error(f"--jaxmarl-src {args.jaxmarl_src}: no baselines/IPPO/ippo_ff_mpe.py there")
    if not PEER_PYTHON.is_file():
        parser.error("no .venv-jaxmarl: run bash benchmarks/jaxmarl/setup.sh first")
    if not args.seconds > 0:
        parser.error("--seconds must be > 0")
    if args.rounds < 1:
        parser.error("--rounds must be >= 1")
    if args.out.is_dir():
        parser.error(f"--out {args.out}: a folder; name the results file")
    if "jaxmarl" in args.schedules:
        check_default(args.jaxmarl_src)
    for name in args.schedules:  # every row's settings resolve before anything is measured
        for _, extra in [("", []), *VARIANTS]:
            try:
                resolve({}, [*base_overrides(name), *extra])
            except ConfigError as err:
                parser.error(f"schedule {name}: {err}")
    args.out.parent.mkdir(parents=True, exist_ok=True)

    rows: list[dict[str, Any]] = []
    print("| schedule | round | system | env steps timed | training env steps/s | x JaxMARL |")
    print("|---|---:|---|---:|---:|---:|", flush=True)
    for name in args.schedules:
        schedule = JAXMARL_DEFAULT if name == "jaxmarl" else preset_schedule(name)
        base = base_overrides(name)
        label = f"spreadlab preset={name}" if name != "jaxmarl" else "spreadlab"
        runs = [(label, base)] + [(f"{label}, {what}", [*base, *extra]) for what, extra in VARIANTS]
        # The first spreadlab row of the first round sets the env steps (about --seconds of
        # it); every other row, JaxMARL's included, trains the same number of updates. Rounds
        # repeat the rows in turn, so a slow spell of this VM falls on every system alike.
        updates: int | None = None
        measured: dict[str, list[dict[str, Any]]] = {}
        for round_ in range(1, args.rounds + 1):
            for i, (system, overrides) in enumerate(runs):
                if updates is None:
                    figures = spreadlab_rate(overrides, seconds=args.seconds)
                    updates = int(figures["updates"])
                else:
                    figures = spreadlab_rate(overrides, updates)
                measured.setdefault(system, []).append(figures)
                if i == 0:  # JaxMARL right after spreadlab's first row
                    peer_runs = measured.setdefault("JaxMARL IPPO-FF", [])
                    peer_runs.append(jaxmarl_rate(args.jaxmarl_src, schedule, updates))
            peer_rate = peer_runs[-1]["steps_per_s"]
            for system in ["JaxMARL IPPO-FF", *(r[0] for r in runs)]:
                figures = measured[system][-1]
                print(f"| {name} | {round_} | {system} | {figures['env_steps']:,} | "
                      f"{figures['steps_per_s']:,.0f} | "
                      f"{figures['steps_per_s'] / peer_rate:.2f} |", flush=True)  # fmt: skip
        systems = []
        for system in ["JaxMARL IPPO-FF", *(r[0] for r in runs)]:
            rates = [figures["steps_per_s"] for figures in measured[system]]
            median = sorted(rates)[len(rates) // 2]  # a measured round's (odd rounds: the median)
            chosen = measured[system][rates.index(median)]
            systems.append({"system": system, **chosen, "rounds_steps_per_s": rates})
        rows.append({"schedule": name, **schedule, "updates": updates, "systems": systems})
    figures = {"rows": rows, "jaxmarl_src_commit": checkout_commit(args.jaxmarl_src),
               "seconds": args.seconds, "rounds": args.rounds}  # fmt: skip
    # The checkout is wherever the reader keeps theirs: the command names it as a variable.
    argv = [a if a != str(args.jaxmarl_src) else "$JAXMARL_SRC" for a in sys.argv]
    figures["tables"] = result_tables(figures)
    print(write_results(args.out, figures, argv=argv))


def result_tables(figures: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The docs' ``jaxmarl`` table: per schedule, JaxMARL's IPPO-FF and spreadlab's training env
    steps/s over the same env steps, and each row's ratio to JaxMARL's: each system's median
    round, and (measured in several rounds) the ratio in every round."""
    rounds = int(figures.get("rounds", 1))
    rows = []
    for row in figures["rows"]:
        shape = (f"{row['num_envs']:,} x {row['rollout_steps']}, {row['epochs']} x "
                 f"{row['minibatches']}, {row['lr']:g}")  # fmt: skip
        peer = row["systems"][0]
        for system in row["systems"]:
            pairs = zip(system["rounds_steps_per_s"], peer["rounds_steps_per_s"], strict=True)
            ratios = ", ".join(f"{mine / theirs:.2f}" for mine, theirs in pairs)
            rows.append({"schedule": row["schedule"], "shape": shape, "system": system["system"],
                         "env_steps": system["env_steps"], "steps_per_s": system["steps_per_s"],
                         "ratio": system["steps_per_s"] / peer["steps_per_s"],
                         "rounds": ratios})  # fmt: skip
    columns = [("schedule", "schedule", TEXT),
               ("envs x steps, epochs x minibatches, lr", "shape", TEXT),
               ("system", "system", TEXT), ("env steps timed", "env_steps", "{:,}"),
               ("training env steps/s", "steps_per_s", "{:,.0f}"),
               ("x JaxMARL", "ratio", "{:.2f}")]  # fmt: skip
    if rounds > 1:
        columns.append(("x JaxMARL in each round", "rounds", TEXT))
    return {"jaxmarl": table(columns, rows)}


if __name__ == "__main__":
    main()
