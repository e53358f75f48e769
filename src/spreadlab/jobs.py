"""The job runner: many runs into one folder, kept, resumed or trained, here or on a pool.

``reproduce``, ``compare`` and ``sweep`` are plans of runs (a ``Job`` each: a resolved config and
its run directory) handed to ``run_jobs``. Before anything trains, every run directory that
already holds a run must hold this very config (keys of ``Role.LOGGING`` aside), so a folder of
other runs is never mixed in or overwritten; a rerun of the same command skips the finished runs
and resumes interrupted ones. With ``jobs > 1`` the runs train that many at once, each in a
process of its own (``LocalPool``: ``python -m spreadlab.jobs``, which trains one run and exits)
or as Ray tasks (``RayPool``), each on its share of the CPU threads (wall-clock figures of such
runs are then per process, not of the machine alone). A run's outcome is its process's exit
status and its ``status.json``. A run whose process is killed (SIGKILL, out of memory) is
resumed once from its last checkpoint; killed again, it is reported and the others go on.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from spreadlab.common.errors import UserError, first_line
from spreadlab.common.provenance import cpu_count
from spreadlab.config import ConfigError, RunConfig, load_saved, resolve, same_run_changes
from spreadlab.rundir import RunDirError, RunPaths, read_status, write_status
from spreadlab.training import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, RunError, train_run


@dataclass(frozen=True)
class Job:
    """One run of a plan."""

    label: str
    """How progress lines name it (``qmix seed 2``)."""
    group: str
    """Runs of one group take about as long (the ETA averages within a group)."""
    cfg: RunConfig
    run_dir: Path


def check_existing(job: Job, failed_ok: bool = False) -> None:
    """A run already in ``job.run_dir`` must be this very config (then it is kept or resumed);
    one that failed earlier is refused unless ``failed_ok`` (a sweep reports it and goes on)."""
    paths = RunPaths(job.run_dir)
    if not paths.config.is_file():
        return
    try:
        saved = resolve(load_saved(paths.config), [])
    except ConfigError as err:
        raise RunError(f"{job.run_dir} holds a run this version cannot read ({err})") from None
    changed = same_run_changes(saved, job.cfg)
    if changed:
        raise RunError(
            f"{job.run_dir} holds a run with other settings ({', '.join(changed)}); "
            "use another --out, the same settings as before, or remove it"
        )
    status = read_status(paths)
    if status.get("status") == "failed" and not failed_ok:
        reason = status.get("reason", "see its status.json")
        raise RunError(f"{job.run_dir} failed earlier ({reason}); remove it to train it again")


def run_jobs(
    jobs: list[Job],
    say: Callable[[str], None],
    workers: int | None = 1,
    keep_going: bool = False,
    on_start: Callable[[], None] | None = None,
    pool: Callable[[], Pool] | None = None,
) -> list[str]:
    """Train every job that has not finished, ``workers`` at once (None: one per CPU), in
    this process and local workers, or on the ``pool`` made (once there is work) by the given
    factory. Without ``keep_going`` the first failure is a RunError; with it, every failure
    (one line each, also of runs that failed earlier) is returned once the others are done.
    ``on_start`` runs once every job has been checked and before any trains (to write an index
    of the runs)."""
    for job in jobs:  # refuse before training anything
        check_existing(job, failed_ok=keep_going)
    if on_start is not None:
        on_start()
    todo, failures = [], []
    for index, job in enumerate(jobs):
        label = f"[{index + 1}/{len(jobs)}] {job.label}"
        status = read_status(RunPaths(job.run_dir))
        if status.get("status") == "finished":
            say(f"{label}: finished earlier, kept ({job.run_dir})")
        elif status.get("status") == "failed":  # only with keep_going (check_existing)
            reason = status.get("reason", "see its status.json")
            failures.append(f"{label} failed earlier ({reason}); remove {job.run_dir} to retry")
            say(failures[-1])
        else:
            todo.append((label, job))
    durations: dict[str, list[float]] = {}
    if pool is not None:
        if not todo:
            return failures
        made = pool()
        return failures + _parallel(todo, say, workers or made.cpus, durations, keep_going, made)
    workers = workers or cpu_count()
    if workers <= 1 or len(todo) <= 1:
        for i, (label, job) in enumerate(todo):
            say(f"{label}: training {job.cfg.train.env_steps:,} env steps into {job.run_dir}")
            t0 = time.perf_counter()
            run = functools.partial(_train, job.cfg, job.run_dir, 0)
            if not _settle(label, job, run, keep_going, failures, say):
                continue
            durations.setdefault(job.group, []).append(time.perf_counter() - t0)
            eta = _eta(todo[i + 1 :], durations)
            say(f"{label}: done in {durations[job.group][-1]:.0f} s; {eta}")
        return failures
    return failures + _parallel(todo, say, workers, durations, keep_going)


def _settle(
    label: str,
    job: Job,
    outcome: Callable[[], int],
    keep_going: bool,
    failures: list[str],
    say: Callable[[str], None],
) -> bool:
    """Whether the run ``outcome()`` finished; a failure raises, or with ``keep_going`` is
    recorded in ``failures`` (and said) instead."""
    try:
        _finish(label, job, outcome())
    except Exception as err:
        if not keep_going:
            raise
        failures.append(_failure(label, job, err))
        say(failures[-1])
        return False
    return True


class JobKilledError(Exception):
    """A run's process ended by a signal the runner did not send (SIGKILL, the kernel's
    out-of-memory killer)."""


class JobCrashedError(Exception):
    """A run's process ended on an error of its own (its first line is the message)."""


