"""The training driver: one loop for every registered algorithm, writing a run directory.

Run directory (DESIGN.md): ``config.yaml`` (the resolved config), ``metrics.jsonl`` (one row per
iteration, keys ``iteration`` and ``train/``, ``loss/``, ``eval/``, ``time/``), ``checkpoints/``
(atomic, verified; ``spreadlab.common.checkpoint``), ``eval/`` (the final evaluation's episodes
and metrics), ``status.json`` (running | finished | failed with reason | interrupted).

Exact resume: a checkpoint is taken after an iteration's row is on disk and holds the trainer, the
env, every generator and the iteration count. Resuming drops the rows written after that
checkpoint and replays from it, so a run killed at any moment and resumed writes the same rows
(``time/`` keys aside) as one never interrupted.
"""

from __future__ import annotations

import io
import json
import math
import os
import signal
import time
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import torch
import yaml

from spreadlab.algos import ALGOS
from spreadlab.common.checkpoint import (
    CheckpointError,
    atomic_write,
    latest_valid,
    rng_states,
    save_checkpoint,
    set_rng_states,
)
from spreadlab.common.errors import first_line
from spreadlab.config import RunConfig
from spreadlab.envs import make_env
from spreadlab.eval.metrics import Episodes, compute_metrics
from spreadlab.eval.rollout import rollout_episodes
from spreadlab.progress import Progress

EXIT_OK, EXIT_FAILED, EXIT_INTERRUPTED = 0, 1, 130
RESUME_FIXED_KEYS = (
    "algo_name",
    "seed",
    "env.n_agents",
    "env.n_landmarks",
    "env.local_ratio",
    "env.max_cycles",
    "env.continuous_actions",
    "env.num_landmark_neighbors",
    "env.num_agent_neighbors",
    "env.landmark_speed",
    "env.delivery_hold",
    "env.delivery_reward",
    "env.obs_noise",
    "env.action_delay",
    "env.accel_spread",
    "env.max_speed",
    "env.speed_spread",
    "env.backend",
    "env.device",
    "env.dtype",
    "algo.num_envs",
    "algo.rollout_steps",
    "algo.hidden",
    "algo.layers",
    "algo.activation",
    "algo.share_parameters",
    "algo.agent_ids",
    "algo.centralized_critic",
    "algo.critic_heads",
    "algo.normalize_obs",
    "algo.sort_entities",
    "algo.value_norm",
    "algo.normalize_rewards",
    "algo.buffer_episodes",
    "algo.mixing_embed",
    "algo.hypernet_hidden",
    "algo.horizon",
    "algo.collision_weight",
)
"""Keys a resumed run must keep: they define the env, the networks (or a reference policy), the
step count or the evaluation episodes. Others (a larger ``train.env_steps``, ``log.*``, learning
rates) may change."""


class RunError(ValueError):
    """A run that cannot start or resume as asked (reported as one line, exit status 2)."""


