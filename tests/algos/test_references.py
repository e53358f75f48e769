"""The reference policies: the physics the oracle relies on, its assignment, and its margin."""

from __future__ import annotations

import json

import pytest
import torch

from spreadlab.algos.references import (
    ReferenceTrainer,
    ScriptedConfig,
    assigned_targets,
    parse_observation,
)
from spreadlab.cli import main
from spreadlab.envs.spread import SpreadConfig, SpreadEnv
from spreadlab.eval.metrics import compute_metrics
from spreadlab.eval.rollout import rollout_episodes


def one_agent_env(pos, landmark, max_cycles=100):
    env = SpreadEnv(SpreadConfig(n_agents=1, max_cycles=max_cycles), 1, dtype="float64")
    obs = env.set_state(
        torch.tensor([[pos]], dtype=torch.float64),
        torch.zeros(1, 1, 2, dtype=torch.float64),
        torch.tensor([[landmark]], dtype=torch.float64),
    )
    return env, obs


def test_a_kick_moves_the_resting_point_by_exactly_0_2():
    # The lattice the oracle's docstring describes, checked on the env itself: one +x kick from
    # rest, then no-ops until the agent stops.
    env, _ = one_agent_env((0.0, 0.0), (0.9, 0.9))
    env.step(torch.tensor([[2]]))
    for _ in range(80):
        env.step(torch.tensor([[0]]))
    rest = env.state.agent_pos[0, 0]
    torch.testing.assert_close(
        rest, torch.tensor([0.2, 0.0], dtype=torch.float64), atol=1e-9, rtol=0
    )


@pytest.mark.parametrize(("horizon", "settles"), [(1, False), (3, True)])
def test_lookahead_hovers_off_the_lattice_where_a_stop_point_controller_cannot(horizon, settles):
    # Landmark at (0.1, 0.1) from rest: the nearest lattice points are 0.141 away.
    env, obs = one_agent_env((0.0, 0.0), (0.1, 0.1), max_cycles=40)
    trainer = ReferenceTrainer(env, ScriptedConfig(horizon=horizon), seed=0)
    act = trainer.policy(greedy=True)
    inside = []
    for _ in range(30):
        actions, _ = act(obs.float())
        obs, *_ = env.step(actions)
        gap = env.state.agent_pos[0, 0] - torch.tensor([0.1, 0.1], dtype=torch.float64)
        inside.append(bool(gap.norm() < 0.1))
    assert all(inside[-10:]) is settles


def test_each_agent_solves_the_assignment_from_its_own_view():
    # Agent 0 at 0, agent 1 at 0.5; landmarks at 0.4 and 1.5 on the x axis. Both are nearest to
    # the landmark at 0.4, but the cheapest assignment sends agent 1 to 1.5 (1.4 < 1.6).
    cfg = SpreadConfig(n_agents=2)
    env = SpreadEnv(cfg, 1, dtype="float64")
    obs = env.set_state(
        torch.tensor([[[0.0, 0.0], [0.5, 0.0]]], dtype=torch.float64),
        torch.zeros(1, 2, 2, dtype=torch.float64),
        torch.tensor([[[0.4, 0.0], [1.5, 0.0]]], dtype=torch.float64),
    )
    _, _, land, others = parse_observation(obs, 2)
    target = assigned_targets(land, others)  # relative to each agent
    torch.testing.assert_close(target[0, 0], torch.tensor([0.4, 0.0], dtype=torch.float64))
    torch.testing.assert_close(target[0, 1], torch.tensor([1.0, 0.0], dtype=torch.float64))


def test_scripted_beats_random_by_a_wide_margin():
    cfg = SpreadConfig(n_agents=3)
    env = SpreadEnv(cfg, 1)
    scripted = ReferenceTrainer(env, ScriptedConfig(), seed=0).policy(greedy=True)
    done = compute_metrics(rollout_episodes(scripted, cfg, 200, seed=0)).summary()
    assert done["success"] > 0.8 and done["success_any"] > 0.95, done

    def uniform(obs):
        return torch.randint(0, 5, obs.shape[:2]), None

    rand = compute_metrics(rollout_episodes(uniform, cfg, 200, seed=0)).summary()
    assert rand["success"] < 0.05 and done["agent_return"] > rand["agent_return"] + 15


