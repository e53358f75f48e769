"""The run-directory module: torch-free reading, torn rows, the lock, temporaries, copies."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from spreadlab.common.files import atomic_write, stale_temp_files
from spreadlab.rundir import (
    RunDirError,
    RunLock,
    RunPaths,
    keep_copy,
    read_rows,
    write_rows,
    write_status,
)


def test_analysis_reads_run_directories_without_torch():
    code = (
        "import sys\n"
        "import spreadlab.rundir, spreadlab.analysis.runs, spreadlab.analysis.report\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] == 'torch'\n"
        "               or m.startswith('spreadlab.algos') or m == 'spreadlab.training')\n"
        "print(heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_rows_round_trip_and_a_torn_last_line_is_left_out(tmp_path):
    path = tmp_path / "metrics.jsonl"
    rows = [{"iteration": 1, "x": 0.5}, {"iteration": 2, "x": float("nan")}]
    write_rows(path, rows)
    read = read_rows(path)
    assert read.rows == [{"iteration": 1, "x": 0.5}, {"iteration": 2, "x": None}]
    assert not read.torn
    with open(path, "a") as log:
        log.write('{"iteration": 3, "x"')
    read = read_rows(path)
    assert read.torn and [r["iteration"] for r in read.rows] == [1, 2]


def test_a_bad_line_before_the_last_is_an_error(tmp_path):
    path = tmp_path / "metrics.jsonl"
    path.write_text('{"iteration": 1}\nnot json\n{"iteration": 3}\n')
    with pytest.raises(RunDirError, match="line 2 is not JSON"):
        read_rows(path)
    path.write_text('{"iteration": 1}\n[1, 2]\n')
    with pytest.raises(RunDirError, match="line 2 is not a JSON object"):
        read_rows(path)


def test_one_process_at_a_time_holds_a_run(tmp_path):
    paths = RunPaths(tmp_path / "run")
    with RunLock(paths):
        assert paths.lock.read_text().strip() == str(os.getpid())
        with pytest.raises(RunDirError, match=f"locked by process {os.getpid()}"), RunLock(paths):
            pass
    with RunLock(paths):  # released on exit
        pass


def test_a_failed_atomic_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "status.json"
    target.write_text("old")

    def full(*_args):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", full)
    with pytest.raises(OSError, match="No space"):
        atomic_write(target, b"new")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["status.json"]


def test_only_temporaries_of_dead_writers_are_stale(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    dead_pid = int(dead.stdout)
    names = [f".ckpt_00000003.pt.tmp-{dead_pid}", f".status.json.tmp-{os.getpid()}",
             "ckpt_00000003.pt", ".tmp-12", f"notes.tmp-{dead_pid}"]  # fmt: skip
    for name in names:
        (tmp_path / name).write_text("x")
    assert [p.name for p in stale_temp_files(tmp_path)] == [names[0]]


def test_keep_copy_never_overwrites(tmp_path):
    path = tmp_path / "metrics.jsonl"
    path.write_text("first\n")
    one = keep_copy(path, "before-restart")
    path.write_text("second\n")
    two = keep_copy(path, "before-restart")
    assert one is not None and two is not None and one != two
    assert one.read_text() == "first\n" and two.read_text() == "second\n"
    assert keep_copy(tmp_path / "missing", "x") is None


def test_status_is_strict_json(tmp_path):
    paths = RunPaths(Path(tmp_path))
    write_status(paths, "finished", final_eval={"time_to_success": float("nan")})
    body = json.loads(paths.status.read_text())
    assert body["status"] == "finished" and body["final_eval"]["time_to_success"] is None


def test_a_file_system_without_locks_trains_unlocked(tmp_path, monkeypatch):
    import errno
    import fcntl

    def no_locks(*_args):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_locks)
    with RunLock(RunPaths(tmp_path / "run")) as lock:
        assert lock.unsupported == "No locks available"


def test_other_lock_errors_are_not_hidden(tmp_path, monkeypatch):
    import errno
    import fcntl

    def broken(*_args):
        raise OSError(errno.EBADF, "Bad file descriptor")

    monkeypatch.setattr(fcntl, "flock", broken)
    with pytest.raises(OSError, match="Bad file"), RunLock(RunPaths(tmp_path / "run")):
        pass
