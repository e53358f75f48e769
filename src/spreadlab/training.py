"""The training driver: one loop for every registered algorithm, writing a run directory.

Run directory (``docs/run-directory.md``; read and written through ``spreadlab.rundir``):
``config.yaml`` (the resolved config), ``metrics.jsonl`` (one row per iteration, keys
``iteration`` and ``train/``, ``loss/``, ``eval/``, ``time/``), ``checkpoints/`` (atomic,
verified; ``spreadlab.common.checkpoint``), ``eval/`` (the final evaluation's episodes and
metrics), ``status.json`` (running | finished | failed with reason | interrupted).

Exact resume: a checkpoint is taken after an iteration's row is on disk and holds the trainer, the
env, every generator and the iteration count. Resuming drops the rows written after that
checkpoint and replays from it, so a run killed at any moment and resumed writes the same rows
(``time/`` keys aside) as one never interrupted. Nothing already written is lost: one process at a
time holds a run directory (``rundir.RunLock``), a resume that finds no usable checkpoint refuses
to start over unless told to (and then keeps the old rows beside the new), and a resume whose
newest checkpoint is ahead of the whole rows goes back to one the rows cover.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import signal
import statistics
import time
from collections import deque
from collections.abc import Iterable
from pathlib import Path
from typing import Any, TextIO

import torch

from spreadlab import curriculum
from spreadlab.algos import ALGOS, Trainer
from spreadlab.common.checkpoint import (
    CheckpointError,
    checkpoint_iteration,
    latest_valid,
    list_checkpoints,
    newest_first,
    rng_states,
    save_checkpoint,
    set_rng_states,
    why_none_valid,
)
from spreadlab.common.errors import InputError, UserError, first_line
from spreadlab.common.files import atomic_write
from spreadlab.config import RunConfig, curriculum_start
from spreadlab.envs import make_env
from spreadlab.envs.spread import MAX_SEED, check_memory, check_network_inputs, resolve_device
from spreadlab.eval.metrics import Episodes, compute_metrics
from spreadlab.eval.rollout import rollout_episodes
from spreadlab.progress import Progress
from spreadlab.roles import flatten
from spreadlab.rundir import (
    RunDirError,
    RunLock,
    RunPaths,
    append_row,
    check_written_with,
    keep_copy,
    read_rows,
    read_status,
    save_config,
    save_episodes,
    write_json,
    write_rows,
    write_status,
)

EXIT_OK, EXIT_FAILED, EXIT_INTERRUPTED = 0, 1, 130


class RunError(RunDirError):
    """A run that cannot start or resume as asked (reported as one line, exit status 2)."""


class Stages:
    """Where a run is in its curriculum (``spreadlab.curriculum``; one stage, the run's own N,
    without one): the stage it trains in and the env steps at which that stage began. Both go
    into every checkpoint, so a resumed run continues in its stage."""

    def __init__(self, cfg: RunConfig) -> None:
        self.cfg = cfg
        self.stages = curriculum.stages(
            cfg.train.curriculum, cfg.env.n_agents, cfg.train.env_steps, curriculum_start(cfg)
        )
        self.index = 0
        self.start_steps = 0
        # Each stage's config, built once (the loop asks for it every iteration).
        self._configs = [
            cfg if stage.n_agents == cfg.env.n_agents
            else dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, n_agents=stage.n_agents))
            for stage in self.stages
        ]  # fmt: skip

    @property
    def active(self) -> bool:
        return len(self.stages) > 1

    @property
    def last(self) -> bool:
        return self.index == len(self.stages) - 1

    def config(self, index: int | None = None) -> RunConfig:
        """The run's config with the env of stage ``index`` (default: the current one)."""
        return self._configs[self.index if index is None else index]

    def done(self, env_steps: int, coverage: float | None) -> bool:
        """Whether the current stage has ended (never the last: it runs to the budget)."""
        if self.last:
            return False
        stage = self.stages[self.index]
        spent = env_steps - self.start_steps
        return (stage.env_steps is not None and spent >= stage.env_steps) or (
            stage.coverage is not None and coverage is not None and coverage >= stage.coverage
        )

    def enter(self, trainer: Trainer, index: int, start_steps: int) -> None:
        """Move ``trainer`` to stage ``index`` (begun at ``start_steps``): a fresh env of that
        stage's N, seeded for it, and its schedules (held, or annealing in the last stage)."""
        if index != self.index:
            stage_cfg = self.config(index)
            seed = (self.cfg.seed + 1_000_003 * index) % (MAX_SEED + 1)
            set_env = getattr(trainer, "set_env", None)
            if set_env is None:
                raise RunError(f"{self.cfg.algo_name} cannot change its env between stages")
            set_env(build_env(stage_cfg, seed))
        self.index, self.start_steps = index, start_steps
        if self.active and hasattr(trainer, "anneal_from"):
            # Earlier stages train at the starting lr and entropy; the run's own N anneals them
            # over its share of the budget (annealing over the whole budget left the last stage
            # a fraction of the lr to learn with).
            start = start_steps // trainer.steps_per_iteration
            trainer.anneal_from = start if self.last else None

    def state_dict(self) -> dict[str, int]:
        return {"stage": self.index, "start_steps": self.start_steps}


