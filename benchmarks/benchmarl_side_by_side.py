"""BenchMARL on spreadlab's env, BenchMARL on VMAS, and spreadlab, side by side in one run.

    bash benchmarks/benchmarl/setup.sh     # once: .venv-benchmarl (BenchMARL needs its own env)
    .venv-benchmarl/bin/python benchmarks/benchmarl_side_by_side.py [--env-steps 2000000]
        [--seeds 0 1] [--episodes 500] [--runs NAME ...] [--out runs/bench/benchmarl.json]

Trains, one after the other on this machine (nothing else should run beside it), for the same
env steps and seeds:

* BenchMARL 1.5.2's MAPPO and IPPO on spreadlab's env (``spreadlab.envs.benchmarl``, the batched
  ``SpreadEnv`` through TorchRL);
* the same two on BenchMARL's own VMAS simple_spread (3 agents, 25-step episodes here, where
  BenchMARL's task file says 100, so that episodes and success mean what they mean on mpe2);
* spreadlab's own IPPO and MAPPO, and its IPPO with the entities in index order (as BenchMARL's
  networks see them).

Every run has the schedule of spreadlab's fast preset (MAPPO's own defaults, chosen by its search,
differ: its runs here are given the fast preset's), read from its config (envs x rollout steps
per batch, epochs, minibatches, lr, gamma, GAE lambda, clip, entropy, a 2 x 64 tanh MLP), and
discrete actions. BenchMARL keeps its own losses, networks and the rest of its defaults.
Frames/s is joint env steps per second of training (collection and updates; no evaluation runs
during training). Every policy is then scored greedily on ``--episodes`` fresh episodes: on
spreadlab's env with spreadlab's evaluation (``rollout_episodes``: the same episodes for every
policy of a seed), on VMAS from the final positions with the same success and coverage
definitions (docs/metrics.md). Prints each run as it ends and writes the results file ``--out``,
which the docs' ``benchmarl`` table renders. Rerun the same command after a stop: the runs
already in ``--out`` (same schedule, env steps and episodes) are kept, the others trained.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from spreadlab.analysis.tables import TEXT, table
from spreadlab.common import memory
from spreadlab.common.provenance import write_results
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
SETTINGS = {"spreadlab-ippo-index-order": ["algo.sort_entities=false"]}
"""spreadlab's runs with more than the schedule: IPPO seeing the entities in index order, as
BenchMARL's networks do (spreadlab's sort them nearest first by default)."""
LABELS = {"spreadlab-ippo-index-order": "ippo, entities in index order"}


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

    if schedule["activation"] != "tanh":
        raise ValueError(f"no BenchMARL twin for activation {schedule['activation']!r}")
    batch = schedule["num_envs"] * schedule["rollout_steps"]
    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_frames = env_steps
    cfg.on_policy_collected_frames_per_batch = batch
    cfg.on_policy_n_envs_per_worker = schedule["num_envs"]
    cfg.on_policy_n_minibatch_iters = schedule["epochs"]
    cfg.on_policy_minibatch_size = batch // schedule["minibatches"]
    cfg.lr = schedule["lr"]
    cfg.gamma = schedule["gamma"]
    cfg.prefer_continuous_actions = False
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.evaluation = False
    cfg.render = False
    cfg.loggers = []
    cfg.create_json = False
    cfg.checkpoint_at_end = False
    cfg.checkpoint_interval = 0
    folder.mkdir(parents=True, exist_ok=True)
    cfg.save_folder = str(folder)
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


def score_on_spreadlab(act: Any, seed: int, episodes: int) -> dict[str, float]:
    summary = compute_metrics(rollout_episodes(act, SpreadConfig(), episodes, seed=seed)).summary()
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
    score = score_on_spreadlab if env == "spreadlab" else score_on_vmas
    return {"env_steps": int(experiment.total_frames), "train_seconds": seconds,
            **score(act, seed, episodes)}  # fmt: skip


def schedule_overrides(schedule: dict[str, Any]) -> list[str]:
    """``schedule`` as spreadlab settings, so that a learner whose defaults differ from the fast
    preset's (MAPPO's, chosen by its search) trains on the schedule BenchMARL's runs get."""
    keys = ("num_envs", "rollout_steps", "epochs", "minibatches", "lr", "gamma", "gae_lambda",
            "clip", "entropy_coef", "activation")  # fmt: skip
    hidden = schedule["hidden"]
    return [*(f"algo.{k}={schedule[k]}" for k in keys), f"algo.hidden={hidden[0]}",
            f"algo.layers={len(hidden)}"]  # fmt: skip


