"""Training runs end to end: the run directory, exact resume after SIGKILL, SIGTERM, failures."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from spreadlab.common.checkpoint import list_checkpoints

TINY = [
    "preset=fast",  # PPO alone (a plain train's default preset imitates first)
    "algo.num_envs=32",
    "train.env_steps=12800",
    "train.eval_every=4",
    "train.eval_episodes=20",
    "train.final_eval_episodes=20",
    "train.checkpoint_every=3",
    "env.compile=false",
    "log.progress=lines",
    "algo.epochs=2",
    "algo.minibatches=2",
    "seed=5",
]  # 16 iterations of 32 envs x 25 steps


def spreadlab(*args: str, wait: bool = True) -> subprocess.Popen | subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "spreadlab.cli", *args]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    if not wait:
        return subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
        )
    return subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)


def rows(run: Path) -> list[dict]:
    """metrics.jsonl without the wall-clock keys (those differ between any two runs)."""
    out = []
    for line in (run / "metrics.jsonl").read_text().splitlines():
        row = json.loads(line)
        out.append({k: v for k, v in row.items() if not k.startswith("time/")})
    return out


def wait_for_rows(run: Path, count: int, proc: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.time() + timeout
    path = run / "metrics.jsonl"
    while time.time() < deadline:
        if path.exists() and len(path.read_text().splitlines()) >= count:
            return
        if proc.poll() is not None:
            raise AssertionError(f"run ended early: {proc.stderr.read() if proc.stderr else ''}")
        time.sleep(0.02)
    raise AssertionError("timed out waiting for metrics rows")


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("ref") / "run"
    done = spreadlab("train", "--run-dir", str(run), *TINY)
    assert done.returncode == 0, done.stderr
    return run


def test_run_directory_holds_what_design_says(reference):
    status = json.loads((reference / "status.json").read_text())
    assert status["status"] == "finished" and status["iteration"] == 16
    assert (reference / "config.yaml").read_text().startswith("algo:")
    got = rows(reference)
    assert [r["iteration"] for r in got] == list(range(1, 17))
    assert all(set(r) >= {"train/env_steps", "loss/policy", "loss/value"} for r in got)
    evaluated = [r["iteration"] for r in got if "eval/success" in r]
    assert evaluated == [4, 8, 12, 16]
    assert {"eval/coverage", "eval/team_return", "eval/sampled/success"} <= set(got[3])
    names = [p.name for p in list_checkpoints(reference / "checkpoints")]
    assert names == ["ckpt_00000015.pt", "ckpt_00000016.pt"]
    final = json.loads((reference / "eval" / "final_greedy.json").read_text())
    assert final["episodes"] == 20 and 0.0 <= final["success"] <= 1.0
    assert (reference / "eval" / "final_greedy.npz").stat().st_size > 0


def killed_and_resumed(run: Path, args: list[str], kill_after_rows: int) -> None:
    """Train ``args`` into ``run``, SIGKILL it once ``kill_after_rows`` rows are on disk, and
    resume it to the end."""
    proc = spreadlab("train", "--run-dir", str(run), *args, wait=False)
    wait_for_rows(run, kill_after_rows, proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    resumed = spreadlab("train", "--resume", str(run))
    assert resumed.returncode == 0, resumed.stderr


@pytest.mark.parametrize("kill_after_rows", [2, 7])
def test_sigkill_then_resume_reproduces_the_rows(reference, tmp_path, kill_after_rows):
    run = tmp_path / "run"
    killed_and_resumed(run, TINY, kill_after_rows)
    assert rows(run) == rows(reference)
    assert json.loads((run / "status.json").read_text())["status"] == "finished"


def test_sigterm_checkpoints_and_stops_as_interrupted(reference, tmp_path):
    run = tmp_path / "run"
    proc = spreadlab("train", "--run-dir", str(run), *TINY, wait=False)
    wait_for_rows(run, 5, proc)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)
    assert proc.returncode == 130
    status = json.loads((run / "status.json").read_text())
    assert status["status"] == "interrupted" and "SIGTERM" in status["reason"]
    newest = list_checkpoints(run / "checkpoints")[-1]
    assert int(newest.stem.split("_")[1]) == status["iteration"]
    resumed = spreadlab("train", "--resume", str(run))
    assert resumed.returncode == 0, resumed.stderr
    assert rows(run) == rows(reference)


def test_corrupt_newest_checkpoint_falls_back_to_the_previous(reference, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(reference, run)
    newest = list_checkpoints(run / "checkpoints")[-1]
    newest.write_bytes(newest.read_bytes()[:1000])
    (run / "status.json").write_text('{"status": "interrupted"}')
    resumed = spreadlab("train", "--resume", str(run))
    assert resumed.returncode == 0, resumed.stderr
    assert "skipping ckpt_00000016.pt: checksum mismatch" in resumed.stderr
    assert "resuming from ckpt_00000015.pt" in resumed.stderr
    assert rows(run) == rows(reference)


def test_resume_refuses_a_changed_architecture(reference):
    done = spreadlab("train", "--resume", str(reference), "algo.hidden=32", "env.n_agents=4")
    assert done.returncode == 2
    assert "cannot resume with changed keys env.n_agents, algo.hidden" in done.stderr
    assert done.stderr.count("\n") == 1


def test_existing_run_is_never_overwritten(reference):
    before = (reference / "metrics.jsonl").read_text()
    done = spreadlab("train", "--run-dir", str(reference), *TINY)
    assert done.returncode == 2 and "already holds a run" in done.stderr
    assert (reference / "metrics.jsonl").read_text() == before


def test_divergence_fails_the_run_without_a_poisoned_checkpoint(tmp_path):
    run = tmp_path / "run"
    done = spreadlab(
        "train",
        "--run-dir",
        str(run),
        *TINY,
        "algo.lr=1e30",
        "algo.max_grad_norm=none",
        "algo.anneal_lr=false",
    )
    assert done.returncode == 1
    status = json.loads((run / "status.json").read_text())
    assert status["status"] == "failed" and "non-finite" in status["reason"]
    assert "failed: non-finite" in done.stderr
    # Whatever checkpoints exist verified as finite when written (save refuses NaN/inf).
    for path in list_checkpoints(run / "checkpoints"):
        import torch

        payload = torch.load(path, weights_only=True)
        params = payload["trainer"]["agent"]
        assert all(torch.isfinite(t).all() for t in params.values() if t.is_floating_point())


def test_eval_command_prints_design_metric_names(reference):
    done = spreadlab("eval", str(reference), "--episodes", "30", "--json")
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert {
        "success",
        "success_any",
        "coverage",
        "team_return",
        "agent_return",
        "collisions",
        "inter_agent_distance",
        "entropy",
        "time_to_success",
    } <= set(summary)
    assert summary["episodes"] == 30
    assert (reference / "eval" / "greedy_30.npz").exists()
    missing = spreadlab("eval", str(reference / "nope"))
    assert missing.returncode == 2 and "not a run directory" in missing.stderr


def test_eval_on_the_pettingzoo_backend_plays_mpe2(reference):
    """``env.backend=pettingzoo`` scores the policy on mpe2 itself, not on the batched env."""
    import numpy as np

    from spreadlab.envs import SpreadConfig
    from spreadlab.envs.pettingzoo import PettingZooSpreadEnv
    from spreadlab.eval.rollout import EVAL_SEED_OFFSET
    from spreadlab.rundir import load_episodes

    ours = spreadlab("eval", str(reference), "--episodes", "20", "--json")
    theirs = spreadlab(
        "eval", str(reference), "--episodes", "20", "--json", "env.backend=pettingzoo"
    )
    assert ours.returncode == 0 and theirs.returncode == 0, theirs.stderr
    played = load_episodes(reference / "eval" / "greedy_20_env.backend=pettingzoo.npz")
    # The episodes are mpe2's: its landmarks, drawn by its own generators from the eval seed.
    mpe2 = PettingZooSpreadEnv(SpreadConfig(), num_envs=20, seed=5 + EVAL_SEED_OFFSET)
    mpe2.reset()  # as the rollout does: the episodes after the seeded one
    np.testing.assert_allclose(played.landmark_pos, mpe2.state.landmark_pos.numpy(), rtol=1e-6)
    batched = load_episodes(reference / "eval" / "greedy_20.npz")
    assert not np.allclose(played.landmark_pos, batched.landmark_pos)
    assert json.loads(theirs.stdout)["episodes"] == 20
    assert json.loads(theirs.stdout) != json.loads(ours.stdout)


def test_a_run_trained_on_mpe2_is_scored_on_mpe2(tmp_path):
    import numpy as np

    from spreadlab.envs import SpreadConfig
    from spreadlab.envs.pettingzoo import PettingZooSpreadEnv
    from spreadlab.eval.rollout import EVAL_SEED_OFFSET
    from spreadlab.rundir import load_episodes

    run = tmp_path / "paper"
    args = ["preset=paper", "seed=2", "train.env_steps=75", "train.final_eval_episodes=10"]
    done = spreadlab("train", "--run-dir", str(run), *args, "log.progress=off")
    assert done.returncode == 0, done.stderr
    played = load_episodes(run / "eval" / "final_greedy.npz")
    mpe2 = PettingZooSpreadEnv(SpreadConfig(), num_envs=10, seed=2 + EVAL_SEED_OFFSET)
    mpe2.reset()
    np.testing.assert_allclose(played.landmark_pos, mpe2.state.landmark_pos.numpy(), rtol=1e-6)
    # Scored on the batched env instead when asked, without building mpe2 for the trainer.
    batched = spreadlab("eval", str(run), "--episodes", "10", "--json", "env.backend=torch")
    assert batched.returncode == 0, batched.stderr
    on_torch = load_episodes(run / "eval" / "greedy_10_env.backend=torch.npz")
    assert not np.allclose(on_torch.landmark_pos, played.landmark_pos)


def test_tensorboard_events_hold_the_rows(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "run"
    done = spreadlab(
        "train", "--run-dir", str(run), *TINY, "train.env_steps=3200", "log.tensorboard=true"
    )
    assert done.returncode == 0, done.stderr
    events = EventAccumulator(str(run / "tensorboard"))
    events.Reload()
    values = [e.value for e in events.Scalars("loss/value")]
    expected = [r["loss/value"] for r in rows(run)]
    assert values == pytest.approx(expected, rel=1e-6)
    assert [e.step for e in events.Scalars("loss/value")] == [800, 1600, 2400, 3200]


def wandb_records(run: Path) -> dict:
    """What an offline W&B run wrote: its history rows, final summary and config."""
    from wandb.proto import wandb_internal_pb2
    from wandb.sdk.internal import datastore

    (path,) = run.glob("wandb/offline-run-*/run-*.wandb")
    store = datastore.DataStore()
    store.open_for_scan(str(path))

    def key(item) -> str:  # "loss/value" is stored nested: ("loss", "value")
        return item.key or "/".join(item.nested_key)

    out: dict = {"history": [], "summary": {}, "config": {}}
    while (data := store.scan_data()) is not None:
        record = wandb_internal_pb2.Record()
        record.ParseFromString(data)
        kind = record.WhichOneof("record_type")
        if kind == "history":
            out["history"].append({key(i): json.loads(i.value_json) for i in record.history.item})
        elif kind == "summary":
            out["summary"].update({key(i): json.loads(i.value_json) for i in record.summary.update})
        elif kind == "run":
            out["config"] = {i.key: json.loads(i.value_json) for i in record.run.config.update}
    return out


def test_wandb_offline_run_holds_the_rows_the_config_and_the_final_evaluation(tmp_path):
    pytest.importorskip("wandb", reason="the wandb extra (pip install 'spreadlab[wandb]')")
    run = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    cmd = [sys.executable, "-m", "spreadlab.cli", "train", "--run-dir", str(run), *TINY,
           "train.env_steps=3200", "log.wandb=true"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)
    assert done.returncode == 0, done.stderr
    found = wandb_records(run)
    logged = [r for r in found["history"] if "loss/value" in r]
    assert [r["_step"] for r in logged] == [800, 1600, 2400, 3200]  # env steps on the x axis
    assert [r["loss/value"] for r in logged] == pytest.approx([r["loss/value"] for r in rows(run)])
    final = json.loads((run / "eval" / "final_greedy.json").read_text())
    assert found["summary"]["final/success"] == final["success"]
    assert found["summary"]["final/coverage"] == pytest.approx(final["coverage"])
    assert found["config"]["algo"]["name"] == "ippo" and found["config"]["seed"] == 5
    assert (run / "wandb" / "run_id").read_text().strip() in str(next(run.glob("wandb/off*")))


def test_a_wandb_that_cannot_start_leaves_the_folder_as_it_was(tmp_path, monkeypatch):
    wandb = pytest.importorskip("wandb", reason="the wandb extra")
    from spreadlab.config import resolve
    from spreadlab.training import RunError, train_run

    def no_login(**_):
        raise wandb.errors.UsageError("No API key configured.")

    monkeypatch.setattr(wandb, "init", no_login)
    run = tmp_path / "run"
    with pytest.raises(RunError, match=r"W&B did not start .*No API key.*WANDB_MODE=offline"):
        train_run(resolve({}, [*TINY, "log.wandb=true"]), run)
    # Nothing of a run was written, so the same command can simply be run again.
    assert {p.name for p in run.iterdir()} <= {".lock"}


def test_wandb_missing_is_a_clear_error_before_any_file(tmp_path, monkeypatch):
    from spreadlab.config import resolve
    from spreadlab.training import RunError, train_run

    monkeypatch.setitem(sys.modules, "wandb", None)
    run = tmp_path / "run"
    with pytest.raises(
        RunError, match=r"needs the wandb package: pip install 'spreadlab\[wandb\]'"
    ):
        train_run(resolve({}, [*TINY, "log.wandb=true"]), run)
    assert not run.exists()


def test_tensorboard_missing_is_a_clear_error_before_any_file(tmp_path, monkeypatch):
    from spreadlab.config import resolve
    from spreadlab.training import RunError, train_run

    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)
    run = tmp_path / "run"
    with pytest.raises(RunError, match=r"needs the tensorboard package"):
        train_run(resolve({}, [*TINY, "log.tensorboard=true"]), run)
    assert not run.exists()


def test_resume_refuses_env_defining_changes_and_keeps_the_config(reference):
    before = (reference / "config.yaml").read_text()
    for override in (
        "env.backend=pettingzoo",
        "env.max_cycles=30",
        "seed=6",
        "algo.rollout_steps=10",
    ):
        done = spreadlab("train", "--resume", str(reference), override)
        assert done.returncode == 2, (override, done.stderr)
        assert "cannot resume with changed keys" in done.stderr and "Traceback" not in done.stderr
    assert (reference / "config.yaml").read_text() == before


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["env.continuous_actions=true"],
            "env.continuous_actions must be false for ippo and mappo",
        ),
        (["algo.minibatches=100000"], "algo.minibatches must be <= num_envs x rollout_steps"),
        (["env.backend=pettingzoo", "env.n_landmarks=4"], "n_landmarks must equal n_agents"),
    ],
)
def test_settings_the_trainer_cannot_run_are_refused_before_any_file(tmp_path, args, message):
    run = tmp_path / "run"
    done = spreadlab("train", "--run-dir", str(run), *TINY, *args)
    assert done.returncode == 2 and message in done.stderr, done.stderr
    assert done.stderr.strip().count("\n") == 0
    assert not run.exists()


def test_run_dir_that_is_a_file_is_a_one_line_error(tmp_path):
    target = tmp_path / "file"
    target.write_text("not a run")
    done = spreadlab("train", "--run-dir", str(target), *TINY)
    assert done.returncode == 2 and "is not a directory" in done.stderr
    assert target.read_text() == "not a run"


def test_a_crash_inside_the_loop_marks_the_run_failed(tmp_path, monkeypatch):
    from spreadlab.algos.ippo import IPPOTrainer
    from spreadlab.config import resolve
    from spreadlab.training import train_run

    def boom(self):
        raise RuntimeError("device lost\nsecond line")

    monkeypatch.setattr(IPPOTrainer, "iterate", boom)
    run = tmp_path / "run"
    with pytest.raises(RuntimeError, match="device lost"):
        train_run(resolve({}, TINY), run)
    status = json.loads((run / "status.json").read_text())
    assert status["status"] == "failed" and status["reason"] == "RuntimeError: device lost"


def test_float64_env_trains_with_float32_networks():
    from spreadlab.config import resolve
    from spreadlab.training import build_trainer

    trainer = build_trainer(resolve({}, [*TINY, "env.dtype=float64"]))
    row = trainer.iterate()
    assert math.isfinite(row["loss/policy"])


def test_resumed_constant_lr_comes_from_the_config():
    from spreadlab.config import resolve
    from spreadlab.training import build_trainer

    first = build_trainer(resolve({}, [*TINY, "algo.anneal_lr=false", "algo.lr=5e-4"]))
    first.iterate()
    second = build_trainer(resolve({}, [*TINY, "algo.anneal_lr=false", "algo.lr=2e-4"]))
    second.load_state_dict(first.state_dict())
    second.iterate()
    assert float(second.optimizer.param_groups[0]["lr"]) == pytest.approx(2e-4)


OFF_POLICY_TINY = [
    "algo.num_envs=8",
    "algo.learning_starts=16",
    "algo.batch_size=64",
    "algo.updates_per_iteration=2",
    "train.env_steps=8000",
    "train.eval_every=3",
    "train.eval_episodes=10",
    "train.final_eval_episodes=10",
    "train.checkpoint_every=2",
    "env.compile=false",
    "log.progress=lines",
    "seed=3",
]  # 40 iterations of 8 envs x 25 steps


@pytest.mark.parametrize("algo", ["qmix", "maddpg"])
def test_off_policy_runs_resume_exactly_with_their_replay(tmp_path, algo):
    args = [f"algo={algo}", *OFF_POLICY_TINY]
    whole = tmp_path / "whole"
    done = spreadlab("train", "--run-dir", str(whole), *args)
    assert done.returncode == 0, done.stderr
    assert any("loss/" in key for key in rows(whole)[-1])  # it trained, not only collected
    run = tmp_path / "killed"
    proc = spreadlab("train", "--run-dir", str(run), *args, wait=False)
    wait_for_rows(run, 5, proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert len(rows(run)) < 40  # killed mid-run, so the resume below has work to do
    resumed = spreadlab("train", "--resume", str(run))
    assert resumed.returncode == 0, resumed.stderr
    assert "resuming from ckpt_" in resumed.stderr
    assert rows(run) == rows(whole)


def test_eval_at_another_n_runs_a_partially_observing_policy(tmp_path, reference):
    run = tmp_path / "po"
    po = ["env.num_landmark_neighbors=3", "env.num_agent_neighbors=2", "algo.agent_ids=false"]
    done = spreadlab("train", "--run-dir", str(run), *TINY, "train.env_steps=1600", *po)
    assert done.returncode == 0, done.stderr
    moved = spreadlab("eval", str(run), "--episodes", "30", "--json", "env.n_agents=6")
    assert moved.returncode == 0, moved.stderr
    assert 0.0 <= json.loads(moved.stdout)["success"] <= 1.0
    assert (run / "eval" / "greedy_30_env.n_agents=6.json").is_file()
    # A policy whose inputs grow with N cannot, and says what would.
    full = spreadlab("eval", str(reference), "env.n_agents=6")
    assert full.returncode == 2 and full.stderr.count("\n") == 1
    assert "to transfer across N, train with algo.net=attention" in full.stderr
    other = spreadlab("eval", str(reference), "algo.lr=1")
    assert other.returncode == 2 and "eval takes env.* settings only" in other.stderr
