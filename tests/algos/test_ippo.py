"""IPPO learns, both presets run, and the pieces that define it behave as written."""

from __future__ import annotations

import copy
import dataclasses
import math

import pytest
import torch

from spreadlab.algos.ippo import (
    COMPILE_ITERATIONS,
    IPPOAgent,
    IPPOConfig,
    IPPOTrainer,
    assignment_rewards,
    difference_rewards,
    final_at,
    ppo_loss,
    sample,
    sample_weights,
)
from spreadlab.config import resolve
from spreadlab.envs.spread import SpreadConfig, SpreadEnv
from spreadlab.training import build_trainer

from .learning import train_and_score


def test_ippo_beats_random_on_a_small_task():
    env_cfg = SpreadConfig(n_agents=1)
    cfg = IPPOConfig(num_envs=64, epochs=4, minibatches=2, lr=3e-3)
    env = SpreadEnv(env_cfg, num_envs=cfg.num_envs, seed=0, check_actions=False)
    trainer = IPPOTrainer(env, cfg, env_steps=64 * 25 * 60, seed=0)
    learned, rand, _ = train_and_score(trainer, env_cfg)
    # One agent, one landmark: random play scores about -17 per episode; heading for the
    # landmark and stopping there scores far better.
    assert learned["agent_return"] > rand["agent_return"] + 5.0, (learned, rand)
    assert learned["success_any"] > rand["success_any"] + 0.3


@pytest.mark.parametrize("share", [True, False])
def test_grouped_networks_keep_agents_apart_or_together(share):
    env_cfg = SpreadConfig(n_agents=3)
    agent = IPPOAgent(env_cfg, IPPOConfig(share_parameters=share, normalize_obs=False))
    obs = torch.randn(4, 3, env_cfg.obs_dim)
    logits = agent.logits(obs)
    # Changing agent 2's observation may only change agent 2's logits (decentralised actors).
    changed = obs.clone()
    changed[:, 2] += 1.0
    after = agent.logits(changed)
    torch.testing.assert_close(after[:, :2], logits[:, :2])
    assert not torch.allclose(after[:, 2], logits[:, 2])
    # Centralised critics see everyone: agent 0's value moves when agent 2's observation does.
    assert not torch.allclose(agent.value(changed)[:, 0], agent.value(obs)[:, 0])
    groups = agent.actor.net[0].groups
    assert groups == (1 if share else 3)


def test_critic_heads_give_every_agent_its_own_value_of_the_global_state():
    env_cfg = SpreadConfig(n_agents=3)
    cfg = IPPOConfig(critic_heads=True, normalize_obs=False)
    agent = IPPOAgent(env_cfg, cfg)
    obs = torch.randn(4, 3, env_cfg.obs_dim)
    values = agent.value(obs)
    assert values.shape == (4, 3)
    # One trunk on the global state, one output row per agent.
    assert tuple(agent.critic.net[0].weight.shape) == (1, 3 * env_cfg.obs_dim, cfg.hidden)
    assert tuple(agent.critic.net[-1].weight.shape) == (1, cfg.hidden, 3)
    torch.testing.assert_close(values, agent.critic(obs.flatten(1))[:, 0])
    with pytest.raises(ValueError, match="critic_heads needs centralized_critic"):
        IPPOConfig(critic_heads=True, centralized_critic=False)


def test_ppo_loss_matches_torch_distributions():
    torch.manual_seed(0)
    env_cfg = SpreadConfig(n_agents=3)
    cfg = IPPOConfig(normalize_obs=False, normalize_advantages=False)
    agent = IPPOAgent(env_cfg, cfg)
    obs = torch.randn(64, 3, env_cfg.obs_dim)
    actions = torch.randint(0, 5, (64, 3))
    old_logp, adv, ret = torch.randn(64, 3) - 1.6, torch.randn(64, 3), torch.randn(64, 3)
    loss, stats = ppo_loss(agent, obs, actions, old_logp, adv, ret, 0.01, cfg)
    dist = torch.distributions.Categorical(logits=agent.logits(obs))
    ratio = (dist.log_prob(actions) - old_logp).exp()
    low, high = 1 - cfg.clip, 1 + cfg.clip
    policy = -torch.min(ratio * adv, ratio.clamp(low, high) * adv).mean()
    value = 0.5 * (agent.value(obs) - ret).pow(2).mean()
    entropy = dist.entropy().mean()
    torch.testing.assert_close(loss, policy + 0.5 * value - 0.01 * entropy)
    torch.testing.assert_close(stats[:3], torch.stack((policy, value, entropy)).detach())