@pytest.mark.parametrize("view", [(3, 2), (6, 5)])
def test_scripted_with_a_view_of_everyone_plays_as_with_the_full_view(view):
    """Nearest-first slots (and zero padding past the real count) change nothing when the view
    holds every landmark and agent: the same episodes, step for step."""
    full = SpreadConfig(n_agents=3)
    seen = SpreadConfig(n_agents=3, num_landmark_neighbors=view[0], num_agent_neighbors=view[1])
    played = []
    for cfg in (full, seen):
        policy = ReferenceTrainer(SpreadEnv(cfg, 1), ScriptedConfig(), seed=0).policy(greedy=True)
        played.append(rollout_episodes(policy, cfg, 40, seed=3))
    assert (played[0].actions == played[1].actions).all()


def test_scripted_plans_from_a_k_nearest_view_in_a_grown_world():
    cfg = SpreadConfig(
        n_agents=12, scale_world=True, num_landmark_neighbors=6, num_agent_neighbors=5
    )
    policy = ReferenceTrainer(SpreadEnv(cfg, 1), ScriptedConfig(horizon=2), seed=0).policy(True)
    done = compute_metrics(rollout_episodes(policy, cfg, 40, seed=0)).summary()
    assert done["coverage"] > 0.6, done  # random covers about 0.02 here


@pytest.mark.parametrize("landmarks", [5, 3])
def test_under_the_full_view_one_assignment_per_env_is_what_each_agent_solves(landmarks):
    cfg = SpreadConfig(n_agents=5, n_landmarks=landmarks)
    env = SpreadEnv(cfg, 64, seed=4, dtype="float64")
    _, _, land, others = parse_observation(env.observations(), landmarks)
    each = assigned_targets(land, others)
    once = assigned_targets(land, others, shared=True)
    torch.testing.assert_close(once, each)


def test_the_lookahead_in_chunks_of_envs_plans_the_same_actions(monkeypatch):
    from spreadlab.algos import references

    gen = torch.Generator().manual_seed(0)
    vel, target = torch.randn(7, 4, 2, generator=gen), torch.randn(7, 4, 2, generator=gen)
    others = torch.randn(7, 4, 3, 2, generator=gen)
    whole = references.lookahead_actions(vel, target, others, 0.5, 2)
    monkeypatch.setattr(references, "LOOKAHEAD_ELEMENTS", 4 * 25 * 3 * 2 * 3)  # 3 envs a chunk
    assert torch.equal(references.lookahead_actions(vel, target, others, 0.5, 2), whole)


def test_only_agents_within_reach_are_scored_for_collisions_and_the_plan_is_the_same(monkeypatch):
    from spreadlab.algos import references

    # Reach at rest over 2 steps: 0.1 x (0 + 5 x 0.1 x 1) = 0.05, so touching needs < 0.35.
    others = torch.tensor([[[[0.0, 0.36], [0.34, 0.0], [5.0, 5.0], [0.0, -0.2]]]])
    near = references.within_reach(torch.zeros(1, 1, 2), others, 2)
    assert near.tolist() == [[[False, True, False, True]]]
    # A crowd in a grown world (N = 24): planning against the neighbours in reach only gives
    # the actions that planning against all 23 others gives.
    env = SpreadEnv(SpreadConfig(n_agents=24, scale_world=True), 200, seed=3, dtype="float64")
    gen = torch.Generator().manual_seed(1)
    for _ in range(5):
        env.step(torch.randint(0, 5, (200, 24), generator=gen))
    vel, _, land, others = parse_observation(env.observations(), 24)
    target = assigned_targets(land, others, shared=True)
    near = references.within_reach(vel, others, 3)
    assert 0 < near.sum(-1).float().mean() < 5  # a few neighbours in reach, not 23
    pruned = references.lookahead_actions(vel, target, others, 0.5, 3)
    everyone = lambda vel, others, horizon: torch.ones(others.shape[:3], dtype=torch.bool)  # noqa: E731
    monkeypatch.setattr(references, "within_reach", everyone)
    assert torch.equal(references.lookahead_actions(vel, target, others, 0.5, 3), pruned)


