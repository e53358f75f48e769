"""spreadlab sweep: the spec is checked, the grid planned, runs kept, resumed and reported."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from spreadlab.config import ConfigError
from spreadlab.jobs import RayPool
from spreadlab.sweep import load_spec, plan_sweep
from spreadlab.training import RunError

SPEC = """
algos: [ippo, random]
seeds: 2
budget: 3200
scenarios:
  full: {}
  po: {num_landmark_neighbors: 2, num_agent_neighbors: 1}
grid:
  env.local_ratio: [0.5, 0.0]
settings:
  algo.num_envs: 32
  env.compile: false
  train.eval_episodes: 10
  train.final_eval_episodes: 20
  train.checkpoint_every: 1
"""


FAILING = """
algos: [ippo]
seeds: 2
budget: 1600
grid:
  algo.lr: [1.0e+30, 0.001]
settings:
  algo.num_envs: 32
  algo.max_grad_norm: none
  algo.anneal_lr: false
  env.compile: false
  train.eval_episodes: 10
  train.final_eval_episodes: 20
"""


def spreadlab(*args: str, wait: bool = True):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "spreadlab.cli", *args]
    if not wait:
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=env, start_new_session=True)  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "spec.yaml"
    path.write_text(text)
    return path


def test_the_grid_is_every_combination(tmp_path):
    spec = load_spec(write(tmp_path, SPEC))
    jobs, rows = plan_sweep(spec, tmp_path / "out")
    assert len(jobs) == 2 * 2 * 2 * 2  # algos x scenarios x local_ratio values x seeds
    first = jobs[0]
    assert first.run_dir == tmp_path / "out" / "ippo" / "full" / "env.local_ratio=0.5" / "s0"
    assert rows[0] == {"run_dir": "ippo/full/env.local_ratio=0.5/s0", "algo": "ippo",
                       "scenario": "full", "env.local_ratio": 0.5, "seed": 0}  # fmt: skip
    po = next(j for j in jobs if j.run_dir.parts[-3] == "po" and j.cfg.env.local_ratio == 0.0)
    assert po.cfg.env.num_landmark_neighbors == 2 and po.cfg.env.num_agent_neighbors == 1
    assert {j.cfg.train.env_steps for j in jobs} == {3200}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("algos: [ippo]\nbogus: 1\n", "bogus: unknown sweep key"),
        ("algos: [dqn]\n", "unknown algorithm 'dqn'"),
        ("algos: [ippo]\nseeds: 0\n", "seeds: expected a count >= 1"),
        ("algos: [ippo]\ngrid: {algo.lr: 0.1}\n", "grid: expected a mapping of dotted keys"),
        ("algos: [ippo]\nsettings: {seed: 3}\n", "seed: set by the sweep itself"),
        ("algos: [ippo]\ngrid: {algo.lr: [-1]}\n", "ippo default algo.lr=-1: algo.lr must be > 0"),
    ],
)
def test_bad_specs_are_one_line_errors(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message):
        plan_sweep(load_spec(write(tmp_path, text)), tmp_path / "out")
    done = spreadlab("sweep", str(write(tmp_path, text)), "--out", str(tmp_path / "out"))
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert not (tmp_path / "out").exists()


def kill_mid_run(out: Path, first: Path, *args: str) -> None:
    """Start ``spreadlab sweep *args`` and SIGKILL it, workers and all, once ``first`` (a
    run's metrics.jsonl) has a row."""
    proc = spreadlab("sweep", *args, "--out", str(out), wait=False)
    deadline = time.time() + 120
    while time.time() < deadline and not (first.exists() and first.read_text().count("\n") >= 1):
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its workers, mid-run
    proc.wait()


def assert_all_finished_exactly(out: Path, runs: int) -> None:
    index = json.loads((out / "sweep.json").read_text())
    assert len(index["runs"]) == runs
    for row in index["runs"]:
        run = out / row["run_dir"]
        assert json.loads((run / "status.json").read_text())["status"] == "finished"
        iterations = [json.loads(x)["iteration"] for x in (run / "metrics.jsonl").open()]
        assert iterations == list(range(1, len(iterations) + 1))  # none lost, none twice


def test_a_killed_sweep_resumes_and_a_failing_run_does_not_stop_the_others(tmp_path):
    # 2 algorithms x 2 seeds x 2 scenarios x 2 grid values on the local pool.
    spec = write(tmp_path, SPEC + "  train.eval_every: 1\n")
    out = tmp_path / "out"
    first = out / "ippo" / "full" / "env.local_ratio=0.5" / "s0" / "metrics.jsonl"
    kill_mid_run(out, first, str(spec), "--jobs", "2")
    done = spreadlab("sweep", str(spec), "--out", str(out), "--jobs", "2")
    assert done.returncode == 0, done.stderr
    assert_all_finished_exactly(out, 16)
    again = spreadlab("sweep", str(spec), "--out", str(out))
    assert again.returncode == 0 and again.stderr.count("finished earlier, kept") == 16
    # A run that fails (lr 1e30 diverges) is reported at the end; the others still finish.
    failed = spreadlab("sweep", str(write(tmp_path, FAILING)), "--out", str(tmp_path / "bad"))
    assert failed.returncode == 1, failed.stderr
    assert "2 run(s) failed" in failed.stderr and "non-finite" in failed.stderr
    good = tmp_path / "bad" / "ippo" / "default" / "algo.lr=0.001" / "s1" / "status.json"
    assert json.loads(good.read_text())["status"] == "finished"


def test_report_of_a_sweep_groups_by_the_chosen_dimensions(tmp_path):
    spec = write(tmp_path, SPEC.replace("algos: [ippo, random]", "algos: [random]"))
    out = tmp_path / "out"
    assert spreadlab("sweep", str(spec), "--out", str(out)).returncode == 0
    done = spreadlab("report", str(out), "--by", "scenario")
    assert done.returncode == 0, done.stderr
    page = (out / "report.html").read_text()
    # Two groups (full, po), each pooling 2 seeds x 2 local_ratio values.
    assert "full: mean ± std (4 runs)" in page and "po: mean ± std (4 runs)" in page
    wrong = spreadlab("report", str(out), "--by", "algo.lr")
    assert wrong.returncode == 2 and "not a dimension of this sweep" in wrong.stderr


RAY_SPEC = SPEC.replace("grid:\n  env.local_ratio: [0.5, 0.0]\n", "") + "  train.eval_every: 1\n"


def test_the_ray_backend_trains_resumes_after_a_kill_and_keeps_finished_runs(tmp_path):
    pytest.importorskip("ray")
    spec = write(tmp_path, RAY_SPEC)  # 2 algorithms x 2 seeds x 2 scenarios on a local Ray
    out = tmp_path / "out"
    kill_mid_run(out, out / "ippo" / "full" / "s0" / "metrics.jsonl", str(spec), "--backend", "ray")
    done = spreadlab("sweep", str(spec), "--out", str(out), "--backend", "ray")
    assert done.returncode == 0, done.stderr
    assert "local Ray: 1 node(s)" in done.stderr
    assert_all_finished_exactly(out, 8)
    again = spreadlab("sweep", str(spec), "--out", str(out), "--backend", "ray")
    assert again.returncode == 0 and again.stderr.count("finished earlier, kept") == 8
    # The same runs on the local backend are the same directories: all kept.
    local = spreadlab("sweep", str(spec), "--out", str(out), "--backend", "local")
    assert local.returncode == 0 and local.stderr.count("finished earlier, kept") == 8


def test_ray_backend_errors_are_one_line(tmp_path, monkeypatch):
    spec = str(write(tmp_path, RAY_SPEC))
    wrong = spreadlab("sweep", spec, "--out", str(tmp_path / "o"), "--address", "x:1")
    assert wrong.returncode == 2 and "needs --backend ray" in wrong.stderr
    assert not (tmp_path / "o").exists()
    monkeypatch.setitem(sys.modules, "ray", None)  # as if the extra were not installed
    with pytest.raises(RunError, match=r"pip install 'spreadlab\[ray\]'"):
        RayPool(None, print)
