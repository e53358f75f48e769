"""BenchMARL on spreadlab's env, BenchMARL on VMAS, and spreadlab, side by side in one run.

    bash benchmarks/benchmarl/setup.sh     # once: .venv-benchmarl (BenchMARL needs its own env)
    .venv-benchmarl/bin/python benchmarks/benchmarl_side_by_side.py [--env-steps 2000000]
        [--seeds 0 1] [--episodes 500] [--runs NAME ...] [--jobs 1]
        [--out runs/bench/benchmarl.json]

Trains, one after the other on this machine (or ``--jobs`` at a time; nothing else should run
beside it), for the same env steps and seeds:

* BenchMARL 1.5.2's MAPPO and IPPO on spreadlab's env (``spreadlab.envs.benchmarl``, the batched
  ``SpreadEnv`` through TorchRL);
* the same two on BenchMARL's own VMAS simple_spread (3 agents, 25-step episodes here, where
  BenchMARL's task file says 100, so that episodes and success mean what they mean on mpe2);
* spreadlab's own IPPO and MAPPO, and its IPPO with the entities in index order (as BenchMARL's
  networks see them);

and, named with ``--runs`` (``OFF_POLICY_RUNS``), BenchMARL's QMIX, VDN, IQL and MADDPG on
spreadlab's env with BenchMARL's own defaults (experiment, algorithm and model files: replay,
optimizer steps per batch, exploration, lr, a 2 x 256 tanh MLP), beside spreadlab's four with
their own tuned defaults, as ``spreadlab compare`` trains them. BenchMARL's MADDPG acts with
continuous forces (it has no discrete form), the others in the 5 discrete moves.

Every on-policy run has the schedule of spreadlab's fast preset (MAPPO's own defaults, chosen by
its search, differ: its runs here are given the fast preset's), read from its config (envs x
rollout steps per batch, epochs, minibatches, lr, gamma, GAE lambda, clip, entropy, a 2 x 64
tanh MLP), and discrete actions. BenchMARL keeps its own losses, networks and the rest of its
defaults. Frames/s is joint env steps per second of training (collection and updates; no
evaluation runs during training). Every policy is then scored greedily on ``--episodes`` fresh
episodes: on spreadlab's env with spreadlab's evaluation (``rollout_episodes``: the same
episodes for every policy of a seed), on VMAS from the final positions with the same success and
coverage definitions (docs/metrics.md). Prints each run as it ends and writes the results file
``--out``, which the docs' ``benchmarl`` table renders. ``--jobs N`` trains N runs at a time,
each in a process of its own on its share of the cores (the speeds are then a share's). Rerun
the same command after a stop: the runs already in ``--out`` (same schedule, env steps, episodes
and jobs) are kept, the others trained.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import multiprocessing
import signal
import sys
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np
import torch

from spreadlab.analysis.tables import TEXT, table
from spreadlab.common import memory
from spreadlab.common.provenance import COMMIT_AT_START, cpu_count, timestamp, write_results
from spreadlab.config import resolve
from spreadlab.envs.config import SpreadConfig
from spreadlab.eval.metrics import DELTA, compute_metrics, coverage_at, is_success
from spreadlab.eval.rollout import EVAL_SEED_OFFSET, rollout_episodes
from spreadlab.training import build_trainer, evaluate

RUNS = {
    "benchmarl-mappo-spreadlab": ("benchmarl", "mappo", "spreadlab"),
    "benchmarl-ippo-spreadlab": ("benchmarl", "ippo", "spreadlab"),
    "benchmarl-mappo-vmas": ("benchmarl", "mappo", "vmas"),
    "benchmarl-ippo-vmas": ("benchmarl", "ippo", "vmas"),
    "spreadlab-ippo": ("spreadlab", "ippo", "spreadlab"),
    "spreadlab-mappo": ("spreadlab", "mappo", "spreadlab"),
    "spreadlab-ippo-index-order": ("spreadlab", "ippo", "spreadlab"),
}
OFF_POLICY = ("qmix", "vdn", "iql", "maddpg")
"""The off-policy learners: each system's own defaults, not the fast preset's schedule."""
OFF_POLICY_RUNS = {
    **{f"benchmarl-{a}-spreadlab": ("benchmarl", a, "spreadlab") for a in OFF_POLICY},
    **{f"spreadlab-{a}": ("spreadlab", a, "spreadlab") for a in OFF_POLICY},
}
"""BenchMARL's QMIX, VDN, IQL and MADDPG on spreadlab's env with BenchMARL's own off-policy
defaults (its experiment, algorithm and model files), beside spreadlab's with its own (the
tuned defaults that ``spreadlab compare`` trains)."""
SETTINGS = {"spreadlab-ippo-index-order": ["algo.sort_entities=false"]}
"""spreadlab's runs with more than the schedule: IPPO seeing the entities in index order, as
BenchMARL's networks do (spreadlab's sort them nearest first by default)."""
LABELS = {
    "spreadlab-ippo-index-order": "ippo, entities in index order",
    "benchmarl-maddpg-spreadlab": "maddpg, continuous forces",
}


def fast_schedule() -> dict[str, Any]:
    """The fast preset's schedule, from spreadlab's own config (not a copy of its numbers)."""
    algo = resolve({}, ["preset=fast"]).algo
    return {
        "num_envs": algo.num_envs,
        "rollout_steps": algo.rollout_steps,
        "epochs": algo.epochs,
        "minibatches": algo.minibatches,
        "lr": algo.lr,
        "gamma": algo.gamma,
        "gae_lambda": algo.gae_lambda,
        "clip": algo.clip,
        "entropy_coef": algo.entropy_coef,
        "hidden": [algo.hidden] * algo.layers,
        "activation": algo.activation,
    }


def benchmarl_experiment(
    algo: str, env: str, seed: int, env_steps: int, schedule: dict[str, Any], folder: Path
) -> Any:
    from benchmarl.algorithms import IppoConfig, MappoConfig
    from benchmarl.environments import VmasTask
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig

    from spreadlab.envs.benchmarl import spread_task

    if algo in OFF_POLICY:
        return off_policy_experiment(algo, seed, env_steps, folder)
    if schedule["activation"] != "tanh":
        raise ValueError(f"no BenchMARL twin for activation {schedule['activation']!r}")
    batch = schedule["num_envs"] * schedule["rollout_steps"]
    cfg = ExperimentConfig.get_from_yaml()
    cfg.on_policy_collected_frames_per_batch = batch
    cfg.on_policy_n_envs_per_worker = schedule["num_envs"]
    cfg.on_policy_n_minibatch_iters = schedule["epochs"]
    cfg.on_policy_minibatch_size = batch // schedule["minibatches"]
    cfg.lr = schedule["lr"]
    cfg.gamma = schedule["gamma"]
    cfg.prefer_continuous_actions = False
    quiet(cfg, env_steps, folder)
    algo_cfg = (MappoConfig if algo == "mappo" else IppoConfig).get_from_yaml()
    algo_cfg.clip_epsilon = schedule["clip"]
    algo_cfg.entropy_coef = schedule["entropy_coef"]
    algo_cfg.lmbda = schedule["gae_lambda"]
    model = MlpConfig.get_from_yaml()
    model.num_cells = list(schedule["hidden"])
    if env == "spreadlab":
        task = spread_task()
    else:
        task = VmasTask.SIMPLE_SPREAD.get_from_yaml()
        task.config.update(max_steps=SpreadConfig().max_cycles, n_agents=SpreadConfig().n_agents)
    return Experiment(task=task, algorithm_config=algo_cfg, model_config=model,
                      critic_model_config=model, seed=seed, config=cfg)  # fmt: skip


def quiet(cfg: Any, env_steps: int, folder: Path) -> None:
    """An experiment config that trains ``env_steps`` on the CPU and writes nothing but its
    folder: no evaluation, rendering, loggers or checkpoints (spreadlab scores the policy)."""
    cfg.max_n_frames = env_steps
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.evaluation = False
    cfg.render = False
    cfg.loggers = []
    cfg.create_json = False
    cfg.checkpoint_at_end = False
    cfg.checkpoint_interval = 0
    folder.mkdir(parents=True, exist_ok=True)
    cfg.save_folder = str(folder)


def off_policy_experiment(algo: str, seed: int, env_steps: int, folder: Path) -> Any:
    """BenchMARL's ``algo`` on spreadlab's env with BenchMARL's own defaults (experiment,
    algorithm, an MLP actor and critic), discrete actions where the algorithm has them."""
    from benchmarl.algorithms import IqlConfig, MaddpgConfig, QmixConfig, VdnConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig

    from spreadlab.envs.benchmarl import spread_task

    configs = {"qmix": QmixConfig, "vdn": VdnConfig, "iql": IqlConfig, "maddpg": MaddpgConfig}
    cfg = ExperimentConfig.get_from_yaml()
    quiet(cfg, env_steps, folder)
    cfg.prefer_continuous_actions = False  # as spreadlab's learners: the 5 discrete moves
    model = MlpConfig.get_from_yaml()
    return Experiment(task=spread_task(), algorithm_config=configs[algo].get_from_yaml(),
                      model_config=model, critic_model_config=model, seed=seed,
                      config=cfg)  # fmt: skip


def greedy(policy: Any) -> Any:
    """BenchMARL's policy as a deterministic ``obs [E, N, D] -> actions [E, N]``."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    def act(obs: torch.Tensor) -> tuple[torch.Tensor, None]:
        td = TensorDict(
            {"agents": TensorDict({"observation": obs}, batch_size=obs.shape[:2])},
            batch_size=obs.shape[:1],
        )
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            return policy(td)["agents", "action"], None

    return act


