"""The job runner: a run whose process is killed is resumed once, then reported (never retried
forever), the others go on; a run's process reports its outcome, a user error in one line."""

from __future__ import annotations

from concurrent.futures import Future
from pathlib import Path

from spreadlab.config import RunConfig, resolve
from spreadlab.jobs import Job, JobKilledError, LocalPool, Pool, _parallel
from spreadlab.rundir import RunPaths, read_status, write_status

TINY = ["algo.num_envs=4", "algo.hidden=8", "algo.epochs=1", "algo.minibatches=1",
        "train.env_steps=200", "train.eval_every=0", "train.final_eval_episodes=2",
        "env.compile=false", "log.progress=off"]  # fmt: skip


class KillingPool(Pool):
    """Runs whose process is killed the first ``kills[run_dir]`` times they are submitted (every
    time: a large count); the others finish (their status written as a finished run's)."""

    cpus = 2

    def __init__(self, kills: dict[Path, int]) -> None:
        self.kills = kills
        self.submitted: list[Path] = []

    def submit(self, cfg: RunConfig, run_dir: Path, threads: int) -> Future[int]:
        self.submitted.append(run_dir)
        future: Future[int] = Future()
        if self.submitted.count(run_dir) <= self.kills.get(run_dir, 0):
            future.set_exception(JobKilledError("signal SIGKILL"))
        else:
            paths = RunPaths(run_dir)
            paths.root.mkdir(exist_ok=True)
            write_status(paths, "finished")
            future.set_result(0)
        return future

    def stop(self) -> None:
        pass

    def close(self) -> None:
        pass


def jobs(tmp_path: Path, count: int) -> list[tuple[str, Job]]:
    cfg = resolve({}, ["train.env_steps=100"])
    return [(f"run {i}", Job(f"run {i}", "g", cfg, tmp_path / f"s{i}")) for i in range(count)]


def test_a_run_killed_twice_is_reported_not_retried_forever(tmp_path):
    todo = jobs(tmp_path, 2)
    for _, job in todo:  # each has a run directory to resume
        paths = RunPaths(job.run_dir)
        paths.root.mkdir()
        paths.config.write_text("seed: 0\n")
    pool = KillingPool({tmp_path / "s0": 99, tmp_path / "s1": 99})
    said: list[str] = []
    failures = _parallel(todo, said.append, 2, {}, keep_going=True, pool=pool)
    assert sorted(pool.submitted) == sorted([tmp_path / "s0", tmp_path / "s1"] * 2)
    assert len(failures) == 2 and all("killed twice" in f for f in failures), failures
    assert sum("resuming it from its last checkpoint" in line for line in said) == 2, said
    # Resumable: marked interrupted, not failed.
    assert read_status(RunPaths(tmp_path / "s0"))["status"] == "interrupted"


def test_a_run_killed_once_is_resumed_and_the_others_go_on(tmp_path):
    pool = KillingPool({tmp_path / "s0": 1})
    failures = _parallel(jobs(tmp_path, 3), lambda _: None, 2, {}, keep_going=True, pool=pool)
    assert failures == []
    assert pool.submitted.count(tmp_path / "s0") == 2
    assert pool.submitted.count(tmp_path / "s1") == pool.submitted.count(tmp_path / "s2") == 1
    assert all(read_status(RunPaths(tmp_path / f"s{i}"))["status"] == "finished" for i in range(3))


def test_a_local_run_trains_in_a_process_of_its_own(tmp_path):
    """LocalPool: the run trains in a child process (its config sent on stdin) to the end; a run
    that cannot start comes back as the one-line error the command would give."""
    pool = LocalPool()
    run = tmp_path / "run"
    done = pool.submit(resolve({}, TINY), run, 1)
    assert done.result(timeout=300) == 0
    assert read_status(RunPaths(run))["status"] == "finished"
    blocked = tmp_path / "a-file"
    blocked.write_text("x")
    refused = pool.submit(resolve({}, TINY), blocked, 1)
    err = refused.exception(timeout=300)
    assert "exists and is not a directory" in str(err), err
    pool.close()
