"""IQL, VDN and QMIX: the mixers' defining properties, the TD target, and that each learns."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from spreadlab.algos import ALGOS
from spreadlab.algos.iql import Independent
from spreadlab.algos.qlearning import QAgents, QConfig, QTrainer, epsilon_greedy, td_loss
from spreadlab.algos.qmix import QMixer
from spreadlab.algos.vdn import SumMixer
from spreadlab.common.replay import EpisodeReplay
from spreadlab.envs.spread import SpreadConfig, SpreadEnv

from .learning import train_and_score


def test_qmix_is_monotonic_in_every_agent_q():
    torch.manual_seed(0)
    mixer = QMixer(n_agents=4, state_dim=12, embed=8, hidden=16)
    q = torch.randn(256, 4, requires_grad=True)
    state = torch.randn(256, 12) * 3
    (grad,) = torch.autograd.grad(mixer(q, state).sum(), q)
    assert grad.shape == (256, 4)
    assert bool((grad >= 0).all())  # dQ_tot / dQ_i >= 0 for every state and every agent
    assert bool((grad > 0).any())
    # ...and it is a function of the state (hypernetworks), not a fixed weighting.
    other = mixer(q, torch.randn(256, 12) * 3)
    assert not torch.allclose(other, mixer(q, state))


def test_vdn_sums_and_iql_keeps_agents_apart():
    q = torch.tensor([[1.0, -2.0, 0.5]])
    assert SumMixer()(q, torch.zeros(1, 6)).tolist() == [-0.5]
    assert SumMixer.team and not Independent.team
    assert torch.equal(Independent()(q, torch.zeros(1, 6)), q)


def test_td_target_is_the_double_q_nstep_target_by_hand():
    env_cfg = SpreadConfig(n_agents=2)
    cfg = QConfig(
        n_step=2, gamma=0.5, normalize_obs=False, normalize_rewards=False, sort_entities=False
    )  # the networks by hand below read raw observations
    torch.manual_seed(0)
    online, target = QAgents(env_cfg, cfg), QAgents(env_cfg, cfg)
    replay = EpisodeReplay(
        1, t_len=3, n_agents=2, obs_dim=env_cfg.obs_dim, device=torch.device("cpu")
    )
    obs = torch.randn(1, 4, 2, env_cfg.obs_dim)
    actions = torch.tensor([[[0, 1], [2, 3], [4, 0]]])
    rewards = torch.tensor([[[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]])
    replay.add(obs, actions, rewards, torch.zeros(1, 3, dtype=torch.bool))
    episode, step = torch.tensor([0]), torch.tensor([1])  # from step 1: r1 + 0.5 r2, then s3
    loss, _ = td_loss(online, target, SumMixer(), SumMixer(), replay, episode, step, cfg)
    with torch.no_grad():
        q_taken = online(obs[:, 1]).gather(-1, actions[:, 1].unsqueeze(-1)).squeeze(-1).sum()
        best = online(obs[:, 3]).argmax(-1, keepdim=True)  # the online net picks...
        boot = target(obs[:, 3]).gather(-1, best).sum()  # ...the target net values
        y = (3.0 + 4.0) + 0.5 * (5.0 + 6.0) + 0.25 * boot
    assert loss.item() == pytest.approx((q_taken - y).item() ** 2, rel=1e-5)
    # With the time limit an end (bootstrap_truncation=false) the window from step 1 reaches
    # T = 3: the target is the rewards left, nothing bootstrapped.
    ended = dataclasses.replace(cfg, bootstrap_truncation=False)
    loss, _ = td_loss(online, target, SumMixer(), SumMixer(), replay, episode, step, ended)
    y = (3.0 + 4.0) + 0.5 * (5.0 + 6.0)
    assert loss.item() == pytest.approx((q_taken - y).item() ** 2, rel=1e-5)


def test_epsilon_greedy_and_its_schedule():
    q = torch.tensor([[[0.0, 0.0, 9.0, 0.0, 0.0]]]).expand(2000, 1, 5)
    gen = torch.Generator().manual_seed(0)
    assert bool((epsilon_greedy(q, 0.0, gen) == 2).all())
    explored = (epsilon_greedy(q, 0.5, gen) != 2).float().mean().item()
    assert explored == pytest.approx(0.5 * 4 / 5, abs=0.04)  # a uniform draw may pick 2 too
    env = SpreadEnv(SpreadConfig(n_agents=1), num_envs=4, seed=0, check_actions=False)
    trainer = QTrainer(env, QConfig(num_envs=4, epsilon_fraction=0.5), SumMixer(), 1000, 0, "t")
    assert trainer.iterations == 10 and trainer.epsilon() == 1.0
    trainer.iteration = 5
    assert trainer.epsilon() == pytest.approx(0.05)


def test_collection_refuses_envs_that_are_not_at_the_start_of_an_episode():
    env = SpreadEnv(SpreadConfig(n_agents=1, max_cycles=5), num_envs=2, seed=0, check_actions=False)
    cfg = QConfig(num_envs=2, buffer_episodes=2, learning_starts=0)
    trainer = QTrainer(env, cfg, SumMixer(), 100, 0, "vdn")
    env.step(torch.zeros(2, 1, dtype=torch.int64))  # one step into every episode
    with pytest.raises(RuntimeError, match="an episode ended early: vdn needs whole episodes"):
        trainer.iterate()
    assert trainer.replay.size == 0  # nothing of the broken episodes was stored


# IQL runs by default (the Q-learning machinery the mixers share; the mixers have their own
# tests above); the N = 2 learners take minutes on 2 cores, so they run with -m slow.
@pytest.mark.parametrize(
    ("algo", "n_agents"),
    [("iql", 1), pytest.param("vdn", 2, marks=pytest.mark.slow),
     pytest.param("qmix", 2, marks=pytest.mark.slow)],
)  # fmt: skip
def test_q_learners_beat_random(algo, n_agents):
    env_cfg = SpreadConfig(n_agents=n_agents)
    cfg = ALGOS[algo].config(num_envs=32, learning_starts=64)
    env = SpreadEnv(env_cfg, num_envs=cfg.num_envs, seed=0, check_actions=False)
    trainer = ALGOS[algo].make_trainer(env, cfg, 100_000, 0)
    learned, rand, row = train_and_score(trainer, env_cfg)
    assert row["train/updates"] > 0
    # Measured at this budget (seed 0, before VDN's searched defaults): iql -6.2 vs random -15.1
    # (N = 1); vdn -14.2 and qmix -14.1
    # vs random -21.3 (N = 2).
    assert learned["agent_return"] > rand["agent_return"] + 4.0, (learned, rand)
    assert "entropy" not in learned  # a Q-learner has no action probabilities to score


@pytest.mark.parametrize("algo", ["qmix", "maddpg"])
def test_a_replay_that_could_never_train_is_refused(algo):
    from spreadlab.config import ConfigError, resolve

    with pytest.raises(ConfigError, match=r"algo\.learning_starts must be <= buffer_episodes"):
        resolve({}, [f"algo={algo}", "algo.buffer_episodes=100"])  # learning_starts 256
    with pytest.raises(ConfigError, match=r"algo\.buffer_episodes must be >= num_envs"):
        resolve({}, [f"algo={algo}", "algo.buffer_episodes=32", "algo.learning_starts=0"])
