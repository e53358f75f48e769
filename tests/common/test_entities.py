"""Entity networks (``common/entities.py``): blind to the entities' order, equivariant in the
agents, one set of weights for any N, padding masked, observation scales that fit every N."""

from __future__ import annotations

import pytest
import torch

from spreadlab.algos.ippo import IPPOAgent, IPPOConfig
from spreadlab.common.entities import EntityCritic, EntityLayout, EntityNorm
from spreadlab.envs.spread import SpreadConfig, SpreadEnv

ATTENTION = IPPOConfig(net="attention", agent_ids=False, token_dim=8, attention_heads=2)


def agent_for(env_cfg: SpreadConfig, seed: int = 0, cfg: IPPOConfig = ATTENTION) -> IPPOAgent:
    torch.manual_seed(seed)
    return IPPOAgent(env_cfg, cfg)


def world(env_cfg: SpreadConfig, num_envs: int = 8, seed: int = 0) -> SpreadEnv:
    env = SpreadEnv(env_cfg, num_envs=num_envs, seed=seed, dtype="float64")
    for _ in range(3):  # agents moving, so velocities are not all zero
        env.step(torch.randint(0, 5, (num_envs, env_cfg.n_agents)))
    return env


def permuted_observations(env_cfg: SpreadConfig, perm_agents, perm_landmarks, seed=0):
    """Observations of a world and of the same world with its agents and landmarks renumbered
    (the env lists entities in index order under a full view, so every slot moves)."""
    env = world(env_cfg, seed=seed)
    pos, vel, landmarks = (t.clone() for t in env.state[:3])
    obs = env.set_state(pos, vel, landmarks).clone()
    moved = env.set_state(pos[:, perm_agents], vel[:, perm_agents], landmarks[:, perm_landmarks])
    return obs.float(), moved.float()


def test_the_actor_is_blind_to_the_order_of_landmarks_and_other_agents():
    env_cfg = SpreadConfig(n_agents=5)
    agent = agent_for(env_cfg)
    landmarks = torch.tensor([3, 0, 4, 1, 2])
    obs, moved = permuted_observations(env_cfg, torch.arange(5), landmarks)
    assert not torch.allclose(obs, moved)  # the slots did move
    torch.testing.assert_close(agent.logits(moved), agent.logits(obs), atol=1e-5, rtol=1e-5)
    # Renumbering the agents reorders every agent's other-agent slots too: each agent's
    # logits follow it to its new index.
    agents = torch.tensor([2, 4, 0, 1, 3])
    obs, moved = permuted_observations(env_cfg, agents, torch.arange(5))
    torch.testing.assert_close(agent.logits(moved), agent.logits(obs)[:, agents], atol=1e-5,
                               rtol=1e-5)  # fmt: skip


@pytest.mark.parametrize("view", [{}, {"num_agent_neighbors": 3, "num_landmark_neighbors": 3}])
def test_the_centralised_critic_is_equivariant_in_the_agents(view):
    env_cfg = SpreadConfig(n_agents=6, **view)
    agent = agent_for(env_cfg)
    agents = torch.tensor([5, 3, 0, 1, 4, 2])
    obs, moved = permuted_observations(env_cfg, agents, torch.tensor([1, 0, 2, 5, 4, 3]))
    values = agent.critic_output(obs)
    assert values.shape == (8, 6)
    torch.testing.assert_close(agent.critic_output(moved), values[:, agents], atol=1e-5,
                               rtol=1e-5)  # fmt: skip
    assert not torch.allclose(values[:, 0], values[:, 1])  # the agents' values differ


def test_one_set_of_weights_runs_at_3_and_at_50_agents():
    small = agent_for(SpreadConfig(n_agents=3))
    large_cfg = SpreadConfig(n_agents=50, scale_world=True, num_agent_neighbors=6,
                             num_landmark_neighbors=6)  # fmt: skip
    large = agent_for(large_cfg, seed=1)
    large.load_state_dict(small.state_dict())  # strict: every weight fits, nothing is left over
    obs = world(large_cfg, num_envs=4).observations().float()
    logits, values = large.logits(obs), large.critic_output(obs)
    assert logits.shape == (4, 50, 5) and values.shape == (4, 50)
    assert torch.isfinite(logits).all() and torch.isfinite(values).all()
    # And the full view at 50: the same weights again.
    full = agent_for(SpreadConfig(n_agents=50), seed=2)
    full.load_state_dict(small.state_dict())
    obs = world(SpreadConfig(n_agents=50), 2).observations().float()
    assert full.logits(obs).shape == (2, 50, 5)