def test_an_iteration_with_critic_heads_trains_both_networks():
    env = SpreadEnv(SpreadConfig(n_agents=3), num_envs=16, seed=0, check_actions=False)
    trainer = IPPOTrainer(env, IPPOConfig(num_envs=16, critic_heads=True, epochs=2), 800, seed=0)
    before = {k: v.clone() for k, v in trainer.agent.state_dict().items()}
    row = trainer.iterate()
    after = trainer.agent.state_dict()
    assert not torch.equal(before["critic.net.4.weight"], after["critic.net.4.weight"])
    assert not torch.equal(before["actor.net.0.weight"], after["actor.net.0.weight"])
    assert row["loss/value"] > 0 and trainer.parameters_finite()


def test_sampling_follows_the_policy_probabilities():
    logits = torch.tensor([[[2.0, -1.0, 0.0, 1.0, -3.0]]]).expand(200_000, 1, 5)
    actions = sample(logits, torch.Generator().manual_seed(0))
    freq = torch.bincount(actions.flatten(), minlength=5) / actions.numel()
    # 5 sigma of a binomial proportion at n = 200k is under 0.006.
    torch.testing.assert_close(freq, torch.softmax(logits[0, 0], -1), atol=0.006, rtol=0)
    # An action of probability 0 is never drawn.
    never = torch.tensor([[[-torch.inf, 0.0, 0.0, 0.0, 0.0]]]).expand(50_000, 1, 5)
    assert int(sample(never, torch.Generator().manual_seed(1)).min()) >= 1


def test_paper_preset_is_the_paper_network_on_the_reference_backend():
    cfg = resolve({}, ["preset=paper", "train.env_steps=50"])
    trainer = build_trainer(cfg)
    assert type(trainer.env).__name__ == "PettingZooSpreadEnv"
    actor = trainer.agent.actor.net
    # Linear(18, 128) - ReLU - Linear(128, 5), one per agent, no agent id.
    assert [tuple(m.weight.shape) for m in actor if hasattr(m, "weight")] == [
        (3, 18, 128),
        (3, 128, 5),
    ]
    assert isinstance(actor[1], torch.nn.ReLU)
    critic = trainer.agent.critic.net
    assert [tuple(m.weight.shape) for m in critic if hasattr(m, "weight")] == [
        (3, 54, 128),
        (3, 128, 1),
    ]
    row = trainer.iterate()  # one update per episode
    assert trainer.iterations == 2 and trainer.iteration == 1
    assert row["train/episodes"] == 1.0 and "loss/policy" in row


def test_fast_preset_iterates_on_the_compiled_env():
    cfg = resolve({}, ["algo.num_envs=16", "train.env_steps=800"])
    trainer = build_trainer(cfg)
    assert trainer.env.compiled
    row = trainer.iterate()
    assert row["train/episodes"] == 16.0
    # Per-agent training returns (the paper's per-agent reward curves): simple_spread pays
    # rewards <= 0, and 16 random-ish 25-step episodes score well below zero.
    per_agent = [row[f"train/agent_return/{i}"] for i in range(3)]
    assert all(-60.0 < r < -5.0 for r in per_agent), per_agent
    assert dataclasses.asdict(cfg.algo)["share_parameters"] is True


def test_difference_rewards_give_each_agent_its_own_share_of_the_coverage():
    # Agents at (0, 0), (1, 0), (5, 5); landmarks at (0, 1), (1, 1), (3, 0). Nearest agents:
    # landmark 0 <- agent 0 (1 vs sqrt 2), landmark 1 <- agent 1 (1 vs sqrt 2), landmark 2 <-
    # agent 1 (2 vs 3). Team coverage G = -(1 + 1 + 2) = -4; without agent 0 landmark 0 is
    # sqrt 2 away, without agent 1 landmarks 1 and 2 are sqrt 2 and 3 away; agent 2 covers none.
    agents = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [5.0, 5.0]]])
    landmarks = torch.tensor([[[0.0, 1.0], [1.0, 1.0], [3.0, 0.0]]])
    weight, contacts = 0.5, torch.tensor([[0.0, -1.0, 0.0]])
    env_reward = weight * -4.0 + contacts  # the env's: coverage term plus a contact penalty
    gap = 2**0.5 - 1
    own = torch.tensor([[gap, gap + 1.0, 0.0]])
    got = difference_rewards(env_reward, agents, landmarks, weight)
    torch.testing.assert_close(got, weight * own + contacts)
    # One agent has no teammate to compare with: its share is the team's.
    alone = torch.tensor([[-1.5]])
    assert difference_rewards(alone, agents[:, :1], landmarks, weight) is alone


