"""The episode replay and n-step targets, against values worked out by hand."""

from __future__ import annotations

import pytest
import torch

from spreadlab.common.replay import EpisodeReplay, ReplayAgents, ReplayConfig, nstep_targets
from spreadlab.envs.spread import SpreadConfig


def test_nstep_targets_bootstrap_from_the_final_observation_at_truncation():
    # One episode of T = 4 steps (ends by truncation), rewards 1, 2, 3, 4; n = 3, gamma 0.5.
    rewards = torch.tensor([[1.0, 2.0, 3.0, 4.0]]).repeat(4, 1)  # the same episode, 4 starts
    terminated = torch.zeros(4, 4, dtype=torch.bool)
    step = torch.tensor([0, 1, 2, 3])
    ret, boot, discount = nstep_targets(rewards, terminated, step, 3, 0.5)
    # t=0: 1 + 0.5*2 + 0.25*3 = 2.75, bootstrap from s_3 with 0.125
    # t=1: 2 + 0.5*3 + 0.25*4 = 4.5, from s_4 (the final observation) with 0.125
    # t=2: 3 + 0.5*4 = 5, from s_4 with 0.25 (the window is cut by the time limit)
    # t=3: 4, from s_4 with 0.5
    assert ret.tolist() == pytest.approx([2.75, 4.5, 5.0, 4.0])
    assert boot.tolist() == [3, 4, 4, 4]
    assert discount.tolist() == pytest.approx([0.125, 0.125, 0.25, 0.5])


def test_without_bootstrapping_at_the_time_limit_the_last_windows_end_there():
    # The same episode as above (T = 4, rewards 1..4, n = 3, gamma 0.5), the time limit an end.
    rewards = torch.tensor([[1.0, 2.0, 3.0, 4.0]]).repeat(4, 1)
    terminated = torch.zeros(4, 4, dtype=torch.bool)
    ret, _, discount = nstep_targets(rewards, terminated, torch.arange(4), 3, 0.5, False)
    assert ret.tolist() == pytest.approx([2.75, 4.5, 5.0, 4.0])  # the same sums
    # t=0's window ends at s_3, inside the episode: bootstrapped as before. t=1 reaches s_4 = T
    # exactly, t=2 and t=3 are cut by it: no bootstrap.
    assert discount.tolist() == pytest.approx([0.125, 0.0, 0.0, 0.0])


def test_a_termination_inside_the_window_stops_the_sum_and_the_bootstrap():
    rewards = torch.tensor([[1.0, 2.0, 3.0, 4.0]])
    terminated = torch.tensor([[False, True, False, False]])  # ends after step 1
    ret, _, discount = nstep_targets(rewards, terminated, torch.tensor([0]), 3, 0.5)
    assert ret.item() == pytest.approx(1 + 0.5 * 2)  # the 3 after the end is not summed
    assert discount.item() == 0.0


def test_per_agent_rewards_keep_their_agent_axis():
    rewards = torch.tensor([[[1.0, 10.0], [2.0, 20.0]]])  # [B=1, T=2, N=2]
    terminated = torch.zeros(1, 2, dtype=torch.bool)
    ret, boot, discount = nstep_targets(rewards, terminated, torch.tensor([0]), 1, 0.9)
    assert ret.tolist() == [[1.0, 10.0]] and boot.tolist() == [1]
    assert discount.item() == pytest.approx(0.9)


def fill(replay: EpisodeReplay, count: int, start: float) -> None:
    e, t, n, d = count, replay.t_len, replay.obs.shape[2], replay.obs.shape[3]
    value = start + torch.arange(count, dtype=torch.float32).view(e, 1, 1, 1)
    replay.add(
        value.expand(e, t + 1, n, d),
        torch.zeros(e, t, n, dtype=torch.int64),
        value[:, :, :, 0].expand(e, t, n),
        torch.zeros(e, t, dtype=torch.bool),
    )


def test_the_ring_overwrites_the_oldest_episodes():
    replay = EpisodeReplay(3, t_len=2, n_agents=1, obs_dim=1, device=torch.device("cpu"))
    fill(replay, 2, 0.0)  # episodes 0, 1
    fill(replay, 2, 10.0)  # 10 overwrites nothing, 11 overwrites episode 0
    assert replay.size == 3
    assert sorted(replay.obs[:, 0, 0, 0].tolist()) == [1.0, 10.0, 11.0]
    episode, step = replay.sample(500, torch.Generator().manual_seed(0))
    assert set(episode.tolist()) == {0, 1, 2} and set(step.tolist()) == {0, 1}


def test_state_dict_round_trips_the_filled_part():
    replay = EpisodeReplay(5, t_len=2, n_agents=2, obs_dim=3, device=torch.device("cpu"))
    fill(replay, 3, 1.0)
    state = replay.state_dict()
    assert state["obs"].shape[0] == 3
    other = EpisodeReplay(5, t_len=2, n_agents=2, obs_dim=3, device=torch.device("cpu"))
    other.load_state_dict(state)
    assert torch.equal(other.obs, replay.obs) and other.cursor == replay.cursor
    wrong = EpisodeReplay(5, t_len=2, n_agents=3, obs_dim=3, device=torch.device("cpu"))
    with pytest.raises(ValueError, match="does not fit"):
        wrong.load_state_dict(state)


def test_rewards_are_standardised_over_every_agent_together_and_never_clipped():
    env_cfg = SpreadConfig(n_agents=2)
    agents = ReplayAgents(env_cfg, ReplayConfig())
    rewards = torch.tensor([[[-1.0, -3.0], [-2.0, -2.0]]])  # [E=1, T=2, N=2]: mean -2, std 0.71
    assert torch.equal(agents.scale_rewards(rewards), rewards)  # no statistics yet: 0 and 1
    agents.update_reward_norm(rewards)
    scaled = agents.scale_rewards(rewards)
    expected = (rewards + 2.0) / 0.5**0.5  # one mean and std for both agents
    torch.testing.assert_close(scaled, expected)
    # A reward far from the others stays as far (observations are clipped at 10 std, rewards not).
    assert agents.scale_rewards(torch.tensor([-100.0])).item() < -100
    # Scaled only: divided by the same std, not shifted (every reward keeps its sign).
    scaled_only = ReplayAgents(env_cfg, ReplayConfig(center_rewards=False))
    scaled_only.update_reward_norm(rewards)
    torch.testing.assert_close(scaled_only.scale_rewards(rewards), rewards / 0.5**0.5)
    plain = ReplayAgents(env_cfg, ReplayConfig(normalize_rewards=False))
    plain.update_reward_norm(rewards)
    assert plain.reward_norm is None and plain.scale_rewards(rewards) is rewards
