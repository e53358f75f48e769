"""PPO from another run's actor (``train.init_from``): the actor it starts from, the critic-only
warm-up, exact resume across the switch, and one-line refusals of a policy that does not fit."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch

from spreadlab.algos.ippo import success_shaped
from spreadlab.common.checkpoint import latest_valid
from spreadlab.rundir import RunPaths, write_status

from .test_training import rows, spreadlab, wait_for_rows

COMMON = [
    "preset=fast",  # PPO alone (a plain train's default preset imitates first)
    "env.n_agents=2",
    "env.compile=false",
    "algo.num_envs=8",
    "algo.hidden=16",
    "train.eval_episodes=10",
    "train.final_eval_episodes=10",
    "log.progress=lines",
]
IMITATE = ["algo=imitate", *COMMON, "train.env_steps=800", "train.eval_every=0"]
PPO = [*COMMON, "train.env_steps=2000", "train.eval_every=5", "train.checkpoint_every=2",
       "algo.epochs=2", "algo.minibatches=2", "algo.critic_warmup=3", "seed=4"]  # fmt: skip
"""10 PPO iterations of 8 envs x 25 steps, the first 3 training the critics alone."""


@pytest.fixture(scope="module")
def student(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("imitate") / "run"
    done = spreadlab("train", "--run-dir", str(run), *IMITATE)
    assert done.returncode == 0, done.stderr
    return run


def weights(run: Path, prefix: str) -> dict[str, torch.Tensor]:
    found = latest_valid(run / "checkpoints")
    assert found is not None
    state = found[1]["trainer"]["agent"]
    return {k: v for k, v in state.items() if k.startswith(prefix)}


def test_ppo_starts_from_the_students_actor_and_warms_its_critic_up_first(student, tmp_path):
    run = tmp_path / "ppo"
    warm = [*PPO, "train.env_steps=600", f"train.init_from={student}"]  # 3 iterations, all warm-up
    done = spreadlab("train", "--run-dir", str(run), *warm)
    assert done.returncode == 0, done.stderr
    assert all(r["loss/policy"] == 0.0 and r["loss/value"] > 0 for r in rows(run))
    theirs, mine = weights(student, "actor."), weights(run, "actor.")
    assert theirs.keys() == mine.keys() and all(torch.equal(theirs[k], mine[k]) for k in mine)
    norm = weights(run, "obs_norm.")
    assert norm["obs_norm.count"] > weights(student, "obs_norm.")["obs_norm.count"]  # it goes on


def test_a_run_from_another_resumes_exactly_without_it(student, tmp_path):
    source = tmp_path / "student"
    shutil.copytree(student, source)
    args = [*PPO, f"train.init_from={source}"]
    whole = tmp_path / "whole"
    assert spreadlab("train", "--run-dir", str(whole), *args).returncode == 0
    run = tmp_path / "killed"
    proc = spreadlab("train", "--run-dir", str(run), *args, wait=False)
    wait_for_rows(run, 5, proc)  # past the warm-up, mid-run
    proc.kill()
    proc.wait()
    assert len(rows(run)) < 10
    shutil.rmtree(source)  # a resumed run's policy is in its own checkpoints
    resumed = spreadlab("train", "--resume", str(run))
    assert resumed.returncode == 0, resumed.stderr
    assert rows(run) == rows(whole)


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        (["train.init_from=nowhere"], "train.init_from: nowhere is not a run directory"),
        (["algo.hidden=32"], "its actor does not fit this run's: algo.hidden is 16 there, 32 here"),
        (["algo.activation=relu"], "algo.activation is tanh there, relu here"),
        (["env.n_agents=3"], "its agents observe 12 numbers, this run's 18"),
        (["algo=qmix"], "a policy passes between runs of algo=ippo, mappo or imitate"),
    ],
)
def test_a_policy_that_does_not_fit_is_one_line_and_nothing_written(
    student, tmp_path, settings, message
):
    run = tmp_path / "ppo"
    args = [*COMMON, f"train.init_from={student}", *settings]
    done = spreadlab("train", "--run-dir", str(run), *args)
    assert done.returncode == 2
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert not run.exists()


def test_success_shaping_by_hand():
    # Agents 0 and 1 touch (0.25 apart), each within 0.05 of its own landmark; agent 2 is far.
    agents = torch.tensor([[[0.0, 0.0], [0.25, 0.0], [3.0, 3.0]]])
    landmarks = torch.tensor([[[0.05, 0.0], [0.2, 0.0], [5.0, 5.0]]])
    zero = torch.zeros(1, 3)
    excused = success_shaped(zero, agents, landmarks, 0.5, excuse_contacts=True, bonus=0.0)
    assert excused.tolist() == [[0.5, 0.5, 0.0]]  # their contact penalty given back
    bonus = success_shaped(zero, agents, landmarks, 0.5, excuse_contacts=False, bonus=0.6)
    assert torch.allclose(bonus, torch.full((1, 3), 0.4))  # 2 of 3 landmarks held
    # Two agents on one landmark contend: the contact stays, and the landmark counts once.
    crowd = torch.tensor([[[0.0, 0.0], [0.1, 0.0], [3.0, 3.0]]])
    spot = torch.tensor([[[0.05, 0.0], [2.0, 2.0], [5.0, 5.0]]])
    both = success_shaped(zero, crowd, spot, 0.5, excuse_contacts=True, bonus=0.3)
    assert torch.allclose(both, torch.full((1, 3), 0.1))
    # A bonus per env (the last step's, where an episode ended): only that env's agents get it.
    agents2, landmarks2 = agents.expand(2, 3, 2), landmarks.expand(2, 3, 2)
    per_env = torch.tensor([[0.0], [3.0]])
    final = success_shaped(torch.zeros(2, 3), agents2, landmarks2, 0.5, False, per_env)
    assert torch.allclose(final, torch.tensor([[0.0] * 3, [2.0] * 3]))


def test_the_final_step_bonus_is_paid_where_episodes_end_only():
    from spreadlab.algos.ippo import IPPOConfig, IPPOTrainer, collect
    from spreadlab.envs.spread import SpreadConfig, SpreadEnv

    returns = []
    for max_cycles in (1, 2):  # the step ends every episode, or none
        for bonus in (0.0, 100.0):
            cfg = IPPOConfig(num_envs=8, rollout_steps=1, hidden=8, final_coverage_bonus=bonus)
            env = SpreadEnv(SpreadConfig(n_agents=2, max_cycles=max_cycles), num_envs=8, seed=1)
            landmarks = env.state.landmark_pos.clone()
            # At rest on their landmarks: a step moves no agent (positions move by the old
            # velocity), so every landmark is held after it.
            env.set_state(landmarks.clone(), torch.zeros_like(landmarks), landmarks)
            trainer = IPPOTrainer(env, cfg, 8, seed=1)
            returns.append(collect(trainer.agent, env, cfg, trainer.action_generator).returns)
    assert torch.allclose(returns[1] - returns[0], torch.full_like(returns[0], 100.0))
    assert torch.equal(returns[3], returns[2])


@pytest.mark.parametrize("kill_after_rows", [2, 5])  # while imitating; after the switch
def test_imitation_then_ppo_in_one_run_resumes_exactly_on_either_side(tmp_path, kill_after_rows):
    args = [*PPO, "algo.imitation_steps=600", "algo.critic_warmup=1"]
    whole = tmp_path / "whole"
    done = spreadlab("train", "--run-dir", str(whole), *args)
    assert done.returncode == 0, done.stderr
    got = rows(whole)
    assert ["loss/imitation" in r for r in got] == [True] * 3 + [False] * 7
    assert got[3]["loss/policy"] == 0.0 and got[4]["loss/policy"] != 0.0
    run = tmp_path / "killed"
    proc = spreadlab("train", "--run-dir", str(run), *args, wait=False)
    wait_for_rows(run, kill_after_rows, proc)
    proc.kill()
    proc.wait()
    resumed = spreadlab("train", "--resume", str(run))
    assert resumed.returncode == 0, resumed.stderr
    assert rows(run) == got


def test_the_taught_preset_imitates_then_fine_tunes_with_the_success_signals():
    from spreadlab.config import resolve

    algo = resolve({}, ["preset=taught"]).algo
    assert algo.imitation_steps > 0 and algo.critic_warmup > 0 and algo.labels == "soft"
    assert algo.excuse_matched_contacts and algo.coverage_bonus > 0


def test_a_run_restarted_from_the_beginning_starts_from_the_other_runs_policy(student, tmp_path):
    run = tmp_path / "ppo"
    warm = [*PPO, "train.env_steps=600", f"train.init_from={student}"]  # all critic warm-up
    assert spreadlab("train", "--run-dir", str(run), *warm).returncode == 0
    for checkpoint in (run / "checkpoints").glob("*.pt"):
        checkpoint.write_bytes(b"damaged")  # no usable checkpoint left
    write_status(RunPaths(run), "interrupted")  # as a stopped run's, so there is work to resume
    restarted = spreadlab("train", "--resume", str(run), "--restart")
    assert restarted.returncode == 0, restarted.stderr
    assert "policy from" in restarted.stderr
    theirs, mine = weights(student, "actor."), weights(run, "actor.")
    assert all(torch.equal(theirs[k], mine[k]) for k in mine)  # not a fresh actor