class RunPaths:
    """The files of a run directory (DESIGN.md, "Run directory")."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.config = root / "config.yaml"
        self.metrics = root / "metrics.jsonl"
        self.status = root / "status.json"
        self.checkpoints = root / "checkpoints"
        self.eval = root / "eval"


def to_json(value: Any, indent: int | None = None) -> str:
    """Strict JSON: non-finite floats (a metric with no data, e.g. time_to_success) become null."""
    return json.dumps(_finite_or_none(value), indent=indent, allow_nan=False)


def _finite_or_none(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(v) for v in value]
    return value


def write_status(paths: RunPaths, state: str, **extra: Any) -> None:
    body = {"status": state, "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **extra}
    atomic_write(paths.status, (to_json(body, indent=2) + "\n").encode())


def read_status(paths: RunPaths) -> dict[str, Any]:
    try:
        return dict(json.loads(paths.status.read_text()))
    except (OSError, ValueError):
        return {}


def architecture_changes(old: RunConfig, new: RunConfig) -> list[str]:
    """The ``RESUME_FIXED_KEYS`` that differ between two configs."""

    def get(cfg: RunConfig, key: str) -> Any:
        node: Any = cfg
        for part in key.split("."):
            # An algo.* key belongs to some algorithms only; any other must exist.
            node = getattr(node, part, None) if key.startswith("algo.") else getattr(node, part)
        return node

    return [k for k in RESUME_FIXED_KEYS if get(old, k) != get(new, k)]


def evaluate(
    trainer: Any, cfg: RunConfig, episodes: int, greedy: bool, salt: int
) -> tuple[Episodes, dict[str, float]]:
    """Score the trainer's current policy on fresh, seeded episodes (same every time for a seed).

    Sampled evaluation draws from its own generator, seeded by (seed, salt), so evaluating never
    changes what training does next.
    """
    generator = None
    if not greedy:
        device = torch.device(cfg.env.device)
        generator = torch.Generator(device=device).manual_seed((cfg.seed * 7919 + salt) % 2**63)
    policy = trainer.policy(greedy=greedy, generator=generator)
    recorded = rollout_episodes(
        policy, cfg.env.task(), episodes, seed=cfg.seed, device=cfg.env.device
    )
    return recorded, compute_metrics(recorded).summary()


def save_episodes(path: Path, episodes: Episodes) -> None:
    """Evaluation episodes as one compressed archive (positions, actions, rewards, probs)."""
    arrays = {
        "agent_pos": episodes.agent_pos,
        "landmark_pos": episodes.landmark_pos,
        "rewards": episodes.rewards,
        "actions": episodes.actions,
    }
    for name in ("probs", "deliveries", "delivery_steps"):
        if getattr(episodes, name) is not None:
            arrays[name] = getattr(episodes, name)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    atomic_write(path, buffer.getvalue())


def load_episodes(path: Path) -> Episodes:
    with np.load(path) as data:
        return Episodes(
            agent_pos=data["agent_pos"],
            landmark_pos=data["landmark_pos"],
            rewards=data["rewards"],
            actions=data["actions"],
            probs=data.get("probs"),
            deliveries=data.get("deliveries"),
            delivery_steps=data.get("delivery_steps"),
        )


class _Stop:
    """SIGINT/SIGTERM set a flag; the loop stops after the iteration in hand, checkpointed."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> _Stop:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *_: Any) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def _handle(self, signum: int, _frame: Any) -> None:
        self.signal = signum


def _metrics_rows(path: Path) -> list[dict[str, Any]]:
    rows = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except ValueError:
                break  # a torn last line (killed mid-write): everything after it is gone too
    return rows


def _rewrite_metrics(path: Path, rows: list[dict[str, Any]]) -> None:
    atomic_write(path, "".join(to_json(r) + "\n" for r in rows).encode())


def _non_finite_loss(row: dict[str, float]) -> str | None:
    for key, value in row.items():
        if key.startswith("loss/") and isinstance(value, float) and not math.isfinite(value):
            return key
    return None


def train_run(
    cfg: RunConfig,
    run_dir: Path,
    resume: bool = False,
    stream: TextIO | None = None,
    write_config: bool = False,
) -> int:
    """Train ``cfg`` into ``run_dir`` (or continue it with ``resume``); returns the exit status.

    Everything that can reject the request (the directory, the config, the trainer, the
    checkpoint) is checked before anything is written. ``write_config`` (with ``resume``) replaces
    config.yaml by ``cfg`` once the checkpoint has loaded, for overrides such as a larger budget.
    """
    paths = RunPaths(run_dir)
    if paths.root.exists() and not paths.root.is_dir():
        raise RunError(f"{run_dir} exists and is not a directory")
    if not resume and paths.root.exists() and any(paths.root.iterdir()):
        raise RunError(
            f"{run_dir} already holds a run; use --resume {run_dir} or another --run-dir"
        )
    writer_class = _tensorboard_writer() if cfg.log.tensorboard else None
    trainer = build_trainer(cfg)
    say = Progress(
        cfg.log.progress, total=trainer.iterations * trainer.steps_per_iteration, stream=stream
    )
    rows: list[dict[str, Any]] = []
    if resume:
        found = latest_valid(paths.checkpoints)
        if found is None:
            say.message("no valid checkpoint: starting from the beginning")
        else:
            path, payload, refused = found
            for reason in refused:
                say.message(f"skipping {reason}")
            try:
                trainer.load_state_dict(payload["trainer"])
                set_rng_states(payload["rng"])
            except (KeyError, ValueError, RuntimeError) as err:
                raise RunError(
                    f"{path.name} does not fit this config ({first_line(err)})"
                ) from None
            say.message(f"resuming from {path.name} (iteration {trainer.iteration})")
        rows = [
            r for r in _metrics_rows(paths.metrics) if r.get("iteration", 0) <= trainer.iteration
        ]
    try:
        paths.root.mkdir(parents=True, exist_ok=True)
        if not resume or write_config:
            atomic_write(paths.config, yaml.safe_dump(cfg.to_dict(), sort_keys=False).encode())
        _rewrite_metrics(paths.metrics, rows)
    except OSError as err:
        raise RunError(f"{run_dir}: cannot write ({err.strerror or err})") from None
    if not resume:
        say.message(f"run directory {run_dir}")
    # purge_step hides events a killed run logged after its checkpoint (steps >= purge_step), as
    # its rows are dropped; the checkpoint's own row, at env_steps, stays.
    board = (
        writer_class(str(paths.root / "tensorboard"), purge_step=trainer.env_steps + 1)
        if writer_class is not None
        else None
    )
    write_status(paths, "running", iteration=trainer.iteration)
    try:
        with _Stop() as stop:
            code = _loop(cfg, paths, trainer, say, board, stop)
            if code is None:
                _final_evaluation(cfg, paths, trainer, say)
                code = EXIT_OK
        return code
    except BaseException as err:
        state = "interrupted" if isinstance(err, KeyboardInterrupt) else "failed"
        if read_status(paths).get("status") == "running":
            write_status(paths, state, reason=first_line(err), iteration=trainer.iteration)
        raise
    finally:
        say.close()
        if board is not None:
            board.close()


