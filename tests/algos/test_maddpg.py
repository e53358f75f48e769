"""MADDPG: the critic target by hand, the straight-through sample, and that it learns."""

from __future__ import annotations

import math

import pytest
import torch
from torch.nn.functional import one_hot

from spreadlab.algos.maddpg import (
    MADDPGAgents,
    MADDPGConfig,
    MADDPGTrainer,
    critic_targets,
    straight_through,
)
from spreadlab.common.replay import nstep_targets
from spreadlab.envs.spread import SpreadConfig, SpreadEnv

from .learning import train_and_score


def test_critic_target_uses_the_target_actors_greedy_joint_action():
    env_cfg = SpreadConfig(n_agents=3)
    torch.manual_seed(0)
    target = MADDPGAgents(env_cfg, MADDPGConfig(share_parameters=False, normalize_obs=False))
    next_obs = torch.randn(5, 3, env_cfg.obs_dim)
    ret = torch.randn(5, 3)
    discount = torch.tensor([0.9, 0.9, 0.81, 0.0, 0.9])
    y = critic_targets(target, next_obs, ret, discount)
    with torch.no_grad():
        for i in range(3):  # agent by agent, the way the paper writes it
            joint = torch.cat(
                [one_hot(target.actor(next_obs)[:, j].argmax(-1), 5).float() for j in range(3)], -1
            )
            x = torch.cat((next_obs.flatten(1), joint), -1)  # critic i: (s', a'_1, a'_2, a'_3)
            layers = target.critic.net
            h = x
            for layer in layers:  # critic i's own weights, layer by layer
                h = h @ layer.weight[i] + layer.bias[i, 0] if hasattr(layer, "weight") else layer(h)
            expected = ret[:, i] + discount * h.squeeze(-1)
            torch.testing.assert_close(y[:, i], expected)
    assert torch.equal(y[3], ret[3])  # a zero discount (an ended episode) is the reward alone


def test_straight_through_is_one_hot_forward_with_the_soft_gradient():
    logits = torch.randn(1000, 2, 5, requires_grad=True)
    gen = torch.Generator().manual_seed(0)
    hard = straight_through(logits, 1.0, gen)
    # Exactly one-hot up to the rounding of hard + soft - soft.
    torch.testing.assert_close(hard.detach(), one_hot(hard.detach().argmax(-1), 5).float())
    (grad,) = torch.autograd.grad((hard * torch.arange(5.0)).sum(), logits)
    assert grad.abs().sum() > 0  # a gradient reaches the logits through the sample
    # The samples follow softmax(logits) (Gumbel-max), checked on fixed logits.
    fixed = torch.tensor([2.0, 0.0, 0.0, -1.0, 1.0]).expand(20000, 5)
    freq = straight_through(fixed, 1.0, gen).mean(0)
    torch.testing.assert_close(freq, torch.softmax(fixed[0], -1), atol=0.015, rtol=0)


def test_the_actor_step_changes_only_the_actor_and_the_critic_step_only_the_critic():
    env_cfg = SpreadConfig(n_agents=2)
    cfg = MADDPGConfig(num_envs=8, learning_starts=8, batch_size=32)
    env = SpreadEnv(env_cfg, num_envs=8, seed=0, check_actions=False)
    trainer = MADDPGTrainer(env, cfg, 400, 0)
    trainer.collect(lambda obs: torch.randint(0, 5, obs.shape[:2]))
    agents, replay = trainer.agents, trainer.replay
    obs = agents.normalize(replay.obs[:, 0])
    taken = one_hot(replay.actions[:, 0], 5).float()

    def snapshot(module):
        return [p.detach().clone() for p in module.parameters()]

    def same(before, module):
        return [torch.equal(a, b) for a, b in zip(before, module.parameters(), strict=True)]

    actor, critic = snapshot(agents.actor), snapshot(agents.critic)
    trainer.critic_step(obs, taken, torch.zeros(obs.shape[:2]))
    assert all(same(actor, agents.actor)) and not any(same(critic, agents.critic))
    critic = snapshot(agents.critic)
    grads = [p.grad.clone() for p in agents.critic.parameters()]
    trainer.actor_step(obs, taken)
    assert not any(same(actor, agents.actor)) and all(same(critic, agents.critic))
    # The actor loss reached the critic's inputs, not its parameters: their gradients are the
    # critic step's, untouched.
    after = [p.grad for p in agents.critic.parameters()]
    assert all(torch.equal(a, b) for a, b in zip(grads, after, strict=True))


@pytest.mark.parametrize("bootstrap", [True, False])
def test_the_critic_targets_follow_bootstrap_truncation(bootstrap, monkeypatch):
    from spreadlab.algos import maddpg

    seen: list[bool] = []

    def recording(*args, **kwargs):
        seen.append(args[5])  # nstep_targets(rewards, terminated, step, n, gamma, bootstrap)
        return nstep_targets(*args, **kwargs)

    monkeypatch.setattr(maddpg, "nstep_targets", recording)
    cfg = MADDPGConfig(num_envs=8, learning_starts=8, batch_size=16,
                       bootstrap_truncation=bootstrap)  # fmt: skip
    env = SpreadEnv(SpreadConfig(n_agents=2), num_envs=8, seed=0, check_actions=False)
    trainer = MADDPGTrainer(env, cfg, 400, 0)
    trainer.collect(lambda obs: torch.randint(0, 5, obs.shape[:2]))
    trainer.update()
    assert seen == [bootstrap]


def test_maddpg_beats_random():
    env_cfg = SpreadConfig(n_agents=1)
    cfg = MADDPGConfig(num_envs=32, learning_starts=64)
    env = SpreadEnv(env_cfg, num_envs=cfg.num_envs, seed=0, check_actions=False)
    trainer = MADDPGTrainer(env, cfg, 100_000, 0)
    learned, rand, _ = train_and_score(trainer, env_cfg)
    # Measured at this budget (seed 0): -4.9 against -15.3, success 0.57.
    assert learned["agent_return"] > rand["agent_return"] + 5.0, (learned, rand)
    assert learned["success"] > 0.2
    assert 0.0 < learned["entropy"] <= math.log(5)  # a policy: its entropy is scored
