"""spreadlab's env as a BenchMARL task.

BenchMARL lives in its own environment (it pulls a torchvision that does not load beside the CPU
torch 2.13.0), so the default suite skips these; run them there:

    bash benchmarks/benchmarl/setup.sh
    .venv-benchmarl/bin/python -m pytest tests/envs/test_benchmarl.py
"""

from __future__ import annotations

import json

import pytest
import torch

pytest.importorskip(
    "benchmarl", reason="BenchMARL is not installed here (bash benchmarks/benchmarl/setup.sh)"
)

from benchmarl.algorithms import MappoConfig
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models import MlpConfig
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from spreadlab.envs.benchmarl import spread_task


def _experiment(tmp_path, **settings) -> Experiment:
    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_frames = 2 * 8 * 25
    cfg.on_policy_collected_frames_per_batch = 8 * 25
    cfg.on_policy_n_envs_per_worker = 8
    cfg.on_policy_n_minibatch_iters = 1
    cfg.on_policy_minibatch_size = 100
    cfg.prefer_continuous_actions = False
    cfg.evaluation = True
    cfg.evaluation_interval = 8 * 25
    cfg.evaluation_episodes = 4
    cfg.render = False
    cfg.loggers = []
    cfg.create_json = False
    cfg.checkpoint_at_end = False
    cfg.save_folder = str(tmp_path)
    model = MlpConfig.get_from_yaml()
    model.num_cells = [16]
    return Experiment(task=spread_task(**settings), algorithm_config=MappoConfig.get_from_yaml(),
                      model_config=model, seed=0, config=cfg)  # fmt: skip


def test_benchmarl_trains_and_evaluates_on_the_batched_env(tmp_path):
    experiment = _experiment(tmp_path, n_agents=4, max_cycles=25)
    assert experiment.test_env.batch_size == (4,)  # one batched env, not a SerialEnv
    assert experiment.max_steps == 25
    assert experiment.group_map == {"agents": [f"agent_{i}" for i in range(4)]}
    experiment.run()
    assert experiment.total_frames == 400
    obs = torch.zeros(6, 4, spread_task(n_agents=4).spread_config(False).obs_dim)
    td = TensorDict({"agents": TensorDict({"observation": obs}, batch_size=[6, 4])}, [6])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        actions = experiment.policy(td)["agents", "action"]
    assert actions.shape == (6, 4) and actions.dtype == torch.int64


def test_a_task_config_names_spreadconfig_fields_only():
    with pytest.raises(ValueError, match=r"unknown SpreadConfig field\(s\).*'agents'"):
        spread_task(agents=3)
    assert spread_task(n_agents=5).spread_config(True).continuous_actions


def test_the_off_policy_side_by_side_keeps_benchmarl_s_own_defaults(tmp_path):
    """benchmarks/benchmarl_side_by_side.py's off-policy runs: BenchMARL's experiment defaults
    (its replay, optimizer steps, exploration), spreadlab's env, discrete moves where the
    algorithm has them (BenchMARL's MADDPG has only continuous actions), and a greedy policy
    that spreadlab's evaluation can play."""
    from tests.benchmark_scripts import load_benchmark

    bench = load_benchmark("benchmarl_side_by_side")
    defaults = ExperimentConfig.get_from_yaml()
    for algo in bench.OFF_POLICY:
        experiment = bench.off_policy_experiment(algo, 0, 600, tmp_path / algo)
        keys = ("off_policy_n_optimizer_steps", "off_policy_train_batch_size", "lr", "gamma",
                "off_policy_memory_size", "exploration_eps_init")  # fmt: skip
        assert {k: getattr(experiment.config, k) for k in keys} == {
            k: getattr(defaults, k) for k in keys
        }
        assert experiment.config.max_n_frames == 600 and not experiment.config.evaluation
        assert experiment.continuous_actions == (algo == "maddpg")
        assert experiment.model_config.num_cells == [256, 256]  # BenchMARL's own MLP
        # Its greedy policy plays spreadlab's evaluation in its own action space.
        act = bench.greedy(experiment.policy)
        scores = bench.score_on_spreadlab(act, 0, 4, continuous=experiment.continuous_actions)
        assert set(scores) == {"success", "coverage", "agent_return"}


def test_a_failed_run_is_named_and_the_others_are_kept(tmp_path, monkeypatch, capsys):
    from tests.benchmark_scripts import load_benchmark

    bench = load_benchmark("benchmarl_side_by_side")

    def measure(name, seed, *spec):
        if name == "spreadlab-vdn":
            raise RuntimeError("diverged")
        return {"run": name, "system": "spreadlab", "algo": name, "env": "spreadlab",
                "seed": seed, "env_steps": 100, "train_seconds": 1.0, "success": 0.5,
                "coverage": 0.5, "agent_return": -1.0, "env_steps_per_s": 100.0}  # fmt: skip

    monkeypatch.setattr(bench, "measure", measure)
    out = tmp_path / "b.json"
    argv = ["--runs", "spreadlab-qmix", "spreadlab-vdn", "spreadlab-iql", "--env-steps", "100",
            "--out", str(out)]  # fmt: skip
    assert bench.main(argv) == 1
    assert "failed: spreadlab-vdn seed 0: RuntimeError: diverged" in capsys.readouterr().err
    rows = json.loads(out.read_text())["rows"]
    assert [r["run"] for r in rows] == ["spreadlab-qmix", "spreadlab-iql"]  # kept, written
    # Each row names where it was measured: a later checkout resumes the file with its own rows.
    assert {r["commit"] for r in rows} == {bench.COMMIT_AT_START} and all(r["date"] for r in rows)