def score_on_spreadlab(
    act: Any, seed: int, episodes: int, continuous: bool = False
) -> dict[str, float]:
    """spreadlab's greedy evaluation: ``episodes`` fresh episodes of ``seed``, the same for every
    policy of that seed (in the 5 discrete moves, or as forces with ``continuous``)."""
    cfg = SpreadConfig(continuous_actions=continuous)
    summary = compute_metrics(rollout_episodes(act, cfg, episodes, seed=seed)).summary()
    return {k: summary[k] for k in ("success", "coverage", "agent_return")}


def score_on_vmas(act: Any, seed: int, episodes: int) -> dict[str, float]:
    """Final positions after 25 greedy steps in ``episodes`` VMAS worlds, scored as ours."""
    from torchrl.envs.libs.vmas import VmasEnv
    from torchrl.envs.utils import step_mdp

    cfg = SpreadConfig()
    env = VmasEnv("simple_spread", num_envs=episodes, continuous_actions=False,
                  categorical_actions=True, seed=seed + EVAL_SEED_OFFSET,
                  max_steps=cfg.max_cycles, n_agents=cfg.n_agents, obs_agents=True)  # fmt: skip
    td = env.reset()
    returns = torch.zeros(episodes, cfg.n_agents)
    for _ in range(cfg.max_cycles):
        td.set(("agents", "action"), act(td["agents", "observation"])[0])
        td = env.step(td)
        returns += td["next", "agents", "reward"][..., 0]
        td = step_mdp(td)
    world = env._env.world
    agents = torch.stack([a.state.pos for a in world.agents], dim=1).numpy()  # [E, N, 2]
    landmarks = torch.stack([m.state.pos for m in world.landmarks], dim=1).numpy()  # [E, L, 2]
    dist = np.linalg.norm(agents[:, :, None] - landmarks[:, None], axis=-1)  # [E, N, L]
    return {
        "success": float(np.mean([is_success(d, DELTA) for d in dist])),
        "coverage": float(np.mean([coverage_at(d, DELTA) for d in dist])),
        "agent_return": float(returns.mean()),
    }