def test_assignment_rewards_follow_the_nearest_one_to_one_matching():
    # The same world: the matching of least total distance is agent 0 -> landmark 0 (1), agent
    # 1 -> landmark 1 (1), agent 2 -> landmark 2 (|(2, 5)| = sqrt 29), 7.39 in all; agent 1's
    # nearer landmark 2 is not its own.
    agents = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [5.0, 5.0]]])
    landmarks = torch.tensor([[[0.0, 1.0], [1.0, 1.0], [3.0, 0.0]]])
    weight, contacts = 0.5, torch.tensor([[0.0, -1.0, 0.0]])
    env_reward = weight * -4.0 + contacts
    got = assignment_rewards(env_reward, agents, landmarks, weight)
    torch.testing.assert_close(got, weight * -torch.tensor([[1.0, 1.0, 29**0.5]]) + contacts)
    # A rollout's [T, E, N] at once. One landmark (G = -1): agent 0 is matched to it; the two
    # left over get minus their distance to it (sqrt 2, sqrt 41), not 0 for staying away.
    stacked = assignment_rewards(torch.zeros(2, 1, 3), agents.expand(2, 1, 3, 2),
                                 landmarks[:, :1].expand(2, 1, 1, 2), 1.0)  # fmt: skip
    expected = torch.tensor([[[0.0, 1 - 2**0.5, 1 - 41**0.5]]] * 2)
    torch.testing.assert_close(stacked, expected)


@pytest.mark.parametrize("credit", ["difference", "assignment"])
def test_per_agent_credit_trains_and_needs_per_agent_values(credit):
    short = ["preset=fast", "algo.num_envs=8", "train.env_steps=400", "env.compile=false"]
    team = build_trainer(resolve({}, short)).iterate()
    row = build_trainer(resolve({}, [f"algo.credit={credit}", *short])).iterate()
    # The same seed plays the same first rollout: the logged returns are the env's, while the
    # critics learned other returns.
    returns = [k for k in row if k.startswith("train/agent_return")]
    assert returns and all(row[k] == team[k] for k in returns)
    assert row["loss/value"] != team["loss/value"] and math.isfinite(row["loss/value"])
    with pytest.raises(ValueError, match="one value"):
        IPPOConfig(credit=credit, agent_ids=False)
    with pytest.raises(ValueError, match="credit must be one of"):
        IPPOConfig(credit="shapley")


