"""DAgger (``algo=imitate``): it learns from the scripted teacher, its buffer keeps the newest
labels, its labels are the teacher's, and it refuses what cannot work. Exact resume and the
rest of the trainer contract are ``test_contract.py``'s (every registered algorithm)."""

from __future__ import annotations

import pytest
import torch

from spreadlab.algos.dagger import LabelBuffer
from spreadlab.algos.imitate import ImitateConfig, ImitateTrainer
from spreadlab.algos.teachers import ScriptedTeacher
from spreadlab.cli import main
from spreadlab.envs.config import FULL_VIEW, View
from spreadlab.envs.spread import SpreadConfig, SpreadEnv, SpreadState

from .learning import train_and_score


@pytest.mark.parametrize("labels", ["hard", "soft"])
def test_dagger_learns_to_cover_in_seconds(labels):
    env_cfg = SpreadConfig(n_agents=2)
    cfg = ImitateConfig(num_envs=32, hidden=32, imitation_minibatch=256, labels=labels)
    trainer = ImitateTrainer(SpreadEnv(env_cfg, num_envs=32, seed=0), cfg, 32 * 25 * 12, 0)
    learned, rand, row = train_and_score(trainer, env_cfg)
    # Measured at this budget (seed 0): success 0.55 (hard) and 0.51 (soft), random 0.00.
    assert learned["success"] > rand["success"] + 0.3, (learned, rand)
    assert learned["coverage"] > rand["coverage"] + 0.3
    assert row["train/label_accuracy"] > 0.5 and row["train/teacher_share"] < 1e-3


def test_the_buffer_keeps_the_newest_rows_in_a_ring():
    buffer = LabelBuffer(4, (1, 1), soft=False, device="cpu")
    buffer.add(torch.tensor([0.0, 1.0, 2.0]).view(3, 1, 1), torch.tensor([[0], [1], [2]]))
    buffer.add(torch.tensor([3.0, 4.0, 5.0]).view(3, 1, 1), torch.tensor([[3], [4], [5]]))
    assert buffer.size == 4 and buffer.position == 2
    assert buffer.obs.flatten().tolist() == [4.0, 5.0, 2.0, 3.0]
    assert buffer.labels.flatten().tolist() == [4, 5, 2, 3]
    buffer.add(torch.arange(6.0, 12.0).view(6, 1, 1), torch.arange(6, 12).view(6, 1))
    assert sorted(buffer.obs.flatten().tolist()) == [8.0, 9.0, 10.0, 11.0]
    restored = LabelBuffer(4, (1, 1), soft=False, device="cpu")
    restored.load_state_dict(buffer.state_dict())
    assert torch.equal(restored.obs, buffer.obs) and restored.position == buffer.position
    with pytest.raises(ValueError, match="labels are of another kind"):
        LabelBuffer(4, (1, 1), soft=True, device="cpu").load_state_dict(buffer.state_dict())


@pytest.mark.parametrize("view", ["full", "own"])
def test_labels_are_the_teachers_choice_from_the_state(view):
    env_cfg = SpreadConfig(n_agents=7, num_landmark_neighbors=3, num_agent_neighbors=2)
    env = SpreadEnv(env_cfg, num_envs=16, seed=4)
    for labels in ("hard", "soft"):
        cfg = ImitateConfig(num_envs=16, labels=labels, teacher_view=view, temperature=0.1)
        trainer = ImitateTrainer(env, cfg, 400, 0)
        actions, given = trainer.dagger.teach(FULL_VIEW if view == "full" else env_cfg.view)
        scores = ScriptedTeacher().scores(env.state, FULL_VIEW if view == "full" else env_cfg.view)
        assert torch.equal(actions, scores.argmax(-1))
        if labels == "hard":
            assert torch.equal(given, actions)
        else:
            assert torch.allclose(given, torch.softmax(scores / 0.1, dim=-1))


