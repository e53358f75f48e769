"""The teacher API: shapes, the Protocols, and the scripted teacher equal to ``algo=scripted``
acting on the env's own observations, step after step, for the full view and a k-nearest one."""

from __future__ import annotations

import pytest
import torch

from spreadlab.algos.references import ReferenceTrainer, ScriptedConfig
from spreadlab.algos.teachers import ScoringTeacher, ScriptedTeacher, Teacher
from spreadlab.envs.config import FULL_VIEW, View
from spreadlab.envs.spread import N_ACTIONS, SpreadConfig, SpreadEnv, SpreadState


def test_the_scripted_teacher_scores_every_action_and_acts_on_the_best():
    env = SpreadEnv(SpreadConfig(n_agents=4, n_landmarks=5), num_envs=7, seed=3)
    teacher = ScriptedTeacher(horizon=2)
    scores = teacher.scores(env.state)
    actions = teacher.act(env.state)
    assert scores.shape == (7, 4, N_ACTIONS) and scores.dtype == torch.float32
    assert actions.shape == (7, 4) and actions.dtype == torch.int64
    assert torch.equal(actions, scores.argmax(-1))
    assert (scores <= 0).all()  # minus a cost
    assert isinstance(teacher, ScoringTeacher) and isinstance(teacher, Teacher)


@pytest.mark.parametrize(
    "config",
    [
        SpreadConfig(n_agents=3),
        SpreadConfig(n_agents=8, num_landmark_neighbors=6, num_agent_neighbors=5),
        SpreadConfig(n_agents=4, n_landmarks=2, num_agent_neighbors=5),  # padded agent slots
    ],
    ids=["full", "6/5 view", "padded"],
)
def test_the_scripted_teacher_is_the_scripted_policy_from_the_state(config):
    env = SpreadEnv(config, num_envs=64, seed=1)
    policy = ReferenceTrainer(env, ScriptedConfig(), seed=0).policy(greedy=True)
    teacher = ScriptedTeacher()
    for _ in range(12):
        scripted, _ = policy(env.observations())
        assert torch.equal(teacher.act(env.state, config.view), scripted)
        env.step(scripted)


def test_a_privileged_teacher_plans_on_more_than_the_view_shows():
    config = SpreadConfig(n_agents=8, num_landmark_neighbors=2, num_agent_neighbors=1)
    env = SpreadEnv(config, num_envs=64, seed=2)
    teacher = ScriptedTeacher()
    own, full = teacher.act(env.state, config.view), teacher.act(env.state, FULL_VIEW)
    assert not torch.equal(own, full)  # a 2/1 view of 8 agents hides what the plan needs


def test_a_planner_of_ones_own_is_a_teacher():
    class StandStill:
        def act(self, state: SpreadState, view: View = FULL_VIEW) -> torch.Tensor:
            return torch.zeros(state.agent_pos.shape[:2], dtype=torch.int64)

    assert isinstance(StandStill(), Teacher) and not isinstance(StandStill(), ScoringTeacher)


def test_the_documented_example_runs():
    from spreadlab.algos import teachers

    doc = teachers.__doc__ or ""
    code = doc.split("```python\n", 1)[1].split("```", 1)[0]
    scope: dict[str, object] = {}
    exec(code, scope)  # the module docstring's example, as a reader would paste it
    assert scope["actions"].shape == (512, 6) and scope["labels"].shape == (512, 6, N_ACTIONS)


@pytest.mark.parametrize("view", [FULL_VIEW, View(2, 1)], ids=["full", "2/1 view"])
def test_with_moving_landmarks_the_teacher_plans_as_the_scripted_policy_that_sees_them(view):
    config = SpreadConfig(
        n_agents=3, landmark_speed=0.5, observe_landmark_velocity=True,
        num_landmark_neighbors=view.landmarks, num_agent_neighbors=view.agents,
    )  # fmt: skip
    env = SpreadEnv(config, num_envs=64, seed=4)
    policy = ReferenceTrainer(env, ScriptedConfig(), seed=0).policy(greedy=True)
    teacher = ScriptedTeacher(arena=config.arena)
    assert env.state.landmark_vel is not None
    for _ in range(12):
        scripted, _ = policy(env.observations())
        assert torch.equal(teacher.act(env.state, view), scripted)
        env.step(scripted)