def _killed(
    label: str,
    job: Job,
    err: JobKilledError,
    kills: int,
    pending: list[tuple[str, Job]],
    keep_going: bool,
    failures: list[str],
    say: Callable[[str], None],
) -> None:
    """A run whose process was killed (for the ``kills``-th time). One that had finished or
    failed first is settled as such; killed once, it goes back to the front of the queue and
    resumes from its last checkpoint; killed twice, it is reported as crashed, resumable."""
    paths = RunPaths(job.run_dir)
    state = read_status(paths).get("status")
    if state in ("finished", "failed"):
        code = EXIT_OK if state == "finished" else EXIT_FAILED
        if _settle(label, job, lambda: code, keep_going, failures, say) and state == "finished":
            say(f"{label}: finished")
        return
    if kills < 2:
        say(f"{label}: its process was killed ({err}); resuming it from its last checkpoint")
        pending.insert(0, (label, job))
        return
    reason = f"its process was killed twice ({err})"
    if paths.is_run():
        write_status(paths, "interrupted", reason=reason)  # resumable from its last checkpoint
    message = f"{label} crashed: {reason}; run the same command again to resume it"
    if not keep_going:
        raise RunError(message)
    failures.append(message)
    say(message)


def _failure(label: str, job: Job, err: Exception) -> str:
    if isinstance(err, RunDirError):  # a RunError, or a directory in use: its own one line
        return str(err)
    told = str(err) if isinstance(err, JobCrashedError) else first_line(err)
    return f"{label} crashed ({told}); see {job.run_dir}/status.json"


def _parallel(
    todo: list[tuple[str, Job]],
    say: Callable[[str], None],
    workers: int,
    durations: dict[str, list[float]],
    keep_going: bool = False,
    pool: Pool | None = None,
) -> list[str]:
    """``todo`` on ``pool`` (default: local processes), ``workers`` runs at once. If one fails,
    or this process is interrupted or sent SIGTERM, the runs in progress are told to stop (each
    checkpoints first, resumable) before the error is reported, so no run is left training
    unsupervised."""
    pool = pool if pool is not None else LocalPool()
    threads = pool.threads_per_run(workers)
    failures: list[str] = []
    pending = list(todo)
    running: dict[Future[int], tuple[str, Job, float]] = {}
    kills: dict[Path, int] = {}  # runs whose process was killed, by run directory
    try:
        previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    except ValueError:  # not the main thread: SIGTERM stays as it was
        previous = None
    try:
        while pending or running:
            while pending and len(running) < workers:
                label, job = pending.pop(0)
                # Workers print nothing: their bars would interleave; this process reports.
                log = dataclasses.replace(job.cfg.log, progress="off")
                cfg = dataclasses.replace(job.cfg, log=log)
                say(f"{label}: training {cfg.train.env_steps:,} env steps into {job.run_dir}")
                future = pool.submit(cfg, job.run_dir.absolute(), threads)
                running[future] = (label, job, time.perf_counter())
            done, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for future in done:
                label, job, t0 = running.pop(future)
                err = future.exception()
                if isinstance(err, JobKilledError):
                    kills[job.run_dir] = kills.get(job.run_dir, 0) + 1
                    _killed(label, job, err, kills[job.run_dir], pending, keep_going, failures,
                            say)  # fmt: skip
                    continue
                if not _settle(label, job, future.result, keep_going, failures, say):
                    continue
                durations.setdefault(job.group, []).append(time.perf_counter() - t0)
                left = pending + [(v[0], v[1]) for v in running.values()]
                eta = _eta(left, durations, workers)
                say(f"{label}: done in {durations[job.group][-1]:.0f} s; {eta}")
    except BaseException:
        if running:
            say(f"stopping {len(running)} run(s) in progress (each checkpoints first)")
        pool.stop()
        raise
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    pool.close()
    return failures