@pytest.mark.parametrize("centralized", [True, False])
def test_the_rollout_values_are_the_critic_of_each_state_and_of_each_final_one(centralized):
    """collect() evaluates the critic once, over every visited state and the one after the last
    step, and bootstraps an ended episode from its final observation: the same values as asking
    the critic for each state the env showed, step by step."""
    from spreadlab.algos.ippo import collect
    from spreadlab.common.returns import gae

    env_cfg = SpreadConfig(n_agents=3)
    cfg = IPPOConfig(num_envs=4, rollout_steps=30, centralized_critic=centralized)
    env = SpreadEnv(env_cfg, num_envs=cfg.num_envs, seed=3, check_actions=False)
    trainer = IPPOTrainer(env, cfg, env_steps=10_000, seed=0)
    agent = trainer.agent
    for _ in range(7):  # episodes of 25 steps: this rollout's ends fall at its step 18
        env.step(torch.zeros(cfg.num_envs, 3, dtype=torch.long))
    seen = []
    real_step = env.step

    def recording_step(actions):
        before = env.observations().clone()
        out = real_step(actions)
        seen.append((before, out))
        return out

    env.step = recording_step  # type: ignore[method-assign]
    before = copy.deepcopy(agent)  # collect() merges the rollout into the obs statistics after
    batch = collect(agent, env, cfg, torch.Generator().manual_seed(5))
    agent = before
    with torch.no_grad():
        values = torch.stack([agent.value(agent.normalize(obs)) for obs, _ in seen])
        next_values = torch.stack(
            [agent.value(agent.normalize(out[4]["final_obs"])) for _, out in seen]
        )
    rewards = torch.stack([out[1] for _, out in seen])
    terminated = torch.stack([out[2] for _, out in seen]).unsqueeze(-1).expand_as(rewards)
    ended = torch.stack([out[2] | out[3] for _, out in seen]).unsqueeze(-1).expand_as(rewards)
    assert ended.any(), "the rollout should cross an episode end"
    advantages, returns = gae(
        rewards, values, next_values, terminated, ended, cfg.gamma, cfg.gae_lambda
    )
    torch.testing.assert_close(batch.values, values)
    torch.testing.assert_close(batch.advantages, advantages)
    torch.testing.assert_close(batch.returns, returns)
    # The observation statistics take in the states the steps reached (final obs at an end).
    before.update_obs_norm(torch.stack([out[4]["final_obs"] for _, out in seen]))
    for stat in ("mean", "var", "count"):
        assert torch.equal(getattr(trainer.agent.obs_norm, stat), getattr(before.obs_norm, stat))


def test_a_compiled_trainer_learns_the_same_steps_and_compiles_once():
    """algo.compile: the rollout's passes and each minibatch's step compiled give the eager
    trainer's weights and Adam state to float rounding, and schedules that move the lr and the
    entropy weight every iteration compile nothing more after the first iteration."""
    import torch._dynamo

    env_cfg = SpreadConfig(n_agents=3)
    base = IPPOConfig(num_envs=16, epochs=2, minibatches=2, entropy_coef_final=0.001)
    trainers = []
    for compiled in (False, True):
        cfg = dataclasses.replace(base, compile=compiled)
        env = SpreadEnv(env_cfg, num_envs=cfg.num_envs, seed=0, check_actions=False)
        trainers.append(IPPOTrainer(env, cfg, env_steps=16 * 25 * 4, seed=0))
    eager, fast = trainers
    rows = [eager.iterate(), fast.iterate()]
    with torch._dynamo.config.patch(error_on_recompile=True):  # fails on a recompilation
        for _ in range(2):
            rows += [eager.iterate(), fast.iterate()]
    assert fast.iteration == 3 and rows[-1]["train/entropy_coef"] != rows[1]["train/entropy_coef"]
    assert rows[-1]["train/lr"] != rows[1]["train/lr"]
    assert fast.compiled and fast.update_step.functional and not eager.update_step.functional
    for (name, a), b in zip(
        eager.agent.state_dict().items(), fast.agent.state_dict().values(), strict=True
    ):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4, msg=name)
    for p, q in zip(eager.agent.parameters(), fast.agent.parameters(), strict=True):
        mine, theirs = eager.optimizer.state[p], fast.optimizer.state[q]
        assert float(mine["step"]) == float(theirs["step"]) == 3 * 2 * 2  # epochs x minibatches
        for key in ("exp_avg", "exp_avg_sq"):
            torch.testing.assert_close(theirs[key], mine[key], atol=1e-6, rtol=1e-3)
    for key in ("loss/policy", "loss/value", "loss/grad_norm"):
        assert rows[-2][key] == pytest.approx(rows[-1][key], abs=1e-4, rel=1e-3), key
    # The compiled trainer's checkpoint resumes eagerly, and the other way round, to rounding.
    again = IPPOTrainer(SpreadEnv(env_cfg, num_envs=16, seed=0, check_actions=False),
                        base, env_steps=16 * 25 * 4, seed=0)  # fmt: skip
    again.load_state_dict(copy.deepcopy(fast.state_dict()))
    fast.load_state_dict(copy.deepcopy(eager.state_dict()))
    again.iterate(), fast.iterate(), eager.iterate()  # fast's Adam state is new: compiled again
    with torch._dynamo.config.patch(error_on_recompile=True):
        again.iterate(), fast.iterate(), eager.iterate()
    for p, q, r in zip(eager.agent.parameters(), fast.agent.parameters(),
                       again.agent.parameters(), strict=True):  # fmt: skip
        torch.testing.assert_close(q, p, atol=1e-5, rtol=1e-4)
        torch.testing.assert_close(r, p, atol=1e-5, rtol=1e-4)