def evaluate(
    trainer: Trainer, cfg: RunConfig, episodes: int, greedy: bool, salt: int
) -> tuple[Episodes, dict[str, float]]:
    """Score the trainer's current policy on fresh, seeded episodes (same every time for a seed)
    of ``cfg.env.backend``: a run trained on mpe2 is scored on mpe2.

    Sampled evaluation draws from its own generator, seeded by (seed, salt), so evaluating never
    changes what training does next.
    """
    generator = None
    if not greedy:
        device = torch.device(cfg.env.device)
        seed = (cfg.seed * 7919 + salt) % (MAX_SEED + 1)
        generator = torch.Generator(device=device).manual_seed(seed)
    policy = trainer.policy(greedy=greedy, generator=generator)
    recorded = rollout_episodes(
        policy,
        cfg.env.task(),
        episodes,
        seed=cfg.seed,
        device=cfg.env.device,
        backend=cfg.env.backend,
    )
    return recorded, compute_metrics(recorded).summary()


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


DIVERGENCE_KEYS = ("value", "td", "critic", "imitation", "grad_norm", "imitation_grad_norm")
"""The ``loss/`` values the divergence guard watches: losses and gradient norms, which start at
their scale. Not the policy surrogate, the entropy or the clip statistics (they sit near 0), nor
the mean Q value (it grows from about 0 as a Q-learner learns)."""
DIVERGENCE_WINDOW, DIVERGENCE_WARMUP = 20, 1