def run_spreadlab(
    algo: str, seed: int, env_steps: int, episodes: int, schedule: dict[str, Any],
    extra: list[str] | None = None,
) -> dict[str, Any]:  # fmt: skip
    settings = [f"algo.name={algo}", *schedule_overrides(schedule), *(extra or [])]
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
    out: Path, schedule: dict[str, Any], env_steps: int, episodes: int
) -> list[dict[str, Any]]:
    """The rows of an earlier run of the same measurement in ``out`` (so a stopped benchmark goes
    on where it stopped), or none where ``out`` is missing or measured something else."""
    try:
        old = json.loads(out.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return []
    same = (old.get("schedule"), old.get("env_steps"), old.get("episodes"))
    return list(old.get("rows", [])) if same == (schedule, env_steps, episodes) else []


def main(argv: list[str] | None = None) -> int:
    memory.keep_freed_memory()  # as `spreadlab train` does: the speed measured is its speed
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env-steps", type=int, default=2_000_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--runs", nargs="+", choices=list(RUNS), default=list(RUNS))
    parser.add_argument("--out", type=Path, default=Path("runs/bench/benchmarl.json"))
    args = parser.parse_args(argv)
    if args.env_steps < 1 or args.episodes < 1:
        parser.error("--env-steps and --episodes must be at least 1")
    try:
        import benchmarl  # noqa: F401
    except ImportError:
        print("benchmarl_side_by_side: BenchMARL is not installed here; run "
              "bash benchmarks/benchmarl/setup.sh and use .venv-benchmarl/bin/python",
              file=sys.stderr)  # fmt: skip
        return 2
    schedule = fast_schedule()
    print(f"schedule (spreadlab's fast preset): {schedule}", flush=True)
    rows = finished_rows(args.out, schedule, args.env_steps, args.episodes)
    done = {(r["run"], r["seed"]) for r in rows}
    for seed in args.seeds:
        for name in args.runs:
            system, algo, env = RUNS[name]
            if (name, seed) in done:
                print(f"[{name} seed {seed}] measured already in {args.out}: kept", flush=True)
                continue
            print(f"[{name} seed {seed}] training {args.env_steps:,} env steps", flush=True)
            if system == "benchmarl":
                folder = args.out.parent / "benchmarl_runs" / f"{name}_s{seed}"
                row = run_benchmarl(algo, env, seed, args.env_steps, args.episodes, schedule,
                                    folder)  # fmt: skip
            else:
                row = run_spreadlab(algo, seed, args.env_steps, args.episodes, schedule,
                                    SETTINGS.get(name))  # fmt: skip
            label = LABELS.get(name, algo)
            row = {"run": name, "system": system, "algo": label, "env": env, "seed": seed, **row,
                   "env_steps_per_s": row["env_steps"] / row["train_seconds"]}  # fmt: skip
            rows.append(row)
            print(f"[{name} seed {seed}] {row['env_steps']:,} steps in "
                  f"{row['train_seconds']:.0f} s ({row['env_steps_per_s']:,.0f} steps/s); "
                  f"greedy success {row['success']:.3f}, coverage {row['coverage']:.3f}",
                  flush=True)  # fmt: skip
            # Written after every run, so a stopped benchmark keeps what it measured.
            figures = {"schedule": schedule, "episodes": args.episodes,
                       "env_steps": args.env_steps, "rows": rows}  # fmt: skip
            write_results(args.out, {**figures, "tables": result_tables(figures)})
    print(f"wrote {args.out}")
    return 0


def result_tables(figures: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The docs' ``benchmarl`` table: per run (system, algorithm, env), the mean over its seeds
    of training env steps/s and of the greedy success, coverage and agent return (success and
    coverage with their sample std where there are two seeds or more)."""
    runs: dict[str, list[dict[str, Any]]] = {}
    for row in figures["rows"]:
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