def run_benchmarl(
    algo: str, env: str, seed: int, env_steps: int, episodes: int, schedule: dict[str, Any],
    folder: Path,
) -> dict[str, Any]:  # fmt: skip
    experiment = benchmarl_experiment(algo, env, seed, env_steps, schedule, folder)
    start = time.perf_counter()
    experiment.run()
    seconds = time.perf_counter() - start
    act = greedy(experiment.policy)
    if env == "spreadlab":
        continuous = experiment.continuous_actions  # BenchMARL's MADDPG has no discrete form
        scores = score_on_spreadlab(act, seed, episodes, continuous)
    else:
        scores = score_on_vmas(act, seed, episodes)
    return {"env_steps": int(experiment.total_frames), "train_seconds": seconds, **scores}


def schedule_overrides(schedule: dict[str, Any]) -> list[str]:
    """``schedule`` as spreadlab settings, so that a learner whose defaults differ from the fast
    preset's (MAPPO's, chosen by its search) trains on the schedule BenchMARL's runs get."""
    keys = ("num_envs", "rollout_steps", "epochs", "minibatches", "lr", "gamma", "gae_lambda",
            "clip", "entropy_coef", "activation")  # fmt: skip
    hidden = schedule["hidden"]
    return [*(f"algo.{k}={schedule[k]}" for k in keys), f"algo.hidden={hidden[0]}",
            f"algo.layers={len(hidden)}"]  # fmt: skip


