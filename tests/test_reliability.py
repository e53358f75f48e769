"""Ways a run can lose data, as acceptance tests: each fails until the reliability fix lands.

Black-box through ``spreadlab.cli.main(argv)`` (in this process: fast, since torch is already
imported) and through ``python -m spreadlab.cli`` (where another process is the point: a run
held by one while another asks for it, a sweep's workers, a memory limit). Timeouts are only
safety nets; nothing here asserts on how long anything takes.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from spreadlab.cli import main
from spreadlab.config import ConfigError, resolve
from spreadlab.training import DivergenceGuard

SRC = Path(__file__).resolve().parents[1] / "src"
ITERATIONS = 5
TINY = [
    "algo.num_envs=8",
    "algo.hidden=16",
    "algo.epochs=1",
    "algo.minibatches=1",
    f"train.env_steps={ITERATIONS * 8 * 25}",
    "train.checkpoint_every=1",
    "train.eval_every=0",
    "train.eval_episodes=2",
    "train.final_eval_episodes=2",
    "env.compile=false",
    "log.progress=off",
    "seed=3",
]  # 5 iterations of 8 envs x 25 steps, a checkpoint after each (the newest two are kept)
NEWEST, OLDER = "ckpt_00000005.pt", "ckpt_00000004.pt"

SWEEP = """
algos: [ippo]
seeds: 4
budget: 3000
settings:
  algo.num_envs: 8
  algo.hidden: 16
  algo.epochs: 1
  algo.minibatches: 1
  env.compile: false
  train.eval_every: 0
  train.eval_episodes: 2
  train.final_eval_episodes: 2
  train.checkpoint_every: 1
"""  # 4 runs of 15 iterations each

linux_proc = pytest.mark.skipif(
    not Path("/proc/self/fd").is_dir(), reason="finds worker processes through /proc"
)


# ----------------------------------------------------------------------------- helpers


def cli_env() -> dict[str, str]:
    """The environment of a ``python -m spreadlab.cli`` child: this checkout's sources first."""
    path = os.pathsep.join(p for p in (str(SRC), os.environ.get("PYTHONPATH")) if p)
    return {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1"}


def spreadlab(
    *args: str, timeout: float = 180, memory: int | None = None
) -> subprocess.CompletedProcess[str]:
    """``spreadlab ARGS`` in a child process (address space capped at ``memory`` bytes)."""

    def cap() -> None:
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (memory, memory))

    return subprocess.run(
        [sys.executable, "-m", "spreadlab.cli", *args],
        capture_output=True,
        text=True,
        check=False,
        env=cli_env(),
        timeout=timeout,
        preexec_fn=cap if memory is not None else None,
    )