class Pool:
    """Where the runs of ``_parallel`` train: ``submit`` one, ``stop`` all (each checkpoints and
    exits, resumable), ``close`` once all are done. ``cpus``: how many it has."""

    cpus: int = 1

    def threads_per_run(self, workers: int) -> int:
        return max(1, cpu_count() // workers)

    def submit(self, cfg: RunConfig, run_dir: Path, threads: int) -> Future[int]:
        raise NotImplementedError

    def stop(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


class LocalPool(Pool):
    """A process per run on this machine: ``python -m spreadlab.jobs RUN_DIR THREADS`` with the
    run's config on its stdin (a fresh interpreter, clean of this one's state), which trains
    the run and writes its outcome as one JSON line on stdout. Its stderr is this process's (the
    run's notices, labelled with its directory)."""

    def __init__(self) -> None:
        self.cpus = cpu_count()
        self._children: dict[Future[int], subprocess.Popen[bytes]] = {}
        self._stopping = False

    def submit(self, cfg: RunConfig, run_dir: Path, threads: int) -> Future[int]:
        future: Future[int] = Future()
        child = subprocess.Popen(
            [sys.executable, "-m", "spreadlab.jobs", str(run_dir), str(threads)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
        )
        self._children[future] = child
        threading.Thread(target=self._await, args=(future, child, cfg), daemon=True).start()
        return future

    def _await(self, future: Future[int], child: subprocess.Popen[bytes], cfg: RunConfig) -> None:
        """Send the child its config, wait for it, and settle ``future`` from its outcome."""
        assert child.stdin is not None and child.stdout is not None
        try:
            child.stdin.write(yaml.safe_dump(cfg.to_dict()).encode())
            child.stdin.close()
        except OSError:  # it ended before reading its config: its exit status tells why
            pass
        told = child.stdout.read().decode(errors="replace").strip().splitlines()
        code = child.wait()
        self._children.pop(future, None)
        outcome = _outcome(told[-1]) if told else None
        if code < 0:
            if self._stopping and -code in (signal.SIGTERM, signal.SIGINT):
                future.set_result(EXIT_INTERRUPTED)  # stopped before it could checkpoint
            else:
                future.set_exception(JobKilledError(f"signal {signal.Signals(-code).name}"))
        elif outcome is None:
            told_why = f"its process exited with status {code} and no outcome; see its traceback"
            future.set_exception(JobCrashedError(told_why))
        elif outcome.get("user_error"):
            future.set_exception(RunError(outcome["user_error"]))
        elif outcome.get("crash"):
            future.set_exception(JobCrashedError(outcome["crash"]))
        else:
            future.set_result(int(outcome["code"]))

    def stop(self) -> None:
        self._stopping = True
        children = list(self._children.values())
        for child in children:
            if child.poll() is None:
                child.terminate()  # SIGTERM: the run's train_run checkpoints and exits
        for child in children:
            child.wait()

    def close(self) -> None:
        for child in list(self._children.values()):
            child.wait()


def _outcome(line: str) -> dict[str, Any] | None:
    try:
        told = json.loads(line)
    except ValueError:
        return None
    return told if isinstance(told, dict) and "code" in told else None


def _child(argv: list[str]) -> int:
    """``python -m spreadlab.jobs RUN_DIR THREADS``: train the run whose config is on stdin, and
    print its outcome as one JSON line: the exit status, and the message of a user error (the
    run cannot start or resume as asked) or of a crash."""
    from spreadlab.common.memory import keep_freed_memory

    run_dir, threads = Path(argv[0]), int(argv[1])
    keep_freed_memory()  # a training process, as `spreadlab train` is (common/memory.py)
    outcome: dict[str, Any]
    try:
        cfg = resolve(yaml.safe_load(sys.stdin.read()), [])
        outcome = {"code": _train(cfg, run_dir, threads)}
    except UserError as err:
        outcome = {"code": 2, "user_error": str(err)}
    except KeyboardInterrupt:
        outcome = {"code": EXIT_INTERRUPTED}
    except Exception as err:
        outcome = {"code": EXIT_FAILED, "crash": first_line(err)}
    print(json.dumps(outcome), flush=True)
    return int(outcome["code"])


class RayPool(Pool):
    """Ray tasks, one per run, each asking for ``threads`` CPUs: on a local Ray started here, or
    on the cluster at ``address``. Every node must have spreadlab installed and see the output
    folder at the same path (a shared file system), since each run writes its own directory."""

    STOP_WAIT_S = 300

    def __init__(self, address: str | None, say: Callable[[str], None]) -> None:
        try:
            import ray
        except ImportError:
            raise RunError(
                "the ray backend needs Ray: pip install 'spreadlab[ray]' (or use --backend local)"
            ) from None
        import logging

        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            options: dict[str, Any] = {"logging_level": logging.ERROR, "log_to_driver": False}
            try:
                if address:
                    ray.init(address=address, **options)
                else:  # a new local instance, even if RAY_ADDRESS names a cluster
                    ray.init(address="local", num_cpus=cpu_count(), include_dashboard=False,
                             object_store_memory=100 * 2**20, **options)  # fmt: skip
            except Exception as err:
                where = f"the Ray cluster at {address}" if address else "a local Ray"
                raise RunError(f"could not start {where}: {first_line(err)}") from None
        nodes = [n for n in ray.nodes() if n.get("Alive")]
        cpus = [int(n.get("Resources", {}).get("CPU", 0)) for n in nodes]
        self.cpus, self._largest = sum(cpus), max(cpus, default=0)
        if self._largest < 1:
            self.close()
            raise RunError("the Ray cluster has no CPUs to train on")
        self._say = say
        where = f"Ray cluster at {address}" if address else "local Ray"
        say(f"{where}: {len(nodes)} node(s), {self.cpus} CPU(s)")
        self._task = ray.remote(_train)
        self._refs: dict[Future[int], Any] = {}

    def threads_per_run(self, workers: int) -> int:
        # A task must fit on one node: never ask for more CPUs than the largest has.
        return max(1, min(self.cpus // workers, self._largest))

    def submit(self, cfg: RunConfig, run_dir: Path, threads: int) -> Future[int]:
        # A task whose worker dies is run once more by Ray itself (it resumes the run from its
        # last checkpoint), as a local run killed once is.
        ref = self._task.options(num_cpus=threads, max_retries=1).remote(cfg, run_dir, threads)
        future: Future[int] = Future()

        def settle(done: Future[int]) -> None:
            self._refs.pop(future, None)
            try:
                future.set_result(done.result())
            except Exception as err:  # a RayTaskError carries the run's own error as its cause
                future.set_exception(getattr(err, "cause", None) or err)

        self._refs[future] = ref
        ref.future().add_done_callback(settle)
        return future

    def stop(self) -> None:
        refs = list(self._refs.values())
        try:
            for ref in refs:
                self._ray.cancel(ref)  # SIGINT in the task: train_run checkpoints and returns
            if refs:
                _, late = self._ray.wait(refs, num_returns=len(refs), timeout=self.STOP_WAIT_S)
                if late:
                    self._say(f"{len(late)} run(s) did not stop within {self.STOP_WAIT_S} s; "
                              "they resume from their last checkpoint")  # fmt: skip
        finally:
            self.close()

    def close(self) -> None:
        if self._started:
            self._ray.shutdown()


def _raise_interrupt(signum: int, _frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def _train(cfg: RunConfig, run_dir: Path, threads: int) -> int:
    """One run (in this process, or in a worker with ``threads`` CPU threads)."""
    if threads:
        import torch

        torch.set_num_threads(threads)
    return train_run(cfg, run_dir, resume=RunPaths(run_dir).is_run(), label=str(run_dir))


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


if __name__ == "__main__":
    sys.exit(_child(sys.argv[1:]))