def test_a_compiled_trainer_warms_its_critics_up_with_the_actor_left_as_it_is():
    """critic_warmup in a compiled run: its critic-only steps run eagerly (Adam in its eager form
    meanwhile), then the compiled PPO steps go on."""
    env = SpreadEnv(SpreadConfig(n_agents=3), num_envs=8, seed=0, check_actions=False)
    cfg = IPPOConfig(num_envs=8, epochs=1, minibatches=2, critic_warmup=1, compile=True)
    trainer = IPPOTrainer(env, cfg, env_steps=8 * 25 * 3, seed=0)
    actor = copy.deepcopy(trainer.agent.actor.state_dict())
    critic = copy.deepcopy(trainer.agent.critic.state_dict())
    trainer.iterate()  # the critics alone
    assert all(torch.equal(v, actor[k]) for k, v in trainer.agent.actor.state_dict().items())
    assert not all(torch.equal(v, critic[k]) for k, v in trainer.agent.critic.state_dict().items())
    trainer.iterate()  # PPO, compiled
    assert trainer.update_step.functional
    assert not all(torch.equal(v, actor[k]) for k, v in trainer.agent.actor.state_dict().items())


def test_compile_auto_compiles_long_runs_on_the_cpu_only():
    env = SpreadEnv(SpreadConfig(n_agents=3), num_envs=8, seed=0, check_actions=False)
    cfg = IPPOConfig(num_envs=8)
    per_iteration = 8 * cfg.rollout_steps
    short = IPPOTrainer(env, cfg, env_steps=per_iteration * (COMPILE_ITERATIONS - 1), seed=0)
    long = IPPOTrainer(env, cfg, env_steps=per_iteration * COMPILE_ITERATIONS, seed=0)
    never = IPPOTrainer(env, dataclasses.replace(cfg, compile=False), 10**12, seed=0)
    always = IPPOTrainer(env, dataclasses.replace(cfg, compile=True), per_iteration, seed=0)
    assert cfg.compile == "auto"
    assert (short.compiled, long.compiled, never.compiled, always.compiled) == (
        False, True, False, True,
    )  # fmt: skip
    assert not short.update_step.functional and long.update_step.functional


def test_where_torch_cannot_compile_the_trainer_warns_and_runs_eagerly(monkeypatch, caplog):
    """A compiler that fails on the first call (no C++ toolchain, ...): one warning per
    compiled part, and the run is the eager run, bit for bit."""

    def broken(fn, **_):
        def call(*args, **kwargs):
            raise RuntimeError("no working C++ compiler found\n(details)")

        return call

    def trainer(compile: bool) -> IPPOTrainer:
        env = SpreadEnv(SpreadConfig(n_agents=3), num_envs=8, seed=0, check_actions=False)
        cfg = IPPOConfig(num_envs=8, epochs=2, minibatches=2, compile=compile)
        return IPPOTrainer(env, cfg, env_steps=8 * 25 * 2, seed=0)

    eager = trainer(False)
    monkeypatch.setattr(torch, "compile", broken)
    failing = trainer(True)
    with caplog.at_level("WARNING"):
        for _ in range(2):
            assert eager.iterate()["loss/policy"] == failing.iterate()["loss/policy"]
    warnings = [r.getMessage() for r in caplog.records if "torch.compile failed" in r.getMessage()]
    assert len(warnings) == 4, warnings  # policy pass, value pass, obs statistics, update
    assert all("no working C++ compiler found)" in w and "(details)" not in w for w in warnings)
    for p, q in zip(eager.agent.parameters(), failing.agent.parameters(), strict=True):
        assert torch.equal(p, q)
    ran, fell_back = eager.agent.obs_norm, failing.agent.obs_norm  # its fallback is the eager run's
    for name in ("mean", "var", "count"):
        assert torch.equal(getattr(ran, name), getattr(fell_back, name))