def start(*args: str) -> subprocess.Popen[str]:
    """``spreadlab ARGS`` in the background, in a session of its own (so its group can go)."""
    return subprocess.Popen(
        [sys.executable, "-m", "spreadlab.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=cli_env(),
        start_new_session=True,
    )


def stop_group(proc: subprocess.Popen[str]) -> None:
    """Whatever is left of ``proc`` and its children (safety net after a failed assertion)."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()


def run_main(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    """``spreadlab ARGV`` in this process: its exit status and what it wrote on stderr."""
    capsys.readouterr()
    code = main(list(argv))
    return code, capsys.readouterr().err


def iterations(run: Path) -> list[int]:
    """The iteration of every row of metrics.jsonl (each must be whole JSON)."""
    return [json.loads(line)["iteration"] for line in (run / "metrics.jsonl").open()]


def set_status(run: Path, state: str) -> None:
    """As a run left by a crash or a stop would be (so ``--resume`` has something to do)."""
    (run / "status.json").write_text(json.dumps({"status": state}) + "\n")


def status(run: Path) -> dict[str, Any]:
    return dict(json.loads((run / "status.json").read_text()))


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("spreadlab: error: "), err
    return lines[0]


def wait_until(what: Callable[[], Any], proc: subprocess.Popen[str], timeout: float = 120) -> Any:
    """Poll ``what()`` until it is truthy (and return it); fail if ``proc`` ends first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = what()
        if found:
            return found
        if proc.poll() is not None:
            raise AssertionError(f"ended early ({proc.returncode}): {proc.communicate()[1]}")
        time.sleep(0.02)
    raise AssertionError("timed out waiting")


def dead_pid() -> int:
    """The id of a process that has exited and been reaped."""
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def children(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (from /proc/*/stat)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rpartition(")")[2].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def training(parent: int, runs: list[Path]) -> dict[int, Path]:
    """Which of ``runs`` the children of ``parent`` are training, by process id (a worker holds
    its run's metrics.jsonl open while it trains)."""
    targets = {str((run / "metrics.jsonl").resolve()): run for run in runs}
    found = {}
    for pid in children(parent):
        try:
            fds = list(Path(f"/proc/{pid}/fd").iterdir())
        except OSError:
            continue
        for fd in fds:
            try:
                link = os.readlink(fd)
            except OSError:
                continue
            if link in targets:
                found[pid] = targets[link]
    return found


def cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


@pytest.fixture(scope="module")
def base_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished tiny run: 5 rows, checkpoints 4 and 5, config with log.progress=off."""
    run = tmp_path_factory.mktemp("base") / "run"
    assert main(["train", "--run-dir", str(run), *TINY]) == 0
    assert iterations(run) == list(range(1, ITERATIONS + 1))
    assert sorted(p.name for p in (run / "checkpoints").glob("*.pt")) == [OLDER, NEWEST]
    return run


@pytest.fixture
def run(base_run: Path, tmp_path: Path) -> Path:
    """A copy of the finished tiny run, for this test to damage."""
    return Path(shutil.copytree(base_run, tmp_path / "run"))


def truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:1000])


# ----------------------------------------------------------------------------- 1: all corrupt


def test_resume_with_every_checkpoint_corrupt_refuses_and_keeps_the_rows(run, capsys):
    """Every kept checkpoint corrupt: --resume refuses (exit 2, one line naming the files)
    instead of silently training from iteration 0 over the run's rows."""
    before = (run / "metrics.jsonl").read_bytes()
    for name in (OLDER, NEWEST):
        truncate(run / "checkpoints" / name)
    set_status(run, "interrupted")
    code, err = run_main(capsys, "train", "--resume", str(run))
    assert code == 2, f"exit {code}, stderr {err!r}: it trained again from iteration 0"
    line = one_error_line(err)
    assert OLDER in line and NEWEST in line, line
    assert (run / "metrics.jsonl").read_bytes() == before


def test_eval_names_each_refused_checkpoint_and_why(run, capsys):
    """Every checkpoint refused: eval says which file and why, in one line (as resume does),
    and no library warning reaches the user, however the file was damaged."""
    truncate(run / "checkpoints" / NEWEST)  # no longer matches its checksum
    older = run / "checkpoints" / OLDER
    damaged = b"\x80\x04" + older.read_bytes()[2:]  # a pickle header torch would warn about
    older.write_bytes(damaged)
    older.with_suffix(".sha256").write_text(hashlib.sha256(damaged).hexdigest())
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a warning of torch's would fail the command here
        code, err = run_main(capsys, "eval", str(run), "--episodes", "2")
    assert code == 2, err
    line = one_error_line(err)
    assert f"{NEWEST}: checksum mismatch" in line and f"{OLDER}: unreadable" in line, line
    assert "Warning" not in err, err


@pytest.mark.parametrize("command", ["eval", "report", "render"])
def test_an_edited_config_is_refused_naming_config_yaml_and_the_key(run, capsys, command):
    """config.yaml edited after the run (n_agents 3 -> 5): eval (against the checkpoint it
    picks), report and render (against the saved final episodes) refuse it in one line naming
    config.yaml and the key, and nothing of the run is written or lost."""
    config = run / "config.yaml"
    assert "n_agents: 3" in config.read_text()
    config.write_text(config.read_text().replace("n_agents: 3", "n_agents: 5"))
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    args = {"eval": ["eval", str(run), "--episodes", "2"],
            "report": ["report", str(run), "--output", str(run.parent / "report.html")],
            "render": ["render", str(run), "--episodes", "1"]}[command]  # fmt: skip
    code, err = run_main(capsys, *args)
    assert code == 2, err
    line = one_error_line(err)
    assert "config.yaml" in line and "env.n_agents is 5 there, 3 in" in line, line
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before


def test_restart_keeps_the_previous_rows_beside_the_new_ones(run, capsys):
    """``--resume RUN --restart`` (asked for explicitly) trains from iteration 0, keeping the
    old rows in a metrics.jsonl.* file of the run directory."""
    before = (run / "metrics.jsonl").read_bytes()
    for name in (OLDER, NEWEST):
        truncate(run / "checkpoints" / name)
    set_status(run, "interrupted")
    code, err = run_main(capsys, "train", "--resume", str(run), "--restart")
    assert code == 0, err
    assert iterations(run) == list(range(1, ITERATIONS + 1))
    assert status(run)["status"] == "finished"
    kept = sorted(run.glob("metrics.jsonl.*"))
    assert [p for p in kept if p.read_bytes() == before], kept


def test_a_checkpoint_cut_short_starts_over_and_keeps_the_rows(run, capsys):
    """A run killed while writing its first checkpoint (the .pt without its checksum file:
    never finished, not damaged) trains again from the start without being asked, and the
    rows it had are kept beside the new ones."""
    before = (run / "metrics.jsonl").read_bytes()
    for name in (OLDER, NEWEST):
        (run / "checkpoints" / name).with_suffix(".sha256").unlink()
    set_status(run, "interrupted")
    code, err = run_main(capsys, "train", "--resume", str(run))
    assert code == 0, err
    assert "from the beginning" in err
    assert iterations(run) == list(range(1, ITERATIONS + 1))
    assert [p for p in run.glob("metrics.jsonl.*") if p.read_bytes() == before]


# ----------------------------------------------------------------------------- 2: torn last row


def test_a_torn_last_row_is_replayed_and_said(run, capsys):
    """A run killed while writing its last row (its checkpoint is newer than the last whole
    row): --resume gives one row per iteration, none missing, and says that the row was torn.

    The notice is matched loosely: a stderr line naming metrics and one of torn, incomplete,
    truncated, partial, rebuilt, cut (e.g. "metrics.jsonl: last row torn; resuming from
    ckpt_00000004.pt (iteration 4)")."""
    path = run / "metrics.jsonl"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:-1]) + lines[-1][: len(lines[-1]) // 2])
    set_status(run, "running")  # as a SIGKILL leaves it
    code, err = run_main(capsys, "train", "--resume", str(run), "log.progress=lines")
    assert code == 0, err
    assert iterations(run) == list(range(1, ITERATIONS + 1)), "an iteration lost for good"
    word = re.compile(r"(?i)\b(torn|incomplete|truncated|partial|rebuilt|cut)\b")
    assert [x for x in err.splitlines() if "metrics" in x and word.search(x)], err


def test_rows_missing_for_good_are_never_taken_with_them(run, capsys):
    """Rows 3-4 lost while both checkpoints are newer: the run goes on from the newest, says
    the rows stay missing, and neither that resume nor the next drops the rows after the
    gap."""
    path = run / "metrics.jsonl"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:2] + lines[4:]))
    for budget in (7, 9):
        set_status(run, "interrupted")
        code, err = run_main(
            capsys, "train", "--resume", str(run), f"train.env_steps={budget * 8 * 25}"
        )
        assert code == 0, err
        assert "3..4" in err and "stay missing" in err, err
        assert iterations(run) == [1, 2, *range(5, budget + 1)]


# ----------------------------------------------------------------------------- 3: two at once


def test_a_run_being_trained_cannot_be_resumed_or_started_again(run, capsys):
    """While one process trains a run, a second --resume of it is refused (exit 2, one line
    naming the holder) instead of writing a second timeline into it; a fresh --run-dir there
    is refused too. The holder then finishes with each iteration once."""
    budget = f"train.env_steps={3 * ITERATIONS * 8 * 25}"  # 10 iterations more
    holder = start("train", "--resume", str(run), budget)
    try:
        wait_until(lambda: len((run / "metrics.jsonl").read_text().splitlines()) > ITERATIONS,
                   holder)  # fmt: skip
        holder.send_signal(signal.SIGSTOP)  # paused mid-run: still holds the run, cannot race
        try:
            assert holder.poll() is None, "the holder finished before the checks"
            fresh, fresh_err = run_main(capsys, "train", "--run-dir", str(run), *TINY)
            second, second_err = run_main(capsys, "train", "--resume", str(run), budget)
        finally:
            holder.send_signal(signal.SIGCONT)
        _, holder_err = holder.communicate(timeout=180)
    finally:
        stop_group(holder)
    assert fresh == 2 and re.search(r"already holds a run|locked|in use", fresh_err), fresh_err
    assert second == 2, f"exit {second}: a second process trained the run at the same time"
    line = one_error_line(second_err)
    assert re.search(r"(?i)locked|in use", line), line
    assert str(holder.pid) in line or "process" in line, line
    assert holder.returncode == 0, holder_err
    assert iterations(run) == list(range(1, 3 * ITERATIONS + 1))


# ----------------------------------------------------------------------------- 4: sweep workers


@linux_proc
def test_a_sweep_goes_on_after_a_worker_is_killed(tmp_path):
    """A sweep run's process killed with SIGKILL mid-run: the sweep does not abort; the killed
    run is said on one line and resumed once from its last checkpoint, and every run, the
    killed one and those that had not started, trains to the end."""
    spec = tmp_path / "sweep.yaml"
    spec.write_text(SWEEP)
    out = tmp_path / "out"
    runs = [out / "ippo" / "default" / f"s{seed}" for seed in range(4)]
    sweep = start("sweep", str(spec), "--out", str(out), "--jobs", "2")

    def both_busy() -> dict[int, Path] | None:
        found = training(sweep.pid, runs)
        return found if len(found) == 2 else None

    try:
        # Once both runs train (two under way, the others waiting their turn), kill one.
        busy = wait_until(both_busy, sweep)
        worker, victim = min(busy.items(), key=lambda item: item[1].name)
        not_started = [r for r in runs if not (r / "status.json").exists()]
        os.kill(worker, signal.SIGKILL)
        _, err = sweep.communicate(timeout=240)
    finally:
        stop_group(sweep)
    assert "Traceback" not in err, err
    aborted = [x for x in err.splitlines() if x.startswith("spreadlab: error:")]
    assert not aborted, err
    assert sweep.returncode == 0, err
    seed = f"seed {victim.name[1:]}"
    killed = [x for x in err.splitlines() if seed in x and "killed" in x and "resuming" in x]
    assert killed, err
    assert not_started, "every run had started before the kill"
    for path in runs:
        assert status(path)["status"] == "finished", (path.name, err)


@linux_proc
def test_a_sweep_s_runs_are_processes_of_their_own(tmp_path):
    """Each local run is a ``python -m spreadlab.jobs`` process of the sweep's: no
    multiprocessing pool, so no resource tracker or pool to break when one is killed."""
    spec = tmp_path / "sweep.yaml"
    spec.write_text(SWEEP.replace("seeds: 4", "seeds: 2").replace("budget: 3000", "budget: 1000"))
    out = tmp_path / "out"
    runs = [out / "ippo" / "default" / f"s{seed}" for seed in range(2)]
    sweep = start("sweep", str(spec), "--out", str(out), "--jobs", "2")
    try:
        busy = wait_until(lambda: training(sweep.pid, runs), sweep)  # a run under way
        trainers = [cmdline(pid) for pid in busy]
        kinds = [cmdline(pid) for pid in children(sweep.pid)]
        _, err = sweep.communicate(timeout=240)
    finally:
        stop_group(sweep)
    assert trainers and all(b"spreadlab.jobs" in line for line in trainers), trainers
    assert not [k for k in kinds if b"resource_tracker" in k or b"multiprocessing" in k], kinds
    assert sweep.returncode == 0, err
    assert [status(run)["status"] for run in runs] == ["finished", "finished"]
    assert "Traceback" not in err, err


# ----------------------------------------------------------------------------- 5: disk full


def train_on_a_full_disk(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: Any, stays_full: bool
) -> tuple[int, str, Path, int]:
    """Train the tiny run while renames fail with ENOSPC from the third checkpoint's on: while
    that write's temporary file is still there (the disk frees up once it is removed), or for
    good. Returns the exit status, stderr, the run and how many renames failed."""
    real = os.replace
    failed: list[Path] = []

    def replace(src: Any, dst: Any, *args: Any, **kwargs: Any) -> None:
        due = Path(dst).name == "ckpt_00000003.pt"
        if due or (failed and (stays_full or failed[0].exists())):
            failed.append(Path(src))
            raise OSError(errno.ENOSPC, "No space left on device")
        real(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, "replace", replace)
    run = tmp_path / "run"
    code, err = run_main(capsys, "train", "--run-dir", str(run), *TINY)
    monkeypatch.undo()
    return code, err, run, len(failed)


def test_disk_full_while_checkpointing_marks_the_run_failed(tmp_path, monkeypatch, capsys):
    """ENOSPC on a checkpoint write: status.json ends as failed with a reason naming the error,
    not left saying running, and no temporary file is left behind."""
    code, err, run, failed = train_on_a_full_disk(tmp_path, monkeypatch, capsys, False)
    assert failed, "the simulated disk-full never happened (checkpoints not written by os.replace)"
    state = status(run)
    assert state["status"] == "failed", f"status.json says {state}; stderr {err!r}"
    assert re.search(r"(?i)no space|ENOSPC|errno 28|disk", state.get("reason", "")), state
    assert code == 1, err
    assert not [p for p in run.rglob("*") if ".tmp-" in p.name]


def test_a_disk_that_stays_full_still_marks_the_run_failed(tmp_path, monkeypatch, capsys):
    """No new file can be made once the third checkpoint is due: status.json, written over
    itself in place, still ends as failed with its fields."""
    code, err, run, failed = train_on_a_full_disk(tmp_path, monkeypatch, capsys, True)
    assert failed > 1, "the status was never written while the disk was full"
    state = status(run)
    assert state["status"] == "failed" and "No space" in state["reason"], state
    assert state["iteration"] == 3 and "time" in state, state
    assert code == 1, err


def test_resume_removes_temporary_files_of_dead_writers(run, capsys):
    """Temporary files a dead process left (``.ckpt_*.tmp-PID``, ``.status.json.tmp-PID``)
    are gone after a --resume."""
    pid = dead_pid()
    stale = [
        run / "checkpoints" / f".ckpt_00000006.pt.tmp-{pid}",
        run / "checkpoints" / f".ckpt_00000006.sha256.tmp-{pid}",
        run / f".status.json.tmp-{pid}",
    ]
    for path in stale:
        path.write_bytes(b"half a write")
    set_status(run, "interrupted")
    code, err = run_main(capsys, "train", "--resume", str(run))
    assert code == 0, err
    assert [p.name for p in stale if p.exists()] == []


# ----------------------------------------------------------------------------- 6: huge integers


def test_integers_past_int64_are_refused_not_rounded(tmp_path, capsys):
    """An integer setting is exact or refused: 99999999999999999999999 is not stored as
    99999999999999991611392, and values past 2**63-1 are a ConfigError naming the key (one
    line, exit 2 from the command). 1e6 (exactly integral) stays accepted."""
    assert resolve({}, ["train.env_steps=1e6"]).train.env_steps == 1_000_000
    assert resolve({}, ["train.env_steps=1_000"]).train.env_steps == 1_000
    for value in ("99999999999999999999999", str(2**63), "1e30"):
        with pytest.raises(ConfigError, match=r"train\.env_steps"):
            resolve({}, [f"train.env_steps={value}"])
    with pytest.raises(ConfigError, match=r"train\.env_steps"):
        resolve({"train": {"env_steps": 10**23}}, [])  # an int from a YAML file
    largest = 2**63 - 1
    try:
        got = resolve({}, [f"train.env_steps={largest}"]).train.env_steps
    except ConfigError as err:
        assert "train.env_steps" in str(err)
    else:
        assert got == largest
    # The run directory is a file: should the value be accepted, the command stops with its
    # "not a directory" error before training (never an endless run).
    target = tmp_path / "file"
    target.write_text("x")
    huge = "train.env_steps=99999999999999999999999"
    code, err = run_main(capsys, "train", "--run-dir", str(target), *TINY, huge)
    assert code == 2
    assert "train.env_steps" in one_error_line(err), err


# ----------------------------------------------------------------------------- 7: huge N


def test_a_huge_n_agents_is_refused_in_spreadlabs_words(tmp_path):
    """env.n_agents=1000000: exit 2 and one line of spreadlab's own saying how much would be
    allocated, not torch's allocator error. Run under a 2 GiB address-space limit, so that it
    can never take the machine's memory."""
    run = tmp_path / "run"
    done = spreadlab("train", "--run-dir", str(run), *TINY, "env.n_agents=1000000",
                     memory=2 * 2**30, timeout=180)  # fmt: skip
    assert "Traceback" not in done.stderr, done.stderr
    assert done.returncode == 2, done.stderr
    line = one_error_line(done.stderr)
    assert "n_agents" in line, line
    for raw in ("DefaultCPUAllocator", "can't allocate memory", "alloc_cpu", "enforce fail"):
        assert raw not in line, line
    assert re.search(r"(?i)\d\s*(bytes|[kmgtpe]i?b)\b", line), line  # an amount, in words
    assert not run.exists()


def test_a_huge_landmark_count_is_refused_at_once(tmp_path):
    """env.n_landmarks=10000000 with small envs and evaluations: every tensor of a step fits,
    but the networks' first layers (two inputs per landmark) do not. Refused in one line, in
    seconds, before anything is written (it used to allocate for minutes, silently)."""
    run = tmp_path / "run"
    done = spreadlab("train", "--run-dir", str(run), "algo=ippo", "algo.num_envs=8",
                     "train.eval_episodes=2", "train.final_eval_episodes=20",
                     "env.n_landmarks=10000000", memory=4 * 2**30, timeout=60)  # fmt: skip
    assert done.returncode == 2, done.stderr
    line = one_error_line(done.stderr)
    assert "n_landmarks=10000000" in line and "first layers" in line, line
    assert not run.exists()


# ----------------------------------------------------------------------------- 8: notices


def test_resume_notices_reach_stderr_with_progress_off(run, capsys):
    """A resume's notices (a skipped checkpoint, where it resumes from) are on stderr even
    with log.progress=off (the run's own setting here)."""
    truncate(run / "checkpoints" / NEWEST)
    set_status(run, "interrupted")
    code, err = run_main(capsys, "train", "--resume", str(run))
    assert code == 0, err
    assert f"skipping {NEWEST}" in err, err
    assert f"resuming from {OLDER}" in err, err
    assert iterations(run) == list(range(1, ITERATIONS + 1))


def test_a_folder_of_other_files_is_not_called_a_run(tmp_path, capsys):
    """--run-dir naming a folder of other files (no config.yaml) is refused as what it is."""
    folder = tmp_path / "notes"
    folder.mkdir()
    (folder / "todo.txt").write_text("keep me")
    code, err = run_main(capsys, "train", "--run-dir", str(folder), *TINY)
    assert code == 2
    assert "holds other files" in one_error_line(err), err
    assert [p.name for p in folder.iterdir()] == ["todo.txt"]


def test_a_binary_config_file_is_one_line_naming_it(tmp_path, capsys):
    """--config naming a file that is not text: one line that names the file."""
    config = tmp_path / "weights.bin"
    config.write_bytes(bytes(range(256)) * 4)  # 0x80 and up: not UTF-8
    run = tmp_path / "run"
    code, err = run_main(capsys, "train", "--config", str(config), "--run-dir", str(run))
    assert code == 2
    assert str(config) in one_error_line(err), err
    assert not run.exists()


def test_an_evaluation_too_big_for_the_machine_is_refused_before_training(tmp_path, capsys):
    """The training env fits but the final evaluation's (one world per episode) would not:
    refused at the start in one line, not after the whole budget."""
    run = tmp_path / "run"
    argv = ["train", "--run-dir", str(run), *TINY, "env.n_agents=1000", "algo.num_envs=1",
            "train.final_eval_episodes=100000000"]  # fmt: skip
    code, err = run_main(capsys, *argv)
    assert code == 2, err
    line = one_error_line(err)
    assert "evaluating 100,000,000 episodes" in line and "n_agents=1000" in line, line
    assert not run.exists()


# ----------------------------------------------------------------------------- 9: closed pipes


@pytest.mark.parametrize("closed", ["stdout", "stderr"])
def test_a_reader_that_goes_away_does_not_fail_the_run(tmp_path, closed):
    """``spreadlab train ... 2>&1 | head -n 1``: the progress stream's reader goes after the
    first line; the run goes on and finishes (its files are the record), exit status 0."""
    run = tmp_path / "run"
    args = [a for a in TINY if not a.startswith("log.progress")]
    proc = subprocess.Popen(
        [sys.executable, "-m", "spreadlab.cli", "train", "--run-dir", str(run), *args,
         "log.progress=lines"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT if closed == "stdout" else subprocess.PIPE,
        text=True, env=cli_env(),
    )  # fmt: skip
    try:
        stream = proc.stdout if closed == "stdout" else proc.stderr
        assert stream is not None
        first = stream.readline()
        stream.close()  # the reader has gone: every later write meets a broken pipe
        code = proc.wait(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert first.startswith("spreadlab: run directory"), first
    assert code == 0
    assert status(run)["status"] == "finished"
    assert (run / "eval" / "final_greedy.json").is_file()


# ----------------------------------------------------------------------------- 10: runaway


def test_the_divergence_guard_reads_a_running_scale():
    """A watched loss past 100 x the median of its recent values stops the run; noise within
    that, values that sit near 0 (the policy surrogate, clip statistics) and a guard set to 0
    do not. Fed the earlier rows (a resume), it judges as the run did."""
    values = [1.0, 2.0, 1.5, 0.5, 1.2, 50.0, 0.9, 300.0]
    rows = [{"iteration": i + 1, "loss/value": v, "loss/policy": (-1) ** i * 1e-9 * 10**i,
             "loss/clip_frac": 0.3 if i == 6 else 1e-4} for i, v in enumerate(values)]  # fmt: skip
    guard = DivergenceGuard(100.0)
    verdicts = [guard.check(row) for row in rows]
    assert verdicts[:7] == [None] * 7  # 50 is within 100 x the median 1.2
    assert verdicts[7] is not None and "loss/value = 300 at iteration 8" in verdicts[7]
    assert "median of its last 7 values" in verdicts[7]
    assert DivergenceGuard(100.0, rows[:7]).check(rows[7]) == verdicts[7]
    off = DivergenceGuard(0.0)
    assert all(off.check(row) is None for row in rows)


def test_a_runaway_lr_fails_the_run_and_keeps_the_checkpoint_before_it(tmp_path, capsys):
    """algo.lr=1e6: the value loss jumps from tens to about 1e12 in the second update, finite.
    The run stops as failed, naming the key, and its newest checkpoint is the first iteration's
    (before the jump); no final evaluation is written as if it had finished."""
    run = tmp_path / "run"
    args = [a for a in TINY if not a.startswith(("train.env_steps", "seed"))]
    code, err = run_main(capsys, "train", "--run-dir", str(run), "algo=ippo", "algo.lr=1e6",
                         *args, "train.env_steps=6000")  # fmt: skip
    assert code == 1, err
    reason = status(run)["reason"]
    assert status(run)["status"] == "failed" and "diverges" in reason, reason
    assert "loss/value" in reason or "loss/grad_norm" in reason, reason
    assert "diverges" in err
    assert sorted(p.name for p in (run / "checkpoints").glob("*.pt")) == ["ckpt_00000001.pt"]
    assert not (run / "eval" / "final_greedy.json").exists()
