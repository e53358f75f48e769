"""The job runner's recovery when its pool breaks (a worker process dies): no run retried
forever, the killed worker's run reported, the others queued again."""

from __future__ import annotations

from concurrent.futures import Future
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from spreadlab.config import RunConfig, resolve
from spreadlab.jobs import Job, Pool, _parallel
from spreadlab.rundir import RunPaths, read_status, write_status


class BreakingPool(Pool):
    """Every run submitted is lost with the pool; ``killed`` is what restart reports."""

    cpus = 2

    def __init__(self, killed: set[int]) -> None:
        self.killed = killed
        self.submitted: list[Path] = []

    def submit(self, cfg: RunConfig, run_dir: Path, threads: int) -> Future[int]:
        self.submitted.append(run_dir)
        future: Future[int] = Future()
        future.set_exception(BrokenProcessPool("a worker died"))
        return future

    def restart(self) -> set[int]:
        return self.killed

    def stop(self) -> None:
        pass

    def close(self) -> None:
        pass


def jobs(tmp_path: Path, count: int) -> list[tuple[str, Job]]:
    cfg = resolve({}, ["train.env_steps=100"])
    return [(f"run {i}", Job(f"run {i}", "g", cfg, tmp_path / f"s{i}")) for i in range(count)]


def test_a_run_lost_with_its_pool_twice_is_reported_not_retried_forever(tmp_path):
    pool = BreakingPool(killed=set())
    failures = _parallel(jobs(tmp_path, 2), lambda _: None, 2, {}, keep_going=True, pool=pool)
    assert sorted(pool.submitted) == sorted([tmp_path / "s0", tmp_path / "s1"] * 2)
    assert len(failures) == 2 and all("died twice" in f for f in failures), failures


def test_the_killed_workers_run_is_reported_at_once_and_the_other_queued_again(tmp_path):
    todo = jobs(tmp_path, 2)
    for pid, (_, job) in zip((111, 222), todo, strict=True):
        paths = RunPaths(job.run_dir)
        paths.root.mkdir()
        paths.config.write_text("seed: 0\n")
        write_status(paths, "running", pid=pid)
    pool = BreakingPool(killed={111})
    failures = _parallel(todo, lambda _: None, 2, {}, keep_going=True, pool=pool)
    # s0's worker was killed: reported on its first loss; s1 was only stopped: tried again
    assert pool.submitted.count(tmp_path / "s0") == 1
    assert pool.submitted.count(tmp_path / "s1") == 2
    assert failures[0].startswith("run 0 crashed: its worker process died (killed")
    assert read_status(RunPaths(tmp_path / "s0"))["status"] == "interrupted"
