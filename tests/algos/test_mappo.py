"""MAPPO: its defaults are MAPPO's, value normalization works as written, and it learns."""

from __future__ import annotations

import pytest
import torch

from spreadlab.algos.ippo import IPPOAgent, IPPOTrainer
from spreadlab.algos.mappo import MAPPOConfig
from spreadlab.common.nets import ValueNorm
from spreadlab.config import ConfigError, resolve
from spreadlab.envs.spread import SpreadConfig, SpreadEnv

from .learning import train_and_score


def test_mappo_defaults_and_what_it_refuses():
    cfg = resolve({}, ["algo=mappo"]).algo
    assert isinstance(cfg, MAPPOConfig)
    assert cfg.share_parameters and cfg.centralized_critic and cfg.value_norm
    with pytest.raises(ConfigError, match=r"algo\.centralized_critic must be true for mappo"):
        resolve({}, ["algo=mappo", "algo.centralized_critic=false"])


def test_value_norm_is_a_debiased_running_standardisation():
    norm = ValueNorm(beta=0.9)
    x = torch.tensor([-30.0, -10.0, -20.0])
    assert torch.equal(norm.normalize(x), x)  # no statistics yet: identity
    norm.update(x)
    mean, std = norm.stats()  # one update, debiased: exactly the batch's mean and std
    assert mean.item() == pytest.approx(-20.0) and std.item() == pytest.approx((200 / 3) ** 0.5)
    torch.testing.assert_close(norm.denormalize(norm.normalize(x)), x)
    norm.update(x + 100)  # the statistics follow the returns as they move
    assert norm.stats()[0].item() > -20.0 + 50


def test_the_value_loss_is_in_standardised_units_and_values_in_return_units():
    env_cfg = SpreadConfig(n_agents=3)
    agent = IPPOAgent(env_cfg, MAPPOConfig(normalize_obs=False))
    agent.value_norm.update(torch.tensor([-40.0, -20.0]))
    obs = torch.randn(4, 3, env_cfg.obs_dim)
    raw = agent.critic_output(obs)
    torch.testing.assert_close(agent.value(obs), raw * 10.0 - 30.0)
    torch.testing.assert_close(agent.value_target(torch.tensor(-20.0)), torch.tensor(1.0))


def test_mappo_beats_random_on_a_small_task():
    env_cfg = SpreadConfig(n_agents=1)
    cfg = MAPPOConfig(num_envs=64, epochs=4, minibatches=2, lr=3e-3)
    env = SpreadEnv(env_cfg, num_envs=cfg.num_envs, seed=0, check_actions=False)
    trainer = IPPOTrainer(env, cfg, env_steps=64 * 25 * 60, seed=0)
    learned, rand, _ = train_and_score(trainer, env_cfg)
    # Measured at this budget (seed 0): -4.2 against -15.0, success 1.00.
    assert learned["agent_return"] > rand["agent_return"] + 5.0, (learned, rand)
    assert learned["success"] > 0.5