def test_the_rollout_samples_from_its_log_probabilities_as_sample_does_from_logits():
    """sample_weights(exp(log_softmax)) draws sample(logits)'s actions for the same generator
    (the weights differ from softmax's by rounding only)."""
    torch.manual_seed(0)
    logits = torch.randn(20_000, 3, 5) * 3
    drawn = sample(logits, torch.Generator().manual_seed(7))
    again = sample_weights(torch.log_softmax(logits, -1).exp(), torch.Generator().manual_seed(7))
    assert (drawn == again).float().mean() > 0.9999


def test_the_functional_gradient_is_autograds_gradient():
    """PPOStep's two ways to the gradient (torch.func.grad, which a compiled step traces, and
    backward()), run eagerly: the same steps, parameters and Adam moments, in the trainer's
    column-major weight layout (fused Adam walks a gradient in memory order)."""
    from spreadlab.algos.ippo import PPOStep, collect

    def trainer() -> IPPOTrainer:
        env = SpreadEnv(SpreadConfig(n_agents=3), num_envs=8, seed=0, check_actions=False)
        return IPPOTrainer(env, IPPOConfig(num_envs=8, compile=False), env_steps=200, seed=0)

    mine, theirs = trainer(), trainer()
    batch = collect(mine.agent, mine.env, mine.cfg, mine.action_generator)
    minibatch = tuple(
        part.flatten(0, 1)[:100]
        for part in (batch.obs, batch.actions, batch.logp, batch.advantages, batch.returns)
    )
    functional = PPOStep(mine.agent, mine.optimizer, mine.cfg, compiled=False)
    functional.functional = True  # the compiled step's way, without the compiler
    for _ in range(2):
        expected = theirs.update_step(minibatch, 0.01)
        torch.testing.assert_close(functional(minibatch, 0.01), expected, atol=1e-6, rtol=1e-5)
    for p, q in zip(mine.agent.parameters(), theirs.agent.parameters(), strict=True):
        torch.testing.assert_close(p, q, atol=1e-6, rtol=1e-5)
        for key in ("exp_avg", "exp_avg_sq"):
            torch.testing.assert_close(mine.optimizer.state[p][key], theirs.optimizer.state[q][key])


@pytest.mark.parametrize(
    "ended", [[(0, 1), (2, 0), (2, 3), (4, 2)], [(4, e) for e in range(5)], []]
)
def test_the_final_observations_of_the_ended_episodes_are_read_from_their_steps(ended):
    """final_at gives what indexing the stacked steps gives, rows in nonzero's order."""
    final_l = [torch.randn(5, 3, 4) for _ in range(6)]
    flags = torch.zeros(6, 5, dtype=torch.bool)
    for t, e in ended:
        flags[t, e] = True
    ends = flags.nonzero(as_tuple=True)
    assert torch.equal(final_at(final_l, ends), torch.stack(final_l)[ends])


def test_a_new_env_config_moves_the_agent_to_its_n():
    cfg = IPPOConfig(num_envs=4, net="attention", agent_ids=False)
    agent = IPPOAgent(SpreadConfig(n_agents=3), cfg)
    agent.set_env_config(SpreadConfig(n_agents=4))
    assert agent.n_agents == 4


def test_own_position_is_kept_scaled_to_the_world_or_left_out():
    small = SpreadConfig(n_agents=3, num_landmark_neighbors=2, num_agent_neighbors=2)
    grown = SpreadConfig(n_agents=12, scale_world=True, num_landmark_neighbors=2,
                         num_agent_neighbors=2)  # fmt: skip
    obs = SpreadEnv(grown, num_envs=4, seed=0).observations()
    prepared = {}
    for own in ("absolute", "scaled", "none"):
        cfg = IPPOConfig(own_position=own, agent_ids=False, centralized_critic=False)
        agent = IPPOAgent(small, cfg)
        agent.set_env_config(grown)  # the world half-width is 2 at N = 12
        prepared[own] = agent.prepare(obs)
    assert torch.equal(prepared["absolute"], obs)
    assert torch.equal(prepared["scaled"][..., 2:4], obs[..., 2:4] / 2.0)
    assert (prepared["none"][..., 2:4] == 0).all()
    for out in prepared.values():  # the rest of the observation is relative: left alone
        assert torch.equal(out[..., :2], obs[..., :2]) and torch.equal(out[..., 4:], obs[..., 4:])