def _loop(
    cfg: RunConfig, paths: RunPaths, trainer: Any, say: Progress, board: Any, stop: _Stop
) -> int | None:
    """Iterate to the budget; an exit status if the run stops early, else None."""
    start = time.perf_counter()
    start_steps = trainer.env_steps
    last_eval: dict[str, float] = {}
    with open(paths.metrics, "a") as log:
        while trainer.iteration < trainer.iterations:
            row = trainer.iterate()
            bad = _non_finite_loss(row)
            if bad is not None or not trainer.parameters_finite():
                reason = f"non-finite {bad or 'parameters'} at iteration {trainer.iteration}"
                write_status(paths, "failed", reason=reason, iteration=trainer.iteration)
                say.message(f"failed: {reason}")
                return EXIT_FAILED
            i = trainer.iteration
            last = i == trainer.iterations
            if last or (cfg.train.eval_every and i % cfg.train.eval_every == 0):
                _, greedy = evaluate(trainer, cfg, cfg.train.eval_episodes, True, i)
                _, sampled = evaluate(trainer, cfg, cfg.train.eval_episodes, False, i)
                last_eval = greedy
                row.update({f"eval/{k}": v for k, v in greedy.items()})
                row.update({f"eval/sampled/{k}": v for k, v in sampled.items()})
            elapsed = time.perf_counter() - start
            row = {
                "iteration": i,
                "train/env_steps": trainer.env_steps,
                **row,
                "time/elapsed_s": elapsed,
                "time/env_steps_per_s": (trainer.env_steps - start_steps) / max(elapsed, 1e-9),
            }
            log.write(to_json(row) + "\n")
            log.flush()
            os.fsync(log.fileno())
            if board is not None:
                for key, value in row.items():
                    if key != "iteration" and isinstance(value, float) and math.isfinite(value):
                        board.add_scalar(key, value, trainer.env_steps)
                board.flush()
            if last or i % cfg.train.checkpoint_every == 0 or stop.signal is not None:
                try:
                    _checkpoint(paths, trainer, cfg)
                except CheckpointError as err:
                    say.message(f"failed: {err}")
                    return EXIT_FAILED
            say.update(trainer.env_steps, row, last_eval)
            if stop.signal is not None and not last:
                name = signal.Signals(stop.signal).name
                write_status(paths, "interrupted", iteration=i, reason=f"signal {name}")
                say.message(f"interrupted at iteration {i}; continue with --resume {paths.root}")
                return EXIT_INTERRUPTED
    return None


def _final_evaluation(cfg: RunConfig, paths: RunPaths, trainer: Any, say: Progress) -> None:
    episodes, final = evaluate(trainer, cfg, cfg.train.final_eval_episodes, True, 0)
    paths.eval.mkdir(exist_ok=True)
    save_episodes(paths.eval / "final_greedy.npz", episodes)
    atomic_write(paths.eval / "final_greedy.json", (to_json(final, indent=2) + "\n").encode())
    write_status(
        paths,
        "finished",
        iteration=trainer.iteration,
        env_steps=trainer.env_steps,
        final_eval=final,
    )
    say.message(
        f"finished: {trainer.env_steps:,} env steps; final greedy evaluation over "
        f"{cfg.train.final_eval_episodes} episodes: success {final['success']:.3f}, "
        f"coverage {final['coverage']:.3f}, agent return {final['agent_return']:.2f}"
    )


