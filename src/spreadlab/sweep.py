"""Many runs into one folder: train what is missing, keep what finished, resume what stopped.

``reproduce`` and ``compare`` are plans of runs (a ``Job`` each: a resolved config and its run
directory) handed to ``run_jobs``. Before anything trains, every run directory that already holds a
run must hold this very config (``log.*`` aside), so a folder of other runs is never mixed in or
overwritten; a rerun of the same command skips the finished runs and resumes interrupted ones.
With ``jobs > 1`` the runs train in that many worker processes at once, each on its share of the
CPU threads (wall-clock figures of such runs are then per process, not of the machine alone).
"""

from __future__ import annotations

import dataclasses
import os
import signal
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from spreadlab.config import ConfigError, RunConfig, load_yaml, resolve
from spreadlab.training import EXIT_INTERRUPTED, EXIT_OK, RunError, RunPaths, read_status, train_run


@dataclass(frozen=True)
class Job:
    """One run of a plan."""

    label: str
    """How progress lines name it (``qmix seed 2``)."""
    group: str
    """Runs of one group take about as long (the ETA averages within a group)."""
    cfg: RunConfig
    run_dir: Path


def check_existing(job: Job) -> None:
    """A run already in ``job.run_dir`` must be this very config (then it is kept or resumed)."""
    paths = RunPaths(job.run_dir)
    if not paths.config.is_file():
        return
    try:
        saved = resolve(load_yaml(paths.config), [])
    except ConfigError as err:
        raise RunError(f"{job.run_dir} holds a run this version cannot read ({err})") from None
    old, new = saved.to_dict(), job.cfg.to_dict()
    old.pop("log", None), new.pop("log", None)  # how a run reports does not change what it is
    changed = differences(old, new)
    if changed:
        raise RunError(
            f"{job.run_dir} holds a run with other settings ({', '.join(changed)}); "
            "use another --out, the same settings as before, or remove it"
        )
    status = read_status(paths)
    if status.get("status") == "failed":
        reason = status.get("reason", "see its status.json")
        raise RunError(f"{job.run_dir} failed earlier ({reason}); remove it to train it again")


def differences(old: dict[str, Any], new: dict[str, Any], prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two nested dicts."""
    keys = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            keys += differences(a, b, f"{prefix}{key}.")
        elif a != b:
            keys.append(f"{prefix}{key}")
    return keys


def run_jobs(jobs: list[Job], say: Callable[[str], None], workers: int = 1) -> None:
    """Train every job that has not finished; a RunError names the first that failed."""
    for job in jobs:  # refuse before training anything
        check_existing(job)
    todo = []
    for index, job in enumerate(jobs):
        label = f"[{index + 1}/{len(jobs)}] {job.label}"
        if read_status(RunPaths(job.run_dir)).get("status") == "finished":
            say(f"{label}: finished earlier, kept ({job.run_dir})")
        else:
            todo.append((label, job))
    durations: dict[str, list[float]] = {}
    if workers <= 1 or len(todo) <= 1:
        for i, (label, job) in enumerate(todo):
            say(f"{label}: training {job.cfg.train.env_steps:,} env steps into {job.run_dir}")
            t0 = time.perf_counter()
            _finish(label, job, _train(job.cfg, job.run_dir, threads=0))
            durations.setdefault(job.group, []).append(time.perf_counter() - t0)
            eta = _eta(todo[i + 1 :], durations)
            say(f"{label}: done in {durations[job.group][-1]:.0f} s; {eta}")
        return
    _parallel(todo, say, workers, durations)


def _cpus() -> int:
    """CPUs this process may use (its affinity, e.g. a container's share), not the machine's."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _parallel(
    todo: list[tuple[str, Job]],
    say: Callable[[str], None],
    workers: int,
    durations: dict[str, list[float]],
) -> None:
    """``todo`` in ``workers`` processes. If one fails, or this process is interrupted or sent
    SIGTERM, the others are sent SIGTERM (each checkpoints and stops, resumable) before the
    error is reported, so no worker is left training unsupervised."""
    threads = max(1, _cpus() // workers)
    pending = list(todo)
    running: dict[Future[int], tuple[str, Job, float]] = {}
    pool = ProcessPoolExecutor(workers, mp_context=get_context("spawn"))
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        while pending or running:
            while pending and len(running) < workers:
                label, job = pending.pop(0)
                # Workers print nothing: their bars would interleave; this process reports.
                log = dataclasses.replace(job.cfg.log, progress="off")
                cfg = dataclasses.replace(job.cfg, log=log)
                say(f"{label}: training {cfg.train.env_steps:,} env steps into {job.run_dir}")
                future = pool.submit(_train, cfg, job.run_dir, threads)
                running[future] = (label, job, time.perf_counter())
            done, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for future in done:
                label, job, t0 = running.pop(future)
                _finish(label, job, future.result())
                durations.setdefault(job.group, []).append(time.perf_counter() - t0)
                left = pending + [(v[0], v[1]) for v in running.values()]
                eta = _eta(left, durations, workers)
                say(f"{label}: done in {durations[job.group][-1]:.0f} s; {eta}")
    except BaseException:
        if running:
            say(f"stopping {len(running)} run(s) in progress (each checkpoints first)")
        for process in list(getattr(pool, "_processes", {}).values()):
            if process.is_alive():
                process.terminate()  # SIGTERM: the worker's train_run checkpoints and exits
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
    pool.shutdown(wait=True)


def _raise_interrupt(signum: int, _frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def _train(cfg: RunConfig, run_dir: Path, threads: int) -> int:
    """One run (in this process, or in a worker with ``threads`` CPU threads)."""
    if threads:
        import torch

        torch.set_num_threads(threads)
    return train_run(cfg, run_dir, resume=RunPaths(run_dir).config.is_file())


def _finish(label: str, job: Job, code: int) -> None:
    if code == EXIT_INTERRUPTED:
        raise RunError(f"{label} was interrupted; run the same command again to resume it")
    if code != EXIT_OK:
        reason = read_status(RunPaths(job.run_dir)).get("reason", "see its status.json")
        raise RunError(f"{label} failed ({reason}); remove {job.run_dir} to train it again")


def _eta(
    remaining: list[tuple[str, Job]], durations: dict[str, list[float]], workers: int = 1
) -> str:
    """Time left, from the mean duration of the finished runs of each group (a rough figure:
    runs in progress count whole, and ``workers`` runs go at once)."""
    if not remaining:
        return "all runs done"
    known, longest, unknown = 0.0, 0.0, set()
    for _, job in remaining:
        done = durations.get(job.group)
        if done:
            known += sum(done) / len(done)
            longest = max(longest, sum(done) / len(done))
        else:
            unknown.add(job.group)
    known = max(known / workers, longest)
    minutes = f"about {known / 60:.0f} min" if known >= 60 else "under a minute"
    text = f"{minutes} left" if known else "time left:"
    if unknown:
        names = ", ".join(sorted(unknown))
        text += f"{' plus' if known else ''} the {names} runs (timed after their first)"
    return text