def test_train_writes_an_ordinary_run_directory_for_a_reference(tmp_path, capsys):
    run = tmp_path / "scripted"
    args = ["train", "--run-dir", str(run), "algo=scripted", "algo.horizon=2",
            "train.final_eval_episodes=50", "log.progress=off"]  # fmt: skip
    assert main(args) == 0
    status = json.loads((run / "status.json").read_text())
    assert status["status"] == "finished" and status["env_steps"] == 0
    assert (run / "eval" / "final_greedy.npz").is_file()
    capsys.readouterr()
    assert main(["eval", str(run), "--episodes", "20", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 20 and summary["entropy"] == 0.0  # a deterministic policy
    assert main(["train", "--run-dir", str(tmp_path / "x"), "algo=scripted", "algo.horizon=9"]) == 2


def test_random_reference_and_other_algorithms_beside_a_preset(tmp_path, capsys):
    from spreadlab.config import resolve

    # preset=paper's IPPO keys do not leak into another algorithm; its env settings stay.
    cfg = resolve({}, ["preset=paper", "algo=random"])
    assert cfg.algo_name == "random" and cfg.env.backend == "pettingzoo"
    run = tmp_path / "random"
    args = ["train", "--run-dir", str(run), "algo=random", "train.final_eval_episodes=100",
            "log.progress=off"]  # fmt: skip
    assert main(args) == 0
    final = json.loads((run / "eval" / "final_greedy.json").read_text())
    assert final["success"] == 0.0 and -32 < final["agent_return"] < -22
    assert abs(final["entropy"] - 1.6094) < 1e-3  # uniform over 5 actions: ln 5
    # A reference run's policy settings are fixed on resume, like a network's shape.
    scripted = tmp_path / "scripted"
    assert main(["train", "--run-dir", str(scripted), "algo=scripted", "log.progress=off",
                 "train.final_eval_episodes=20"]) == 0  # fmt: skip
    capsys.readouterr()
    assert main(["train", "--resume", str(scripted), "algo.horizon=2"]) == 2
    assert "algo.horizon" in capsys.readouterr().err


def test_a_moving_landmark_is_intercepted_and_followed():
    """An agent on a landmark that moves at 0.5 along +x, with its speed: the intercepting plan
    keeps going (a kick adds 0.5 to the speed, so it coasts rather than overshoot); planned as if
    the landmark stood still, it brakes. Near a wall the landmark's reflection is foreseen: the
    plan brakes there."""
    moving = SpreadConfig(n_agents=1, landmark_speed=0.5, observe_landmark_velocity=True)
    env = SpreadEnv(moving, 1, dtype="float64")
    obs = env.set_state(
        torch.tensor([[[0.0, 0.0]]], dtype=torch.float64),
        torch.tensor([[[0.5, 0.0]]], dtype=torch.float64),
        torch.tensor([[[0.0, 0.0]]], dtype=torch.float64),
        landmark_vel=torch.tensor([[[0.5, 0.0]]], dtype=torch.float64),
    )
    intercept = ReferenceTrainer(env, ScriptedConfig(), seed=0).policy(greedy=True)
    still = SpreadConfig(n_agents=1)
    static = ReferenceTrainer(SpreadEnv(still, 1), ScriptedConfig(), seed=0).policy(greedy=True)
    assert intercept(obs)[0].item() == 0  # coast
    assert static(obs[..., : still.obs_dim])[0].item() == 1  # -x: brake toward a still target
    # At the wall (x = 1 - 0.02) the landmark bounces back this step: the plan does not chase
    # it into the wall.
    obs = env.set_state(
        torch.tensor([[[0.98, 0.0]]], dtype=torch.float64),
        torch.tensor([[[0.5, 0.0]]], dtype=torch.float64),
        torch.tensor([[[0.98, 0.0]]], dtype=torch.float64),
        landmark_vel=torch.tensor([[[0.5, 0.0]]], dtype=torch.float64),
    )
    assert intercept(obs)[0].item() == 1


def test_the_scripted_oracle_intercepts_moving_landmarks_far_better_than_it_chases_them():
    moving = SpreadConfig(n_agents=3, landmark_speed=0.5, observe_landmark_velocity=True)
    blind = SpreadConfig(n_agents=3, landmark_speed=0.5)
    scores = {}
    for name, cfg in (("intercept", moving), ("chase", blind)):
        policy = ReferenceTrainer(SpreadEnv(cfg, 1), ScriptedConfig(), seed=0).policy(True)
        scores[name] = compute_metrics(rollout_episodes(policy, cfg, 200, seed=0)).summary()
    assert scores["intercept"]["success"] > 0.65 > 0.1 > scores["chase"]["success"], scores