class DivergenceGuard:
    """Says when a watched loss or gradient norm exceeds ``factor`` times its running scale:
    the median of its last ``DIVERGENCE_WINDOW`` absolute values, once it has
    ``DIVERGENCE_WARMUP`` of them: from its second value on, since a runaway lr blows up in the
    first update (a median, so one earlier spike does not raise the bar).
    ``factor`` 0: never. Fed the run's earlier rows on resume, it judges as the run did."""

    def __init__(self, factor: float, rows: Iterable[dict[str, Any]] = ()) -> None:
        self.factor = factor
        self.seen: dict[str, deque[float]] = {}
        for row in rows:
            self.check(row)

    def check(self, row: dict[str, Any]) -> str | None:
        """Why ``row`` diverges, or None (its values join the running scale)."""
        if not self.factor:
            return None
        for key, value in row.items():
            if not key.startswith("loss/") or key[5:] not in DIVERGENCE_KEYS:
                continue
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                continue  # non-finite values are _non_finite_loss's
            window = self.seen.setdefault(key, deque(maxlen=DIVERGENCE_WINDOW))
            if len(window) >= DIVERGENCE_WARMUP:
                scale = statistics.median(window)
                if scale > 0 and abs(value) > self.factor * scale:
                    return (
                        f"{key} = {value:.3g} at iteration {row.get('iteration', '?')}, over "
                        f"{self.factor:g} x its running scale {scale:.3g} (the median of its "
                        f"last {len(window)} values): the training diverges (lower the lr, or "
                        "train.divergence_factor=0 to go on)"
                    )
            window.append(abs(float(value)))
        return None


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
    restart: bool = False,
    label: str | None = None,
) -> int:
    """Train ``cfg`` into ``run_dir`` (or continue it with ``resume``); returns the exit status.

    Everything that can reject the request (the directory, the config, the trainer, the
    checkpoint, another process training there) is checked before anything is written.
    ``write_config`` (with ``resume``) replaces config.yaml by ``cfg`` once the checkpoint has
    loaded, for overrides such as a larger budget. ``restart`` (with ``resume``) trains a run
    that has no usable checkpoint again from the start, keeping its old rows in
    ``metrics.jsonl.before-restart-<time>``. ``label`` starts each of its own lines (runs of a
    sweep share one stderr).
    """
    paths = RunPaths(run_dir)
    if paths.root.exists() and not paths.root.is_dir():
        raise RunError(f"{run_dir} exists and is not a directory")
    if not resume:
        _check_empty(paths)
    writer_class = _tensorboard_writer() if cfg.log.tensorboard else None
    if cfg.log.wandb:
        _wandb_module()  # installed, or a RunError before any file exists
    _check_evaluation_fits(cfg)
    stages = Stages(cfg)
    trainer = build_trainer(stages.config(0))
    stages.enter(trainer, 0, 0)
    # A new run's policy source is checked and loaded before anything is written; a resumed
    # run's policy is in its own checkpoints (unless it starts again from the beginning).
    start = init_policy(trainer, cfg) if cfg.train.init_from and not resume else None
    total = trainer.iterations * trainer.steps_per_iteration
    say = Progress(cfg.log.progress, total=total, stream=stream, label=label)
    with RunLock(paths) as lock:
        if lock.unsupported:
            say.notice(f"{paths.root} cannot be locked here ({lock.unsupported}): "
                       "make sure no other process trains in it")  # fmt: skip
        if not resume:
            _check_empty(paths)  # again, now that no other process can start here
        rows = _resume(paths, trainer, say, restart, stages) if resume else []
        if resume and cfg.train.init_from and trainer.iteration == 0:
            start = init_policy(trainer, cfg)  # from the beginning, as the fresh run did
        if start is not None:
            say.message(f"policy from {start}")
        # W&B starts before the run writes anything: a W&B that cannot start (no login) leaves
        # the folder as it was, so the same command can be run again.
        wandb_board = WandbBoard(paths, cfg, trainer.env_steps) if cfg.log.wandb else None
        try:
            if not resume or write_config:
                save_config(paths, cfg.to_dict())
            write_rows(paths.metrics, rows)
        except OSError as err:
            if wandb_board is not None:
                wandb_board.close(failed=True)
            raise RunError(f"{run_dir}: cannot write ({err.strerror or err})") from None
        if not resume:
            say.message(f"run directory {run_dir}")
        return _train(cfg, paths, trainer, say, writer_class, stages, wandb_board)


def init_policy(trainer: Trainer, cfg: RunConfig) -> Path:
    """Load the policy of ``cfg.train.init_from``'s latest valid checkpoint into ``trainer`` and
    return that checkpoint's path; a RunError, naming what differs, where that run's actor does
    not fit this one's."""
    from spreadlab.algos.ippo import NetworkConfig
    from spreadlab.config import ConfigError, load_saved, resolve

    source = Path(cfg.train.init_from)
    where = f"train.init_from: {source}"
    paths = RunPaths(source)
    if not paths.config.is_file():
        raise RunError(f"{where} is not a run directory (no config.yaml)")
    try:
        other = resolve(load_saved(paths.config), [])
    except ConfigError as err:
        raise RunError(f"{where}: its config.yaml does not load ({err})") from None
    if not isinstance(cfg.algo, NetworkConfig) or not isinstance(other.algo, NetworkConfig):
        raise RunError(
            f"{where}: a policy passes between runs of algo=ippo, mappo or imitate, not from "
            f"{other.algo_name} to {cfg.algo_name}"
        )
    theirs_net, mine_net = other.algo.network(), cfg.algo.network()
    differ = [
        f"algo.{f.name} is {getattr(theirs_net, f.name)} there, {getattr(mine_net, f.name)} here"
        for f in dataclasses.fields(NetworkConfig)
        if getattr(theirs_net, f.name) != getattr(mine_net, f.name)
    ]
    if differ:
        raise RunError(f"{where}: its actor does not fit this run's: {'; '.join(differ)}")
    theirs, mine = other.env.task().obs_dim, cfg.env.task().obs_dim
    if theirs != mine and mine_net.net != "attention":  # attention weights read any layout
        raise RunError(
            f"{where}: its agents observe {theirs} numbers, this run's {mine} (the env's view "
            "or N differs: a k-nearest view, env.num_landmark_neighbors and "
            "env.num_agent_neighbors, fixes the size)"
        )
    refused: list[str] = []
    found = latest_valid(paths.checkpoints, refused)
    if found is None:
        raise RunError(f"{where} has no valid checkpoint ({why_none_valid(refused)})")
    try:
        trainer.load_policy_state(found[1]["trainer"])
    except (KeyError, ValueError, RuntimeError) as err:
        raise RunError(f"{where}: {found[0].name} does not fit ({first_line(err)})") from None
    return found[0]