def test_a_teacher_of_ones_own_teaches_hard_labels_only():
    class AlwaysRight:
        def act(self, state: SpreadState, view: View = FULL_VIEW) -> torch.Tensor:
            return torch.full(state.agent_pos.shape[:2], 2, dtype=torch.int64)

    env = SpreadEnv(SpreadConfig(n_agents=2), num_envs=8, seed=0)
    hard = ImitateConfig(num_envs=8, labels="hard")
    trainer = ImitateTrainer(env, hard, 400, 0, teacher=AlwaysRight())
    trainer.iterate()
    buffer = trainer.dagger.buffer
    assert (buffer.labels[: buffer.size] == 2).all()
    with pytest.raises(ValueError, match="labels=soft needs a teacher with scores"):
        ImitateTrainer(env, ImitateConfig(num_envs=8), 400, 0, AlwaysRight())


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ("algo.teacher_share=1.5", "algo.teacher_share must be in [0, 1], got 1.5"),
        ("algo.beta_decay=-0.1", "algo.beta_decay must be in [0, 1], got -0.1"),
        ("algo.labels=fuzzy", "algo.labels must be one of soft, hard, got 'fuzzy'"),
        ("algo.teacher_view=mine", "algo.teacher_view must be one of full, own"),
        ("algo.temperature=0", "algo.temperature must be > 0"),
        ("algo.horizon=5", "algo.horizon must be <= 4"),
    ],
)
def test_bad_imitation_settings_give_one_line_and_exit_2(setting, message, capsys, tmp_path):
    run = tmp_path / "run"
    assert main(["train", "algo=imitate", setting, "--run-dir", str(run)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not run.exists()


def test_an_ippo_run_imitates_first_then_warms_its_critic_then_ppo_and_resumes_anywhere():
    from spreadlab.algos.ippo import IPPOConfig, IPPOTrainer

    from .test_contract import saved, untimed

    env_cfg = SpreadConfig(n_agents=2, max_cycles=10)
    cfg = IPPOConfig(num_envs=4, rollout_steps=5, hidden=8, epochs=2, minibatches=2,
                     imitation_steps=40, critic_warmup=1, imitation_minibatch=8)  # fmt: skip

    def fresh() -> IPPOTrainer:
        return IPPOTrainer(SpreadEnv(env_cfg, num_envs=4, seed=2), cfg, 100, seed=2)

    trainer, states, rows = fresh(), [], []
    while trainer.iteration < trainer.iterations:
        states.append(saved(trainer))
        rows.append(untimed(trainer.iterate()))
    assert trainer.imitation_iterations == 2 and len(rows) == 5
    assert all("loss/imitation" in r and "loss/policy" not in r for r in rows[:2])
    assert (
        "dagger" in states[1]["trainer"] and "dagger" not in states[2]["trainer"]
    )  # at the switch
    assert rows[2]["loss/policy"] == 0.0 and rows[2]["loss/value"] > 0  # the critic alone
    assert all(r["loss/policy"] != 0.0 for r in rows[3:])
    for k, state in enumerate(states):
        restored = fresh()
        restored.load_state_dict(state["trainer"])
        assert untimed(restored.iterate()) == rows[k], k


def test_a_budget_that_ends_while_imitating_goes_on_imitating_when_raised():
    from spreadlab.algos.ippo import IPPOConfig, IPPOTrainer

    from .test_contract import saved

    env_cfg = SpreadConfig(n_agents=2, max_cycles=10)
    cfg = IPPOConfig(num_envs=4, rollout_steps=5, hidden=8, imitation_steps=60)
    short = IPPOTrainer(SpreadEnv(env_cfg, num_envs=4, seed=0), cfg, 20, seed=0)
    short.iterate()  # the whole budget, one of the three imitation iterations
    longer = IPPOTrainer(SpreadEnv(env_cfg, num_envs=4, seed=0), cfg, 100, seed=0)
    longer.load_state_dict(saved(short)["trainer"])
    assert longer.imitating and "loss/imitation" in longer.iterate()


def test_a_partly_full_buffer_saves_its_rows_only():
    buffer = LabelBuffer(1000, (3, 18), soft=True, device="cpu")
    buffer.add(torch.ones(10, 3, 18), torch.full((10, 3, 5), 0.2))
    state = buffer.state_dict()
    assert state["obs"].untyped_storage().nbytes() == 10 * 3 * 18 * 4
    assert state["labels"].untyped_storage().nbytes() == 10 * 3 * 5 * 4