def spreadlab_settings(
    algo: str, schedule: dict[str, Any], extra: list[str] | None = None
) -> list[str]:
    """spreadlab's settings for a run of ``algo``: an on-policy learner on ``schedule`` (BenchMARL's
    runs get the same), an off-policy one with its own tuned defaults (as ``spreadlab compare``
    trains it: BenchMARL's off-policy runs keep BenchMARL's own), then ``extra``."""
    own = algo in OFF_POLICY
    return [f"algo.name={algo}", *([] if own else schedule_overrides(schedule)), *(extra or [])]


def run_spreadlab(
    algo: str, seed: int, env_steps: int, episodes: int, schedule: dict[str, Any],
    extra: list[str] | None = None,
) -> dict[str, Any]:  # fmt: skip
    settings = spreadlab_settings(algo, schedule, extra)
    cfg = resolve({}, [*settings, f"train.env_steps={env_steps}", f"seed={seed}"])
    trainer = build_trainer(cfg)
    seconds = 0.0
    while trainer.iteration < trainer.iterations:
        start = time.perf_counter()
        trainer.iterate()
        seconds += time.perf_counter() - start
    _, summary = evaluate(trainer, cfg, episodes, greedy=True, salt=0)
    return {"env_steps": int(trainer.env_steps), "train_seconds": seconds,
            **{k: summary[k] for k in ("success", "coverage", "agent_return")}}  # fmt: skip


