"""The benchmark scripts' parts: the scaling benchmark's printed tables come from its results
file, and the BenchMARL side-by-side trains each system on the settings it says."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from .benchmark_scripts import load_benchmark

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "scaling.py"


def table(out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(SCRIPT), "--out", str(out), "--table"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip


def test_the_learning_tables_come_from_scaling_json(tmp_path):
    learned = {
        "case": "n6", "label": "N = 6, preset=many", "n_agents": 6, "env_steps": 4_000_000,
        "train_s": 1_190.0, "limit_s": 1_200.0, "steps_per_s": 3_361.3, "peak_rss_mb": 812.4,
        "success": 0.31, "coverage": 0.7661, "scripted_success": 0.622, "scripted_coverage": 0.866,
        "random_success": 0.0, "random_coverage": 0.05,
    }  # fmt: skip
    zero = {"policy": "n24", "n_agents": 48, "success": 0.0, "coverage": 0.4,
            "scripted_success": 0.1, "scripted_coverage": 0.89, "random_success": 0.0,
            "random_coverage": 0.02, "view": "6/5", "scripted_view_success": 0.05,
            "scripted_view_coverage": 0.7}  # fmt: skip
    data = {"command": "python benchmarks/scaling.py --cases n6", "commit": "abc1234",
            "learning": [learned], "zero_shot": [zero]}  # fmt: skip
    (tmp_path / "scaling.json").write_text(json.dumps(data))
    done = table(tmp_path)
    assert done.returncode == 0, done.stderr
    assert "commit abc1234" in done.stdout
    assert ("| N = 6, preset=many | - | 4,000,000 | 19.8 min | 20 min | 3,361 | 812 MB | "
            "0.310 / 0.766 | 0.622 / 0.866 | - | 0.000 / 0.050 |") in done.stdout  # fmt: skip
    assert "| 48 | n24 | 0.000 / 0.400 | 0.100 / 0.890 | 0.050 / 0.700 (6/5) | 0.000 / 0.020 |" in (
        done.stdout
    )


def test_no_results_file_is_a_one_line_error(tmp_path):
    done = table(tmp_path / "nothing")
    assert done.returncode != 0
    assert done.stderr.strip().endswith("no such file (run the benchmark with --cases first)")
    assert done.stderr.count("\n") == 1


def test_the_stage_curve_splits_the_training_evaluations_where_n_changes():
    from types import SimpleNamespace

    bench = load_benchmark("scaling")
    rows = [
        {"train/env_steps": 100, "train/n_agents": 6},  # no evaluation in this row
        {"train/env_steps": 200, "train/n_agents": 6, "eval/coverage": 0.3},
        {"train/env_steps": 300, "train/n_agents": 6, "eval/coverage": 0.5},
        {"train/env_steps": 400, "train/n_agents": 12, "eval/coverage": 0.45},
        {"train/env_steps": 500, "train/n_agents": 12, "eval/coverage": 0.48},
        {"train/env_steps": 600, "train/n_agents": 12, "eval/coverage": 0.4},
    ]
    run = SimpleNamespace(config={"env": {"n_agents": 12}}, rows=rows)
    assert bench.stage_curve(run) == [
        {"n_agents": 6, "first_steps": 200, "last_steps": 300, "evaluations": 2, "first": 0.3,
         "best": 0.5, "last": 0.5},
        {"n_agents": 12, "first_steps": 400, "last_steps": 600, "evaluations": 3,
         "first": 0.45, "best": 0.48, "last": 0.4},
    ]  # fmt: skip


def load_benchmarl_bench():
    return load_benchmark("benchmarl_side_by_side")


def test_benchmarl_s_spreadlab_runs_train_on_the_schedule_benchmarl_s_runs_get():
    from spreadlab.config import resolve

    bench = load_benchmarl_bench()
    schedule = bench.fast_schedule()
    settings = bench.schedule_overrides(schedule)
    assert resolve({}, ["algo.name=ippo", *settings]).algo == resolve({}, ["preset=fast"]).algo
    mappo = resolve({}, ["algo.name=mappo", *settings]).algo
    assert mappo != resolve({}, ["algo.name=mappo"]).algo  # its searched defaults differ
    assert {k: getattr(mappo, k) for k in ("num_envs", "epochs", "minibatches", "clip", "lr")} == {
        k: schedule[k] for k in ("num_envs", "epochs", "minibatches", "clip", "lr")
    }
    assert [mappo.hidden] * mappo.layers == schedule["hidden"]


def test_off_policy_learners_train_with_their_own_defaults_as_compare_trains_them():
    from spreadlab.config import resolve

    bench = load_benchmarl_bench()
    schedule = bench.fast_schedule()
    for algo in bench.OFF_POLICY:
        settings = bench.spreadlab_settings(algo, schedule)
        assert settings == [f"algo.name={algo}"]  # none of the on-policy schedule
        assert resolve({}, settings).algo == resolve({}, [f"algo={algo}"]).algo  # compare's
    assert bench.spreadlab_settings("ippo", schedule, ["x=1"]) == [
        "algo.name=ippo",
        *bench.schedule_overrides(schedule),
        "x=1",
    ]
    names = {run: bench.OFF_POLICY_RUNS[run][:2] for run in bench.OFF_POLICY_RUNS}
    assert sorted(names.values()) == sorted(
        (system, algo) for system in ("benchmarl", "spreadlab") for algo in bench.OFF_POLICY
    )


def test_rows_measured_with_another_number_of_runs_at_a_time_are_not_kept(tmp_path):
    bench = load_benchmarl_bench()
    out = tmp_path / "b.json"
    rows = [{"run": "spreadlab-qmix", "seed": 0}]
    figures = {"schedule": {"lr": 1.0}, "env_steps": 100, "episodes": 10, "rows": rows}
    out.write_text(json.dumps({**figures, "jobs": 2}))
    assert bench.finished_rows(out, {"lr": 1.0}, 100, 10, jobs=2) == rows
    assert bench.finished_rows(out, {"lr": 1.0}, 100, 10, jobs=1) == []  # speeds differ
    assert bench.finished_rows(out, {"lr": 1.0}, 200, 10, jobs=2) == []
    out.write_text(json.dumps(figures))  # written before --jobs: one run at a time
    assert bench.finished_rows(out, {"lr": 1.0}, 100, 10) == rows