def _check_evaluation_fits(cfg: RunConfig) -> None:
    """Evaluation plays its episodes in one env of that many worlds (float32): refuse now a
    size that would fail at the first evaluation, or at the final one after hours."""
    episodes = max(cfg.train.eval_episodes, cfg.train.final_eval_episodes)
    try:
        check_memory(cfg.env.task(), episodes, resolve_device(cfg.env.device), torch.float32)
    except ValueError as err:
        raise RunError(f"evaluating {episodes:,} episodes at once: {err}") from None


def _check_empty(paths: RunPaths) -> None:
    """A new run needs a new or empty directory (a lock file left by a run that never wrote
    anything aside)."""
    if not paths.root.is_dir():
        return
    others = [p for p in paths.root.iterdir() if p != paths.lock]
    if paths.is_run():
        raise RunError(
            f"{paths.root} already holds a run; use --resume {paths.root} or another --run-dir"
        )
    if others:
        raise RunError(
            f"{paths.root} holds other files (it is not a run directory); "
            "use another --run-dir or an empty directory"
        )


def _resume(
    paths: RunPaths, trainer: Trainer, say: Progress, restart: bool, stages: Stages
) -> list[dict[str, Any]]:
    """Load the newest checkpoint the whole metrics rows cover into ``trainer`` and return the
    rows up to it; refuse (RunError) where that would lose what is on disk. Rows are dropped
    only where the checkpoint will write them again (those after it), and a copy of the file is
    kept whenever more than that goes."""
    for stale in paths.remove_stale_temp_files():
        say.notice(f"removed {stale.relative_to(paths.root)}, left by a writer that died")
    read = read_rows(paths.metrics)
    by_iteration = _by_iteration(read.rows)
    covered = 0  # rows 1..covered are all there
    while covered + 1 in by_iteration:
        covered += 1
    if read.torn:
        say.notice(f"{paths.metrics.name}: last row torn; keeping the {len(read.rows)} whole rows")
    files = list_checkpoints(paths.checkpoints)
    chosen: tuple[Path, dict[str, Any]] | None = None  # the newest the rows cover, else newest
    refused = []
    for path, found in newest_first(paths.checkpoints):
        if isinstance(found, CheckpointError):
            refused.append(str(found))
            continue
        covers = checkpoint_iteration(path) <= covered
        if chosen is None or covers:
            chosen = (path, found)
        if covers:
            break
    if chosen is None:
        # A checkpoint with its checksum file was finished, so one that fails to verify was
        # damaged afterwards: refuse rather than train over the rows. One without was a write
        # cut short (killed before its first checkpoint was whole): start again.
        finished = [p for p in files if p.with_suffix(".sha256").exists()]
        if finished and not restart:
            raise RunError(
                f"{paths.root}: no usable checkpoint ({'; '.join(refused)}); its "
                f"{len(read.rows)} metrics rows are kept. To train it again from the start: "
                f"spreadlab train --resume {paths.root} --restart"
            )
        start = "restarting" if finished else "no finished checkpoint yet: starting"
        kept = keep_copy(paths.metrics, "before-restart")
        where = f"; the old rows are in {kept.name}" if kept is not None else ""
        say.notice(f"{start} from the beginning{where}")
        return []
    for reason in refused:  # said once there is a checkpoint to resume from
        say.notice(f"skipping {reason}")
    path, payload = chosen
    try:
        stage = payload.get("curriculum", {"stage": 0, "start_steps": 0})
        if not 0 <= int(stage["stage"]) < len(stages.stages):
            raise ValueError(f"curriculum stage {stage['stage']} is not one of this config's")
        stages.enter(trainer, int(stage["stage"]), int(stage["start_steps"]))
        trainer.load_state_dict(payload["trainer"])
        set_rng_states(payload["rng"])
    except (KeyError, ValueError, RuntimeError) as err:
        raise RunError(f"{path.name} does not fit this config ({first_line(err)})") from None
    done = trainer.iteration
    if done > covered:
        missing = [i for i in range(1, done + 1) if i not in by_iteration]
        say.notice(
            f"{paths.metrics.name} lacks the rows of iterations {_spans(missing)} and no "
            "checkpoint before them verifies; they stay missing"
        )
    elif files and path != files[-1] and not refused:
        say.notice(f"{path.name} is the newest checkpoint the whole rows cover")
    rows = [by_iteration[i] for i in sorted(by_iteration) if i <= done]
    replayed = sum(1 for r in read.rows if r.get("iteration", 0) > done)
    if len(rows) + replayed < len(read.rows) or (path != files[-1] and replayed):
        kept = keep_copy(paths.metrics, "before-resume")
        if kept is not None:
            say.notice(f"the rows as they were are kept in {kept.name}")
    say.notice(f"resuming from {path.name} (iteration {done})")
    return rows