def test_padding_slots_are_masked_out():
    """A view of k = 4 with one other agent and two landmarks pads 3 agent and 2 landmark slots
    with zeros; whatever they hold, nothing changes."""
    env_cfg = SpreadConfig(n_agents=2, num_agent_neighbors=4, num_landmark_neighbors=4)
    layout = EntityLayout.of(env_cfg)
    assert (layout.landmarks, layout.real_landmarks, layout.agents, layout.real_agents) == (
        4, 2, 4, 1,
    )  # fmt: skip
    agent = agent_for(env_cfg)
    obs = world(env_cfg).observations().float()
    junk = obs.clone()
    junk[..., 8:12] = torch.randn_like(junk[..., 8:12])  # landmark slots 3 and 4
    junk[..., 14:20] = torch.randn_like(junk[..., 14:20])  # agent slots 2, 3 and 4
    torch.testing.assert_close(agent.logits(junk), agent.logits(obs))


def test_the_critics_k_nearest_attention_is_the_full_one_masked_to_the_k_nearest():
    env_cfg = SpreadConfig(n_agents=7, num_agent_neighbors=2, num_landmark_neighbors=2)
    layout = EntityLayout.of(env_cfg)
    torch.manual_seed(0)
    critic = EntityCritic(layout, 8, 2, 16, 2, "tanh")
    obs = world(env_cfg).observations().float()
    values = critic(obs)
    # The same computation over all agents, with everyone outside i's 3 nearest (itself and
    # its 2 nearest) masked out of i's attention.
    pos = obs[..., 2:4]
    h = torch.tanh(critic.embed(critic.encoder(obs)))
    q, k = critic.query(h), critic.key(torch.cat((h, pos), dim=-1))
    v = critic.value(h) + critic.value_position(pos)
    scores = q @ k.transpose(-1, -2) / critic.KEY_DIM**0.5
    near = torch.cdist(pos, pos).topk(3, dim=-1, largest=False).indices
    mask = torch.zeros_like(scores, dtype=torch.bool).scatter_(-1, near, True)
    pooled = scores.masked_fill(~mask, -torch.inf).softmax(-1) @ v - critic.value_position(pos)
    expected = critic.head(torch.cat((h, pooled), dim=-1)).squeeze(-1)
    torch.testing.assert_close(values, expected, atol=1e-5, rtol=1e-5)


def test_observation_scales_are_three_numbers_that_keep_the_geometry():
    env_cfg = SpreadConfig(n_agents=4)
    norm = EntityNorm(EntityLayout.of(env_cfg))
    obs = world(env_cfg, num_envs=64).observations().float()
    norm.update(obs)
    offsets = obs[..., 4:18]  # 4 landmarks and 3 other agents, x and y
    expected = offsets.double().pow(2).mean().sqrt()
    assert norm.mean_sq.shape == (3,)
    torch.testing.assert_close(norm.mean_sq[2].sqrt(), expected)
    scaled = norm(obs)
    # Every offset is divided by the same number: distances keep their ratios.
    torch.testing.assert_close(scaled[..., 4:18] * expected.float(), offsets, atol=1e-5, rtol=1e-4)
    assert (scaled[..., 18:] == 0).all()  # the silent comm stays zero
    # The statistics fit an agent of any N.
    EntityNorm(EntityLayout.of(SpreadConfig(n_agents=30))).load_state_dict(norm.state_dict())


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"net": "transformer"}, "net must be one of mlp, attention"),
        ({"net": "attention"}, "set agent_ids=false"),
        ({"net": "attention", "agent_ids": False, "share_parameters": False}, "share_parameters"),
        ({"net": "attention", "agent_ids": False, "critic_heads": True}, "critic_heads is for"),
        ({"net": "attention", "agent_ids": False, "token_dim": 0}, "token_dim must be >= 1"),
    ],
)
def test_bad_network_settings_are_clear_errors(settings, message):
    with pytest.raises(ValueError, match=message):
        IPPOConfig(**settings)


def test_the_attention_network_refuses_observed_landmark_velocities():
    moving = SpreadConfig(n_agents=3, landmark_speed=0.5, observe_landmark_velocity=True)
    with pytest.raises(ValueError, match=r"use algo\.net=mlp"):
        EntityLayout.of(moving)
