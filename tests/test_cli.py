"""The spreadlab command: one-line errors with exit status 2, and a real (tiny) benchmark run."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import asdict

import pytest

from spreadlab.analysis.tables import markdown
from spreadlab.bench import Measurement, check_targets, result_tables
from spreadlab.cli import main


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        ([], "arguments are required: COMMAND"),
        (["bench"], "arguments are required: TARGET"),
        (["bench", "env", "--envs", "0"], "expected integers >= 1"),
        (["bench", "env", "--agents", "three"], "expected integers separated by commas"),
        (["bench", "env", "--seconds", "-1"], "expected a finite number > 0"),
        (["bench", "env", "--seconds", "inf"], "expected a finite number > 0"),
        (["bench", "env", "--device", "tpu"], "device must be one of cpu, cuda, mps"),
        (["bench", "env", "--compile", "maybe"], "invalid choice"),
        (["bench", "env", "--out", "."], "--out .: a folder; name the results file"),
        (["reproduce", "--jobs", "0"], "expected an integer >= 1"),
        (["reproduce", "--seeds", "2", "--long-paper-seeds", "3"], "must be 1..--seeds (2)"),
        (["reproduce", "--long-paper-seeds", "1", "--long-paper-env-steps", "0"], "left out"),
        (["fly"], "invalid choice"),
    ],
)
def test_bad_arguments_give_one_line_and_exit_2(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("spreadlab: error: ") and message in err
    assert len(err.splitlines()) == 1, err


def test_console_script_reports_without_traceback():
    proc = subprocess.run(
        [sys.executable, "-m", "spreadlab.cli", "bench", "env", "--envs", "x"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1


def test_bench_env_measures_every_system(capsys, tmp_path):
    out_file = tmp_path / "results" / "env.json"
    argv = [
        "bench",
        "env",
        "--agents",
        "2",
        "--envs",
        "1,4",
        "--seconds",
        "0.05",
        "--compile",
        "off",
        "--no-vmas",
        "--json",
        "--out",
        str(out_file),
    ]
    assert main(argv) == 0
    out = capsys.readouterr()
    rows = json.loads(out.out)
    systems = [(r["system"], r["num_envs"]) for r in rows]
    assert systems == [
        ("mpe2 parallel_env", 1),
        ("spreadlab pettingzoo backend", 8),
        ("spreadlab SpreadEnv, eager", 1),
        ("spreadlab SpreadEnv, eager", 4),
    ]
    assert all(r["steps_per_s"] > 0 for r in rows)
    mpe2 = rows[0]["steps_per_s"]
    for r in rows:
        assert r["ratio_to_mpe2"] == pytest.approx(r["steps_per_s"] / mpe2)
    assert "SpreadEnv E=4 eager" in out.err, "progress goes to stderr"
    # The results file holds the same rows and where they come from.
    written = json.loads(out_file.read_text())
    assert written["rows"] == rows and written["settings"]["envs"] == [1, 4]
    assert written["command"].startswith("spreadlab bench env --agents 2 --envs 1,4")
    assert {"commit", "date", "machine"} <= set(written) and written["machine"]["cpus"] >= 1
    assert written["tables"] == result_tables(written)  # its docs table, drawn from its rows
    assert markdown(written["tables"]["env-throughput"])[2].startswith(
        "| mpe2 parallel_env | 2 | 1 |"
    )
    assert f"results: {out_file}" in out.err


def test_targets_are_judged_from_the_rows():
    def row(system, n, e, rate):
        return Measurement(system, n, e, rate, 0.0)

    rows = [
        row("mpe2 parallel_env", 3, 1, 4000.0),
        row("spreadlab SpreadEnv, eager", 3, 16384, 3_000_000.0),
        row("spreadlab SpreadEnv, compiled", 3, 16384, 5_000_000.0),
        row("VMAS simple_spread", 3, 16384, 2_000_000.0),
        row("spreadlab SpreadEnv, compiled", 10, 4096, 400_000.0),
    ]
    verdicts = check_targets(rows)
    # The best SpreadEnv figure counts: 5M / 4k = 1,250x; 5M / 2M = 2.5x VMAS; 400k < 500k.
    assert verdicts == [
        "met    N=3, E=16,384: 1,250x mpe2 (target 1,000x)",
        "MISSED N=3, E=16,384: 2.5x VMAS (target 3x)",
        "MISSED N=10, E=4,096: 400,000 steps/s (target 500k)",
    ]
    data = {"rows": [asdict(r) for r in rows], "targets": verdicts}
    table = markdown(result_tables(data)["env-throughput"])
    assert "| VMAS simple_spread | 3 | 16,384 | 2,000,000 |  | 0.0 |" in table  # no ratio: blank
    assert table[-1] == "- MISSED N=10, E=4,096: 400,000 steps/s (target 500k)"


def test_the_env_throughput_table_and_its_targets():
    rows = [{"system": "mpe2 parallel_env", "n_agents": 3, "num_envs": 1, "steps_per_s": 3981.2,
             "warmup_s": 0.0, "ratio_to_mpe2": 1.0},
            {"system": "spreadlab SpreadEnv, compiled", "n_agents": 3, "num_envs": 16384,
             "steps_per_s": 8970817.4, "warmup_s": 0.24, "ratio_to_mpe2": 2253.3}]  # fmt: skip
    data = {"rows": rows, "targets": ["met    N=3: x"]}
    assert markdown(result_tables(data)["env-throughput"]) == [
        "| system | N | E | joint steps/s | x mpe2 | warm-up s |",
        "|---|---:|---:|---:|---:|---:|",
        "| mpe2 parallel_env | 3 | 1 | 3,981 | 1.0 | 0.0 |",
        "| spreadlab SpreadEnv, compiled | 3 | 16,384 | 8,970,817 | 2,253.3 | 0.2 |",
        "",
        "- met    N=3: x",
    ]


def test_an_internal_error_keeps_its_traceback_and_exits_1(monkeypatch, capsys):
    """A ValueError that is not a user's (a bug inside a command) is not passed off as bad
    input: its traceback is printed and the status is 1, not 2."""
    import spreadlab.compare

    def broken(text: str) -> list[str]:
        raise ValueError("an internal invariant broke")

    monkeypatch.setattr(spreadlab.compare, "parse_algos", broken)
    assert main(["compare", "--algos", "ippo", "--out", "unused"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "an internal invariant broke" in err
    assert "internal error" in err.splitlines()[-1]


def test_a_failed_allocation_is_one_line_and_exits_1(monkeypatch, capsys):
    """torch's CPU allocator fails with a RuntimeError: told in one line (exit 1), as a
    MemoryError is."""
    import spreadlab.compare

    def out_of_memory(text: str) -> list[str]:
        message = "[enforce fail at alloc_cpu.cpp:117] DefaultCPUAllocator: can't allocate memory"
        raise RuntimeError(message + ": you tried to allocate 10 bytes.\nmore lines")

    monkeypatch.setattr(spreadlab.compare, "parse_algos", out_of_memory)
    assert main(["compare", "--algos", "ippo", "--out", "unused"]) == 1
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    assert err.startswith("spreadlab: error: out of memory")


def test_user_errors_share_one_base():
    """Every error bad input causes is a UserError (the one the command line reports as one
    line, exit 2), and still the ValueError it was."""
    from spreadlab.analysis.tables import TableError
    from spreadlab.cli import UsageError
    from spreadlab.common.checkpoint import CheckpointError
    from spreadlab.common.errors import InputError, TooLargeError, UserError
    from spreadlab.config import ConfigError
    from spreadlab.rundir import RunDirError
    from spreadlab.training import RunError

    kinds = (TableError, CheckpointError, InputError, TooLargeError, ConfigError, RunDirError)
    for kind in (*kinds, RunError):
        assert issubclass(kind, UserError) and issubclass(kind, ValueError), kind
    assert issubclass(UsageError, UserError)


def test_only_the_training_commands_change_malloc(monkeypatch, tmp_path, capsys):
    """``keep_freed_memory`` changes malloc for the process's life: the commands that train
    call it (once they have parsed), building a trainer as a library does not, nor does eval."""
    from spreadlab.common import memory
    from spreadlab.config import resolve
    from spreadlab.training import build_trainer

    calls = []
    monkeypatch.setattr(memory, "keep_freed_memory", lambda: calls.append(1) or True)
    build_trainer(resolve({}, ["algo=random", "env.n_agents=2"]))
    assert main(["eval", str(tmp_path / "no-run")]) == 2
    assert calls == []
    assert main(["train", "--run-dir", str(tmp_path / "run"), "env.n_agents=zero"]) == 2
    assert calls == [1]
    assert not (tmp_path / "run").exists()
    capsys.readouterr()