def _by_iteration(rows: list[dict[str, Any]]) -> dict[int, dict[str, Any]]:
    """Rows by their iteration; where one appears twice (two timelines), the later one."""
    out: dict[int, dict[str, Any]] = {}
    for row in rows:
        iteration = row.get("iteration")
        if isinstance(iteration, int) and not isinstance(iteration, bool) and iteration >= 1:
            out[iteration] = row
    return out


def _spans(numbers: list[int]) -> str:
    """``[3, 4, 5, 9]`` -> ``"3..5, 9"``."""
    spans: list[list[int]] = []
    for n in numbers:
        if spans and n == spans[-1][1] + 1:
            spans[-1][1] = n
        else:
            spans.append([n, n])
    return ", ".join(f"{a}..{b}" if a != b else f"{a}" for a, b in spans)


def _train(
    cfg: RunConfig,
    paths: RunPaths,
    trainer: Trainer,
    say: Progress,
    writer_class: Any,
    stages: Stages,
    wandb_board: WandbBoard | None = None,
) -> int:
    """The loop and the final evaluation, with ``status.json`` kept true however it ends."""
    # purge_step hides events a killed run logged after its checkpoint (steps >= purge_step), as
    # its rows are dropped; the checkpoint's own row, at env_steps, stays.
    boards: list[Any] = []
    if writer_class is not None:
        boards.append(writer_class(str(paths.root / "tensorboard"),
                                   purge_step=trainer.env_steps + 1))  # fmt: skip
    if wandb_board is not None:
        boards.append(wandb_board)
    board = Boards(boards, say) if boards else None
    ok = False
    # The PID says which process trains the run (a reader can tell whether it is alive).
    write_status(paths, "running", iteration=trainer.iteration, pid=os.getpid())
    try:
        with _Stop() as stop:
            code = _loop(cfg, paths, trainer, say, board, stop, stages)
            if code is None:
                if not stages.last:  # the policy runs at any N: score it at the run's own
                    say.notice(
                        f"the budget ended in curriculum stage {stages.index + 1} of "
                        f"{len(stages.stages)}: the final evaluation at N = {cfg.env.n_agents} "
                        "is zero-shot"
                    )
                    stages.enter(trainer, len(stages.stages) - 1, trainer.env_steps)
                final = _final_evaluation(cfg, paths, trainer, say)
                if board is not None:
                    board.summary(final)
                code = EXIT_OK
        ok = code == EXIT_OK
        return code
    except BaseException as err:
        state = "interrupted" if isinstance(err, KeyboardInterrupt) else "failed"
        if read_status(paths).get("status") == "running":
            _set_status(paths, say, state, reason=first_line(err), iteration=trainer.iteration)
        raise
    finally:
        say.close()
        if board is not None:
            board.close(failed=not ok)


def _set_status(paths: RunPaths, say: Progress, state: str, **extra: Any) -> None:
    """``write_status``, said where even its in-place fallback fails, instead of hiding the
    error that ended the run behind this one."""
    try:
        write_status(paths, state, **extra)
    except OSError as err:
        say.notice(f"could not mark {paths.root} {state} ({err.strerror or err})")