def _tensorboard_writer() -> Any:
    """TensorBoard's SummaryWriter, or a RunError saying how to get it (before any file exists)."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        raise RunError(
            "log.tensorboard=true needs the tensorboard package: "
            "pip install 'spreadlab[tensorboard]'"
        ) from None
    return SummaryWriter


def build_trainer(cfg: RunConfig) -> Any:
    """The env and the algorithm's trainer for a resolved config (fresh, not yet trained)."""
    env_options = {"compile": cfg.env.compile, "check_actions": False}
    env = make_env(
        cfg.env.task(),
        backend=cfg.env.backend,
        num_envs=cfg.algo.num_envs,
        device=cfg.env.device,
        seed=cfg.seed,
        dtype=cfg.env.dtype,
        **(env_options if cfg.env.backend == "torch" else {}),
    )
    return ALGOS[cfg.algo_name].make_trainer(env, cfg.algo, cfg.train.env_steps, cfg.seed)


def _restored(run_dir: Path, env_overrides: list[str] | None = None) -> tuple[Any, RunConfig]:
    """The trainer of a run directory at its latest valid checkpoint, and the run's config.

    ``env_overrides`` (``env.*`` only, e.g. ``env.n_agents=10``) evaluate the policy on another
    env: the trainer is built for it and only the policy's weights are loaded (the critics may
    not fit another N); a policy whose inputs do not fit is a RunError saying why.
    """
    from spreadlab.config import load_saved, resolve

    paths = RunPaths(run_dir)
    if not paths.config.is_file():
        raise RunError(f"{run_dir}: not a run directory (no config.yaml)")
    overrides = env_overrides or []
    for pair in overrides:
        if not pair.partition("=")[0].strip().startswith("env."):
            raise RunError(f"{pair}: eval takes env.* settings only (e.g. env.n_agents=10)")
    saved = load_saved(paths.config)
    cfg = resolve(saved, [])
    target = resolve(saved, overrides) if overrides else cfg
    found = latest_valid(paths.checkpoints)
    if found is None:
        raise RunError(f"{run_dir}: no valid checkpoint to evaluate")
    trainer = build_trainer(target)
    try:
        if target == cfg:
            trainer.load_state_dict(found[1]["trainer"])
        else:
            trainer.load_policy_state(found[1]["trainer"])
    except (KeyError, ValueError, RuntimeError) as err:
        if target != cfg:
            raise RunError(
                f"the policy of {run_dir} does not run with {' '.join(overrides)} "
                f"({first_line(err)}); to transfer across N, train with "
                "env.num_landmark_neighbors, env.num_agent_neighbors and algo.agent_ids=false"
            ) from None
        raise RunError(
            f"{found[0].name} does not fit this version's networks for the run's config "
            f"({first_line(err)}); it was written by another version of spreadlab"
        ) from None
    return trainer, target


def rollout_run(run_dir: Path, episodes: int, greedy: bool = True) -> Episodes:
    """Fresh seeded evaluation episodes of a run's latest valid checkpoint (nothing written)."""
    trainer, cfg = _restored(run_dir)
    return evaluate(trainer, cfg, episodes, greedy, salt=0)[0]


def evaluate_run(
    run_dir: Path, episodes: int, greedy: bool = True, env_overrides: list[str] | None = None
) -> dict[str, float]:
    """Evaluate a run's latest valid checkpoint (on another env with ``env_overrides``); saves
    the episodes and metrics under ``eval/<greedy|sampled>_<episodes>[_<key>=<value>...]``."""
    paths = RunPaths(run_dir)
    trainer, cfg = _restored(run_dir, env_overrides)
    recorded, summary = evaluate(trainer, cfg, episodes, greedy, salt=0)
    paths.eval.mkdir(exist_ok=True)
    name = f"{'greedy' if greedy else 'sampled'}_{episodes}"
    name += "".join(f"_{pair.replace(' ', '')}" for pair in sorted(env_overrides or []))
    save_episodes(paths.eval / f"{name}.npz", recorded)
    atomic_write(paths.eval / f"{name}.json", (to_json(summary, indent=2) + "\n").encode())
    return summary


def _checkpoint(paths: RunPaths, trainer: Any, cfg: RunConfig) -> None:
    try:
        save_checkpoint(
            paths.checkpoints,
            trainer.iteration,
            {"trainer": trainer.state_dict(), "rng": rng_states(), "iteration": trainer.iteration},
            keep=cfg.train.keep_checkpoints,
        )
    except CheckpointError as err:
        write_status(paths, "failed", reason=str(err), iteration=trainer.iteration)
        raise
    except OSError as err:  # disk full, permissions: the run cannot be made safe
        write_status(
            paths, "failed", reason=f"checkpoint write: {err}", iteration=trainer.iteration
        )
        raise CheckpointError(f"checkpoint write failed: {err}") from None