def finished_rows(
    out: Path, schedule: dict[str, Any], env_steps: int, episodes: int, jobs: int = 1
) -> list[dict[str, Any]]:
    """The rows of an earlier run of the same measurement in ``out`` (so a stopped benchmark goes
    on where it stopped), or none where ``out`` is missing or measured something else (another
    schedule, budget, evaluation or number of runs at a time, which changes each run's speed)."""
    try:
        old = json.loads(out.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return []
    same = (old.get("schedule"), old.get("env_steps"), old.get("episodes"), old.get("jobs", 1))
    return list(old.get("rows", [])) if same == (schedule, env_steps, episodes, jobs) else []


def measure(
    name: str, seed: int, env_steps: int, episodes: int, schedule: dict[str, Any], runs_dir: Path
) -> dict[str, Any]:
    """Train and score run ``name`` on ``seed``: its row of the results file."""
    system, algo, env = {**RUNS, **OFF_POLICY_RUNS}[name]
    if system == "benchmarl":
        folder = runs_dir / f"{name}_s{seed}"
        row = run_benchmarl(algo, env, seed, env_steps, episodes, schedule, folder)
    else:
        row = run_spreadlab(algo, seed, env_steps, episodes, schedule, SETTINGS.get(name))
    rate = row["env_steps"] / row["train_seconds"]
    return {"run": name, "system": system, "algo": LABELS.get(name, algo), "env": env,
            "seed": seed, **row, "env_steps_per_s": rate}  # fmt: skip


PR_SET_PDEATHSIG = 1
"""prctl(2)'s option: the signal this process gets when the thread that started it ends."""


def share_cores(threads: int) -> None:
    """A worker's share of the machine (``threads`` torch threads), and, on Linux, its end with
    the process that started it (``PR_SET_PDEATHSIG``): a stopped benchmark leaves no run
    training that nothing would record."""
    memory.keep_freed_memory()
    torch.set_num_threads(threads)
    if sys.platform == "linux":
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def main(argv: list[str] | None = None) -> int:
    memory.keep_freed_memory()  # as `spreadlab train` does: the speed measured is its speed
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env-steps", type=int, default=2_000_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--runs", nargs="+", choices=[*RUNS, *OFF_POLICY_RUNS],
                        default=list(RUNS))  # fmt: skip
    parser.add_argument("--jobs", type=int, default=1,
                        help="runs at a time, each on its share of the cores (1)")  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("runs/bench/benchmarl.json"))
    args = parser.parse_args(argv)
    if args.env_steps < 1 or args.episodes < 1 or args.jobs < 1:
        parser.error("--env-steps, --episodes and --jobs must be at least 1")
    try:
        import benchmarl  # noqa: F401
    except ImportError:
        print("benchmarl_side_by_side: BenchMARL is not installed here; run "
              "bash benchmarks/benchmarl/setup.sh and use .venv-benchmarl/bin/python",
              file=sys.stderr)  # fmt: skip
        return 2
    schedule = fast_schedule()
    print(f"schedule (spreadlab's fast preset): {schedule}", flush=True)
    rows = finished_rows(args.out, schedule, args.env_steps, args.episodes, args.jobs)
    if not rows and args.out.is_file():
        print(f"{args.out}: measured with other settings (schedule, env steps, episodes or jobs): "
              "its rows are not kept; the file is rewritten", flush=True)  # fmt: skip
    done = {(r["run"], r["seed"]) for r in rows}
    todo = [(name, seed) for seed in args.seeds for name in args.runs if (name, seed) not in done]
    for name, seed in sorted(done & {(n, s) for s in args.seeds for n in args.runs}):
        print(f"[{name} seed {seed}] measured already in {args.out}: kept", flush=True)

    def record(row: dict[str, Any]) -> None:
        # Each row names its own commit and date: a measurement resumed in a later checkout keeps
        # rows measured by an earlier one (the file's provenance is its last writer's).
        rows.append({**row, "commit": COMMIT_AT_START, "date": timestamp()})
        print(f"[{row['run']} seed {row['seed']}] {row['env_steps']:,} steps in "
              f"{row['train_seconds']:.0f} s ({row['env_steps_per_s']:,.0f} steps/s); "
              f"greedy success {row['success']:.3f}, coverage {row['coverage']:.3f}",
              flush=True)  # fmt: skip
        # Written after every run, so a stopped benchmark keeps what it measured.
        figures = {"schedule": schedule, "episodes": args.episodes, "env_steps": args.env_steps,
                   "jobs": args.jobs, "threads_per_run": threads, "rows": rows}  # fmt: skip
        write_results(args.out, {**figures, "tables": result_tables(figures)})

    runs_dir = args.out.parent / "benchmarl_runs"
    spec = (args.env_steps, args.episodes, schedule, runs_dir)
    threads = torch.get_num_threads() if args.jobs == 1 else max(1, cpu_count() // args.jobs)
    failed = []
    if args.jobs == 1:
        for name, seed in todo:
            print(f"[{name} seed {seed}] training {args.env_steps:,} env steps", flush=True)
            try:
                record(measure(name, seed, *spec))
            except Exception as err:  # the other runs go on; this one is named at the end
                traceback.print_exception(err, file=sys.stderr)
                failed.append(f"{name} seed {seed}: {type(err).__name__}: {err}")
    else:
        # A fresh interpreter for every run (max_tasks_per_child=1), so no run's speed depends on
        # what ran before it in the same process.
        pool = ProcessPoolExecutor(args.jobs, multiprocessing.get_context("spawn"), share_cores,
                                   (threads,), max_tasks_per_child=1)  # fmt: skip
        try:
            pending = {pool.submit(measure, name, seed, *spec): (name, seed) for name, seed in todo}
            print(f"training {len(todo)} runs of {args.env_steps:,} env steps, {args.jobs} at a "
                  f"time ({threads} torch threads each)", flush=True)  # fmt: skip
            for future in as_completed(pending):
                name, seed = pending[future]
                try:
                    record(future.result())
                except Exception as err:  # with the worker's traceback
                    traceback.print_exception(err, file=sys.stderr)
                    failed.append(f"{name} seed {seed}: {type(err).__name__}: {err}")
        finally:  # a stop (Ctrl-C) or an error here: no queued run starts
            pool.shutdown(cancel_futures=True)
    for line in failed:
        print(f"failed: {line}", file=sys.stderr)
    print(f"wrote {args.out}" if rows else "nothing measured", flush=True)
    return 1 if failed else 0


def result_tables(figures: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The docs' ``benchmarl`` table: per run (system, algorithm, env), the mean over its seeds
    of training env steps/s and of the greedy success, coverage and agent return (success and
    coverage with their sample std where there are two seeds or more)."""
    order = list({**RUNS, **OFF_POLICY_RUNS})  # the table's order, whatever order runs ended in
    runs: dict[str, list[dict[str, Any]]] = {}
    rank = {name: i for i, name in enumerate(order)}
    for row in sorted(figures["rows"], key=lambda r: (rank.get(r["run"], len(order)), r["seed"])):
        runs.setdefault(row["run"], []).append(row)
    out = []
    for rows in runs.values():

        def mean(key: str, rows: list[dict[str, Any]] = rows) -> float:
            return float(np.mean([r[key] for r in rows]))

        def spread(key: str, rows: list[dict[str, Any]] = rows) -> dict[str, float] | str:
            if len(rows) == 1:  # no spread to give
                return f"{rows[0][key]:.3f}"
            return {"mean": mean(key), "std": float(np.std([r[key] for r in rows], ddof=1))}

        out.append({**{k: rows[0][k] for k in ("system", "algo", "env", "env_steps")},
                    "seeds": len(rows), "train_seconds": mean("train_seconds"),
                    "env_steps_per_s": mean("env_steps_per_s"), "success": spread("success"),
                    "coverage": spread("coverage"),
                    "agent_return": mean("agent_return")})  # fmt: skip
    spread_format = "{mean:.3f} ± {std:.3f}"
    columns = [("system", "system", TEXT), ("algo", "algo", TEXT), ("env", "env", TEXT),
               ("seeds", "seeds", "{:d}"), ("env steps", "env_steps", "{:,}"),
               ("training s", "train_seconds", "{:,.0f}"),
               ("env steps/s", "env_steps_per_s", "{:,.0f}"), ("success", "success", spread_format),
               ("coverage", "coverage", spread_format),
               ("agent return", "agent_return", "{:.1f}")]  # fmt: skip
    return {"benchmarl": table(columns, out)}


if __name__ == "__main__":
    sys.exit(main())