def _loop(
    cfg: RunConfig,
    paths: RunPaths,
    trainer: Trainer,
    say: Progress,
    board: Any,
    stop: _Stop,
    stages: Stages,
) -> int | None:
    """Iterate to the budget; an exit status if the run stops early, else None. Training
    evaluations play the current curriculum stage's N."""
    start = time.perf_counter()
    start_steps = trainer.env_steps
    last_eval: dict[str, float] = {}
    guard = DivergenceGuard(cfg.train.divergence_factor, read_rows(paths.metrics).rows)
    with open(paths.metrics, "a") as log:
        while trainer.iteration < trainer.iterations:
            row = trainer.iterate()
            bad = _non_finite_loss(row)
            diverged = guard.check({**row, "iteration": trainer.iteration})
            if bad is not None or not trainer.parameters_finite() or diverged:
                reason = diverged or (
                    f"non-finite {bad or 'parameters'} at iteration {trainer.iteration}"
                )
                _set_status(paths, say, "failed", reason=reason, iteration=trainer.iteration)
                say.notice(f"failed: {reason}; its last checkpoint is kept")
                return EXIT_FAILED
            i = trainer.iteration
            last = i == trainer.iterations
            coverage = None
            stage_cfg = stages.config()
            if last or (cfg.train.eval_every and i % cfg.train.eval_every == 0):
                _, greedy = evaluate(trainer, stage_cfg, cfg.train.eval_episodes, True, i)
                _, sampled = evaluate(trainer, stage_cfg, cfg.train.eval_episodes, False, i)
                last_eval = greedy
                coverage = greedy["coverage"]
                row.update({f"eval/{k}": v for k, v in greedy.items()})
                row.update({f"eval/sampled/{k}": v for k, v in sampled.items()})
            elapsed = time.perf_counter() - start
            if stages.active:
                row["train/n_agents"] = float(stage_cfg.env.n_agents)
                row["train/stage"] = float(stages.index + 1)
            row = {
                "iteration": i,
                "train/env_steps": trainer.env_steps,
                **row,
                "time/elapsed_s": elapsed,
                "time/env_steps_per_s": (trainer.env_steps - start_steps) / max(elapsed, 1e-9),
            }
            append_row(log, row)
            if board is not None:
                for key, value in row.items():
                    if key != "iteration" and isinstance(value, float) and math.isfinite(value):
                        board.add_scalar(key, value, trainer.env_steps)
                board.flush()
            advance = not last and stages.done(trainer.env_steps, coverage)
            if advance:  # the next stage starts now, and a checkpoint records it
                stages.enter(trainer, stages.index + 1, trainer.env_steps)
                say.message(
                    f"curriculum stage {stages.index + 1} of {len(stages.stages)}: "
                    f"N = {stages.config().env.n_agents} from {trainer.env_steps:,} env steps"
                )
            if last or advance or i % cfg.train.checkpoint_every == 0 or stop.signal is not None:
                try:
                    _checkpoint(paths, trainer, cfg, stages)
                except CheckpointError as err:
                    _set_status(paths, say, "failed", reason=str(err), iteration=i)
                    say.notice(f"failed: {err}")
                    return EXIT_FAILED
            say.update(trainer.env_steps, row, last_eval)
            if stop.signal is not None and not last:
                name = signal.Signals(stop.signal).name
                _set_status(paths, say, "interrupted", iteration=i, reason=f"signal {name}")
                say.notice(f"interrupted at iteration {i}; continue with --resume {paths.root}")
                return EXIT_INTERRUPTED
    return None


def _final_evaluation(
    cfg: RunConfig, paths: RunPaths, trainer: Trainer, say: Progress
) -> dict[str, float]:
    episodes, final = evaluate(trainer, cfg, cfg.train.final_eval_episodes, True, 0)
    paths.eval.mkdir(exist_ok=True)
    save_episodes(paths.eval / "final_greedy.npz", episodes)
    write_json(paths.eval / "final_greedy.json", final)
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
    return final


