"""The scenarios past simple_spread (envs/scenarios.py): hand-computed steps, invariants, exact
checkpoints, and what the evaluation makes of them. Heterogeneous agents are also checked against
mpe2 itself (test_parity.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from spreadlab.envs import make_env
from spreadlab.envs.scenarios import agent_profile, serve
from spreadlab.envs.spread import SpreadConfig, SpreadEnv
from spreadlab.eval.metrics import compute_metrics
from spreadlab.eval.rollout import rollout_episodes

FAR = torch.tensor([[[-0.9, -0.9], [0.9, 0.9], [-0.9, 0.9]]], dtype=torch.float64)
"""Three agents far apart (no contact force), for one env."""


def env_with(num_envs: int = 1, seed: int = 0, **options) -> SpreadEnv:
    return SpreadEnv(SpreadConfig(n_agents=3, **options), num_envs, seed=seed, dtype="float64")


def random_actions(generator: torch.Generator, num_envs: int, n: int = 3) -> torch.Tensor:
    return torch.randint(0, 5, (num_envs, n), generator=generator)


def test_agent_profile_spreads_evenly_from_the_first_agent_to_the_last():
    assert agent_profile(3, 5.0, 0.5) == [2.5, 5.0, 7.5]
    assert agent_profile(5, 1.0, 0.2) == pytest.approx([0.8, 0.9, 1.0, 1.1, 1.2])
    assert agent_profile(1, 5.0, 0.5) == [5.0] and agent_profile(2, 2.0, 0.0) == [2.0, 2.0]


def test_each_agent_accelerates_with_its_own_accel():
    env = env_with(accel_spread=0.5)
    env.set_state(FAR, torch.zeros(1, 3, 2), torch.zeros(1, 3, 2))
    env.step(torch.tensor([[2, 2, 2]]))  # +x for all, from rest
    # velocity = accel * dt: accels 2.5, 5, 7.5 (the position moved with the old, zero velocity)
    assert env.state.agent_vel[0, :, 0].tolist() == pytest.approx([0.25, 0.5, 0.75])
    assert torch.equal(env.state.agent_pos, FAR)


def test_top_speeds_cap_each_agent_and_bind():
    env = env_with(num_envs=64, max_speed=0.6, speed_spread=0.5)
    g = torch.Generator().manual_seed(0)
    fastest = torch.zeros(3, dtype=torch.float64)
    for _ in range(50):
        env.step(torch.full((64, 3), 2) if _ < 10 else random_actions(g, 64))
        fastest = torch.maximum(fastest, env.state.agent_vel.norm(dim=-1).amax(dim=0))
    caps = torch.tensor([0.3, 0.6, 0.9], dtype=torch.float64)
    assert (fastest <= caps + 1e-12).all()
    assert (fastest > caps - 1e-9).all()  # under full thrust (top speed 2) each cap is reached


def test_moving_landmarks_drift_and_bounce_off_the_walls():
    env = env_with(landmark_speed=1.0)
    landmarks = torch.tensor([[[0.95, 0.0], [0.0, 0.0], [-0.5, -0.98]]], dtype=torch.float64)
    velocity = torch.tensor([[[1.0, 0.0], [0.6, 0.8], [0.0, -1.0]]], dtype=torch.float64)
    env.set_state(FAR, torch.zeros(1, 3, 2), landmarks, landmark_vel=velocity)
    obs, *_ = env.step(torch.zeros(1, 3, dtype=torch.int64))
    moved = env.state.landmark_pos[0]
    # x: 0.95 + 0.1 = 1.05 reflects to 0.95 heading -x; y: -0.98 - 0.1 reflects to -0.92.
    close = torch.testing.assert_close
    close(moved, torch.tensor([[0.95, 0.0], [0.06, 0.08], [-0.5, -0.92]], dtype=torch.float64))
    close(env.landmark_vel[0], torch.tensor([[-1.0, 0.0], [0.6, 0.8], [0.0, 1.0]]).double())
    # Agents see (and the reward uses) the landmarks where they are now.
    assert obs[0, 0, 4:6].tolist() == pytest.approx((moved[0] - FAR[0, 0]).tolist())


def test_moving_landmarks_keep_their_speed_and_stay_in_the_arena():
    env = env_with(num_envs=256, landmark_speed=10.0)  # the fastest allowed: 1 unit per step
    speed = env.landmark_vel.norm(dim=-1)
    assert torch.allclose(speed, torch.full_like(speed, 10.0))
    start = env.state.landmark_pos.clone()
    for _ in range(24):
        env.step(torch.zeros(256, 3, dtype=torch.int64))
        assert env.state.landmark_pos.abs().max() <= 1.0
    assert not torch.allclose(env.state.landmark_pos, start)
    headings = torch.atan2(env.landmark_vel[..., 1], env.landmark_vel[..., 0])
    assert headings.std() > 1.0  # random headings, not one direction


def test_moving_landmarks_bounce_off_the_walls_of_a_grown_world():
    env = env_with(num_envs=256, landmark_speed=10.0, world_size=2.0)
    for _ in range(24):
        env.step(torch.zeros(256, 3, dtype=torch.int64))
        assert env.state.landmark_pos.abs().max() <= 2.0
    assert env.state.landmark_pos.abs().max() > 1.5  # not held to mpe2's [-1, 1]^2
    with pytest.raises(ValueError, match=r"inside \[-2, 2\]\^2"):
        env.set_state(FAR.expand(256, 3, 2), torch.zeros(256, 3, 2), torch.full((256, 3, 2), 2.5))


def test_deliveries_respawn_inside_a_grown_world():
    env = env_with(num_envs=512, delivery_hold=1, world_size=3.0)
    landmarks = torch.zeros(512, 3, 2)  # every landmark under agent 0: served at once
    env.set_state(torch.zeros(512, 3, 2), torch.zeros(512, 3, 2), landmarks)
    env.step(torch.zeros(512, 3, dtype=torch.int64))
    respawned = env.state.landmark_pos
    assert respawned.abs().max() <= 3.0 and respawned.abs().max() > 2.5


def test_a_landmark_held_for_h_steps_is_delivered_paid_and_respawned():
    cfg = {"delivery_hold": 3, "delivery_reward": 2.0, "max_cycles": 10}
    env, plain = env_with(**cfg), env_with(max_cycles=10)
    landmarks = FAR.clone()
    landmarks[0, 1:] = torch.tensor([[0.5, 0.5], [0.0, 0.0]])  # agent 0 sits on landmark 0
    rewards = []
    for e in (env, plain):
        e.set_state(FAR, torch.zeros(1, 3, 2), landmarks)
    still = torch.zeros(1, 3, dtype=torch.int64)
    for step in range(3):
        obs, reward, _, _, info = env.step(still)
        _, plain_reward, *_ = plain.step(still)
        rewards.append((reward - plain_reward)[0].tolist())
        assert info["deliveries"].item() == (1 if step == 2 else 0)
    assert rewards == [[0.0] * 3, [0.0] * 3, [2.0] * 3]  # paid to every agent, on the third step
    respawned = env.state.landmark_pos[0, 0]
    assert not torch.allclose(respawned, FAR[0, 0]) and respawned.abs().max() <= 1.0
    assert obs[0, 0, 4:6].tolist() == pytest.approx((respawned - FAR[0, 0]).tolist())
    assert info["delivery_steps"].item() == 3  # spawned at the start, served after 3 steps
    for _ in range(7):  # the episode ends: its totals are reported, then cleared
        _, _, _, truncated, info = env.step(still)
    assert truncated.item() and info["deliveries"].item() >= 1
    assert env.step(still)[4]["deliveries"].item() == 0


def test_a_hold_is_counted_in_steps_in_a_row():
    # Two landmarks in one env; agent distances [N=1, L=2, E=1] over four steps.
    hold = torch.zeros(2, 1, dtype=torch.int64)
    served = []
    for near in ([0.05, 0.0], [0.05, 0.2], [0.05, 0.0], [0.2, 0.0]):
        dist = torch.tensor(near, dtype=torch.float64).view(1, 2, 1)
        hold, now = serve(dist, hold, hold_steps=3)
        served.append(now[:, 0].tolist())
    # Landmark 0 is held three steps in a row: served on the third, its count back at 0.
    # Landmark 1 is held, left, then held twice: never three in a row.
    assert served == [[False, False], [False, False], [True, False], [False, False]]
    assert hold[:, 0].tolist() == [0, 2]


def test_observation_noise_has_the_set_size_and_leaves_the_world_alone():
    noisy, clean = env_with(num_envs=2048, obs_noise=0.2), env_with(num_envs=2048)
    g = torch.Generator().manual_seed(1)
    for _ in range(3):
        actions = random_actions(g, 2048)
        obs, *_ = noisy.step(actions)
        clean_obs, *_ = clean.step(actions)
        assert torch.equal(noisy.state.agent_pos, clean.state.agent_pos)  # same physics
        error = obs - clean_obs
        observed = 4 + 2 * 3 + 2 * 2  # vel, pos, landmarks, other agents; comm stays zero
        assert error[..., :observed].std().item() == pytest.approx(0.2, rel=0.02)
        assert error[..., observed:].abs().max().item() == 0.0
    again = env_with(num_envs=2048, obs_noise=0.2)  # the noise is seeded like the rest
    g = torch.Generator().manual_seed(1)
    for _ in range(3):
        repeat, *_ = again.step(random_actions(g, 2048))
    assert torch.equal(repeat, obs)


@pytest.mark.parametrize("continuous", [False, True])
def test_a_delay_of_d_steps_applies_each_action_d_steps_later(continuous):
    delayed = env_with(num_envs=8, action_delay=2, continuous_actions=continuous)
    prompt = env_with(num_envs=8, continuous_actions=continuous)
    g = torch.Generator().manual_seed(2)
    shape = (8, 3, 5) if continuous else (8, 3)
    chosen = [
        torch.rand(shape, generator=g) if continuous else random_actions(g, 8) for _ in range(6)
    ]
    noop = torch.zeros(shape) if continuous else torch.zeros(shape, dtype=torch.int64)
    for t in range(6):
        delayed.step(chosen[t])
        prompt.step(chosen[t - 2] if t >= 2 else noop)
        assert torch.equal(delayed.state.agent_pos, prompt.state.agent_pos)


def test_every_scenario_checkpoints_and_resumes_exactly():
    cfg = SpreadConfig(n_agents=3, max_cycles=7, landmark_speed=0.8, delivery_hold=2,
                       obs_noise=0.05, action_delay=1, accel_spread=0.3, max_speed=1.5)  # fmt: skip
    g = torch.Generator().manual_seed(3)
    env = SpreadEnv(cfg, num_envs=16, seed=4)
    env.set_state(*(t.clone() for t in env.state[:3]), steps=torch.arange(16) % 7)  # staggered ends
    for _ in range(5):
        env.step(torch.randint(0, 5, (16, 3), generator=g))
    saved, actions = env.state_dict(), [torch.randint(0, 5, (16, 3), generator=g) for _ in range(9)]
    first = [env.step(a) for a in actions]
    other = SpreadEnv(cfg, num_envs=16, seed=99)
    other.load_state_dict(saved)
    for a, (obs, reward, _, truncated, info) in zip(actions, first, strict=True):
        obs2, reward2, _, truncated2, info2 = other.step(a)
        assert torch.equal(obs, obs2) and torch.equal(reward, reward2)
        assert torch.equal(truncated, truncated2)
        assert torch.equal(info["deliveries"], info2["deliveries"])
    wrong = SpreadEnv(SpreadConfig(n_agents=3, action_delay=2), num_envs=16)
    with pytest.raises(ValueError, match="action_queue"):
        wrong.load_state_dict(saved)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"landmark_speed": -1.0}, "landmark_speed must be >= 0"),
        ({"landmark_speed": 11.0}, "landmark_speed must be <= 10"),
        ({"delivery_hold": 0}, "delivery_hold must be >= 1"),
        ({"obs_noise": math.nan}, "obs_noise must be a finite number"),
        ({"action_delay": -1}, "action_delay must be >= 0"),
        ({"accel_spread": 1.0}, "accel_spread must be < 1"),
        ({"max_speed": 0.0}, "max_speed must be > 0"),
        ({"speed_spread": 0.5}, "speed_spread spreads max_speed"),
        ({"landmark_speed": 5.0, "world_size": 0.2}, "landmark_speed must be <= 4"),
    ],
)
def test_bad_scenario_settings_are_clear_errors(options, message):
    with pytest.raises(ValueError, match=message):
        SpreadConfig(**options)


def test_the_reference_backend_refuses_what_mpe2_cannot_do():
    with pytest.raises(ValueError, match="landmark_speed: mpe2 has no such scenario"):
        make_env(SpreadConfig(landmark_speed=0.5), backend="pettingzoo")
    env = make_env(SpreadConfig(accel_spread=0.5, max_speed=1.0), backend="pettingzoo")
    accels = [a.accel for a in env.envs[0].unwrapped.world.agents]
    assert accels == [2.5, 5.0, 7.5]


def test_evaluation_scores_moving_landmarks_where_they_are_and_counts_deliveries():
    cfg = SpreadConfig(n_agents=3, landmark_speed=0.5, delivery_hold=3)

    def stay(obs):  # agents that never move: deliveries only where one spawned under an agent
        return torch.zeros(obs.shape[:2], dtype=torch.int64), None

    episodes = rollout_episodes(stay, cfg, 200, seed=0)
    assert episodes.landmark_pos.shape == (200, 25, 3, 2)
    assert not np.allclose(episodes.landmark_pos[:, 0], episodes.landmark_pos[:, -1])
    summary = compute_metrics(episodes).summary()
    assert summary["deliveries"] == pytest.approx(episodes.deliveries.mean())
    # Moving landmarks pass under the still agents now and then; each delivery takes >= 3 steps.
    assert summary["deliveries"] > 0 and summary["time_per_delivery"] >= 3
    # An oracle that sits on drifting landmarks is not possible here, but coverage must use the
    # landmarks of each step: put the final landmarks under the agents and success follows.
    pinned = episodes.landmark_pos.copy()
    pinned[:, -1] = episodes.agent_pos[:, -1]
    moved = type(episodes)(episodes.agent_pos, pinned, episodes.rewards, episodes.actions)
    assert compute_metrics(moved).success.all()


def test_set_state_checks_moving_landmarks_before_changing_anything():
    env = env_with(landmark_speed=1.0)
    before = env.state_dict()
    inside = torch.zeros(1, 3, 2, dtype=torch.float64)
    for landmarks, velocity, message in (
        (inside, torch.full((1, 3, 2), 8.0), "at most 10 long"),  # 11.3 units/s
        (inside, torch.full((1, 2, 2), 1.0), "must have shape"),
        (inside, torch.full((1, 3, 2), math.nan), "must be finite"),
        (torch.full((1, 3, 2), 1.5), None, "inside"),
    ):
        with pytest.raises(ValueError, match=message):
            env.set_state(FAR, torch.zeros(1, 3, 2), landmarks, landmark_vel=velocity)
        after = env.state_dict()
        assert all(torch.equal(before[k], after[k]) for k in ("agent_pos", "landmark_vel"))
    with pytest.raises(ValueError, match="needs moving landmarks"):
        env_with().set_state(FAR, torch.zeros(1, 3, 2), inside, landmark_vel=inside)
    velocity = torch.ones(1, 3, 2, dtype=torch.float64)
    env.set_state(FAR, torch.zeros(1, 3, 2), inside, landmark_vel=velocity)
    velocity += 1.0  # the env took a copy
    assert env.landmark_vel.max().item() == 1.0


def test_observed_landmark_velocities_follow_the_landmarks_they_belong_to():
    landmarks = torch.tensor([[[0.5, 0.0], [-0.8, 0.1], [0.0, 0.7]]], dtype=torch.float64)
    velocity = torch.tensor([[[0.5, 0.0], [0.0, -0.5], [0.3, 0.4]]], dtype=torch.float64)
    agents = torch.tensor([[[0.4, 0.0], [-0.9, 0.0], [0.0, 0.9]]], dtype=torch.float64)
    full = env_with(landmark_speed=0.5, observe_landmark_velocity=True)
    plain = env_with(landmark_speed=0.5)
    assert full.obs_dim == plain.obs_dim + 6
    obs = full.set_state(agents, torch.zeros(1, 3, 2), landmarks, landmark_vel=velocity)
    # mpe2's layout first, then every landmark's velocity in index order, for every agent.
    same = plain.set_state(agents, torch.zeros(1, 3, 2), landmarks, landmark_vel=velocity)
    assert torch.equal(obs[..., : plain.obs_dim], same)
    assert torch.equal(obs[0, :, plain.obs_dim :], velocity.reshape(1, 6).expand(3, 6))
    # A 1-nearest view holds its landmark's velocity: agent 0 sees landmark 0, 1 sees 1, 2 sees 2.
    near = env_with(landmark_speed=0.5, observe_landmark_velocity=True, num_landmark_neighbors=1)
    obs = near.set_state(agents, torch.zeros(1, 3, 2), landmarks, landmark_vel=velocity)
    torch.testing.assert_close(obs[0, :, 4:6], landmarks[0] - agents[0])
    assert torch.equal(obs[0, :, -2:], velocity[0])
    # After a step (a bounce included) the observation holds the new velocities.
    obs, *_ = full.step(torch.zeros(1, 3, dtype=torch.int64))
    assert torch.equal(obs[0, 0, plain.obs_dim :], full.landmark_vel[0].reshape(6))


def test_observing_landmark_velocities_needs_moving_landmarks():
    with pytest.raises(ValueError, match="needs moving landmarks"):
        SpreadConfig(observe_landmark_velocity=True)
    with pytest.raises(ValueError, match="true or false"):
        SpreadConfig(landmark_speed=0.5, observe_landmark_velocity="yes")