class Boards:
    """Every scalar sink of a run (TensorBoard's SummaryWriter, ``WandbBoard``) behind the
    SummaryWriter calls the loop makes."""

    def __init__(self, boards: list[Any], say: Progress) -> None:
        self.boards = boards
        self.say = say

    def add_scalar(self, key: str, value: float, step: int) -> None:
        for board in self.boards:
            board.add_scalar(key, value, step)

    def flush(self) -> None:
        for board in self.boards:
            board.flush()

    def summary(self, final: dict[str, float]) -> None:
        """The final evaluation, where a sink keeps a run summary (W&B)."""
        for board in self.boards:
            if hasattr(board, "summary"):
                board.summary(final)

    def close(self, failed: bool = False) -> None:
        """Close every sink; one that fails to is said in a line, never raised over the error
        (if any) that ended the run, and the others still close."""
        for board in self.boards:
            try:
                if isinstance(board, WandbBoard):
                    board.close(failed)
                else:
                    board.close()
            except Exception as err:
                self.say.notice(f"could not close {type(board).__name__} ({first_line(err)})")


class WandbBoard:
    """``log.wandb``: one W&B run per run directory, kept in ``<run>/wandb``. Its id is saved
    beside (``<run>/wandb/run_id``), so a run resumed from a checkpoint logs under the same id
    (online, W&B continues that run; offline, each resume is one more offline run of that id);
    a run that starts from 0 env steps (new, or ``--restart``) gets a new id, since W&B drops steps
    below those it has. Each iteration's scalars are one ``log`` call at its env steps."""

    def __init__(self, paths: RunPaths, cfg: RunConfig, env_steps: int) -> None:
        wandb = _wandb_module()
        folder = paths.root / "wandb"
        existed = folder.exists()
        id_file = folder / "run_id"
        if env_steps > 0 and id_file.is_file():
            run_id = id_file.read_text().strip()
        else:
            run_id = wandb.util.generate_id()
        name = f"{paths.root.parent.name}/{paths.root.name}"  # s0 alone says little in a sweep
        try:
            self.run = wandb.init(
                project=cfg.log.wandb_project, name=name, id=run_id, resume="allow",
                dir=str(paths.root), config=cfg.to_dict(),
            )  # fmt: skip
        except Exception as err:  # no login, no network: wandb's own error types
            if not existed:
                shutil.rmtree(folder, ignore_errors=True)  # leave the folder as it was
            raise RunError(
                f"log.wandb: W&B did not start ({first_line(err)}); run `wandb login`, or set "
                "WANDB_MODE=offline to keep the W&B run in the run directory"
            ) from None
        atomic_write(id_file, (run_id + "\n").encode())
        self.pending: dict[str, float] = {}
        self.step = 0

    def add_scalar(self, key: str, value: float, step: int) -> None:
        self.pending[key] = value
        self.step = step

    def flush(self) -> None:
        if self.pending:
            self.run.log(self.pending, step=self.step)
            self.pending = {}

    def summary(self, final: dict[str, float]) -> None:
        self.run.summary.update({f"final/{key}": value for key, value in final.items()})

    def close(self, failed: bool = False) -> None:
        """Finish the W&B run, marked failed (exit code 1) unless the run finished."""
        self.flush()
        self.run.finish(exit_code=1 if failed else 0)


def _wandb_module() -> Any:
    """The wandb package, or a RunError saying how to get it (before any file exists)."""
    try:
        import wandb
    except ImportError:
        raise RunError(
            "log.wandb=true needs the wandb package: pip install 'spreadlab[wandb]'"
        ) from None
    return wandb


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


def build_trainer(cfg: RunConfig) -> Trainer:
    """The env and the algorithm's trainer for a resolved config (fresh, not yet trained); an
    InputError, naming the key, where the env or the algorithm cannot run that config (their
    own checks: a ValueError each)."""
    try:
        return _build_trainer(cfg)
    except UserError:
        raise
    except ValueError as err:
        raise InputError(str(err)) from err


def _build_trainer(cfg: RunConfig) -> Trainer:
    hidden = getattr(cfg.algo, "hidden", None)
    if isinstance(hidden, int):
        check_network_inputs(cfg.env.task(), hidden, resolve_device(cfg.env.device))
    env = build_env(cfg, cfg.seed)
    return ALGOS[cfg.algo_name].make_trainer(env, cfg.algo, cfg.train.env_steps, cfg.seed)


def build_env(cfg: RunConfig, seed: int) -> Any:
    """The training env of a resolved config, seeded with ``seed``."""
    env_options = {"compile": cfg.env.compile, "check_actions": False}
    return make_env(
        cfg.env.task(),
        backend=cfg.env.backend,
        num_envs=cfg.algo.num_envs,
        device=cfg.env.device,
        seed=seed,
        dtype=cfg.env.dtype,
        **(env_options if cfg.env.backend == "torch" else {}),
    )


def _restored(run_dir: Path, env_overrides: list[str] | None = None) -> tuple[Trainer, RunConfig]:
    """The trainer of a run directory at its latest valid checkpoint, and the run's config.

    ``env_overrides`` (``env.*`` only, e.g. ``env.n_agents=10``, ``env.backend=pettingzoo``)
    evaluate the policy on another env: the trainer is built for it on the batched env (its own
    env is never stepped: the evaluation plays ``env.backend``) and only the policy's weights are
    loaded (the critics may not fit another N); a policy whose inputs do not fit is a RunError
    saying why.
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
    refused: list[str] = []
    found = latest_valid(paths.checkpoints, refused)
    if found is None:
        raise RunError(f"{run_dir}: no valid checkpoint to evaluate ({why_none_valid(refused)})")
    written = found[1].get("config")  # (a checkpoint from before it was kept: not checked)
    if isinstance(written, dict):
        fixed = [key for key, role in cfg.key_roles().items() if role.fixed_on_resume]
        now, then = flatten(cfg.to_dict()), flatten(written)
        check_written_with(paths, now, {k: then[k] for k in fixed if k in then}, found[0].name)
    trainer = build_trainer(_on_torch(target) if overrides else cfg)
    # A checkpoint of an earlier curriculum stage holds another N's env: only its policy fits.
    stage = found[1].get("curriculum", {}).get("stage")
    in_last_stage = stage is None or stage == len(Stages(cfg).stages) - 1
    try:
        if not overrides and in_last_stage:
            trainer.load_state_dict(found[1]["trainer"])
        else:
            trainer.load_policy_state(found[1]["trainer"])
    except (KeyError, ValueError, RuntimeError) as err:
        if overrides:
            raise RunError(
                f"the policy of {run_dir} does not run with {' '.join(overrides)} "
                f"({first_line(err)}); to transfer across N, train with algo.net=attention "
                "algo.agent_ids=false (any view), or with env.num_landmark_neighbors, "
                "env.num_agent_neighbors and algo.agent_ids=false"
            ) from None
        raise RunError(
            f"{found[0].name} does not fit this version's networks for the run's config "
            f"({first_line(err)}); it was written by another version of spreadlab"
        ) from None
    return trainer, target


def _on_torch(cfg: RunConfig) -> RunConfig:
    """``cfg`` on the batched env, uncompiled: for a trainer whose env is never stepped (any
    config runs there, where mpe2 refuses some)."""
    env = dataclasses.replace(cfg.env, backend="torch", compile=False)
    return dataclasses.replace(cfg, env=env)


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
    path = eval_path(run_dir, episodes, greedy, env_overrides)
    save_episodes(path.with_suffix(".npz"), recorded)
    write_json(path, summary)
    return summary


def eval_path(
    run_dir: Path, episodes: int, greedy: bool = True, env_overrides: list[str] | None = None
) -> Path:
    """Where ``evaluate_run`` writes its summary: ``eval/<greedy|sampled>_<episodes>[_<key>=<value>
    ...].json`` (the episodes beside it, ``.npz``)."""
    name = f"{'greedy' if greedy else 'sampled'}_{episodes}"
    name += "".join(f"_{pair.replace(' ', '')}" for pair in sorted(env_overrides or []))
    return RunPaths(run_dir).eval / f"{name}.json"


def _checkpoint(paths: RunPaths, trainer: Trainer, cfg: RunConfig, stages: Stages) -> None:
    """Save the trainer, every generator, the iteration and the curriculum stage; a
    CheckpointError if the run cannot be made safe (a non-finite tensor, a full disk,
    permissions)."""
    payload = {"trainer": trainer.state_dict(), "rng": rng_states(), "iteration": trainer.iteration,
               "config": cfg.to_dict()}  # fmt: skip
    if stages.active:
        payload["curriculum"] = stages.state_dict()
    try:
        save_checkpoint(
            paths.checkpoints,
            trainer.iteration,
            payload,
            keep=cfg.train.keep_checkpoints,
        )
    except OSError as err:
        raise CheckpointError(f"checkpoint write failed: {err}") from None
