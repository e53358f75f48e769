"""IPPO on the batched env: independent PPO actors, one critic per agent on the global state.

Reads top to bottom: config -> networks -> rollout -> losses -> training loop. PPO is Schulman et
al. (2017); the multi-agent form with per-agent critics on the global state follows the paper's
section 3.3 (and de Witt et al. 2020 / Yu et al. 2022 for the details that make PPO work well:
GAE, advantage normalisation, value bootstrapping through time limits, annealing).

Shapes: E envs, N agents, D observation size, S = N * D global state, T rollout steps.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.distributions import Categorical

from spreadlab.common.nets import GroupedMLP, RunningNorm
from spreadlab.common.returns import gae
from spreadlab.envs.spread import N_ACTIONS, SpreadConfig, SpreadEnv


@dataclass(frozen=True)
class IPPOConfig:
    """Hyperparameters of the fast IPPO (defaults: the ``fast`` preset)."""

    num_envs: int = 1024
    """Parallel envs per rollout."""
    rollout_steps: int = 25
    """Steps per env per rollout (25 = one whole episode at max_cycles 25)."""
    hidden: int = 64
    """Width of each hidden layer, actor and critic."""
    layers: int = 2
    """Hidden layers, actor and critic."""
    activation: str = "tanh"
    """Hidden activation: tanh or relu."""
    share_parameters: bool = True
    """One actor and one critic for all agents, with a one-hot agent id as input."""
    centralized_critic: bool = True
    """Critic sees the global state (all observations); False: only the agent's own."""
    normalize_obs: bool = True
    """Running mean/std normalisation of observations."""
    lr: float = 1e-3
    """Adam learning rate (annealed linearly to 0 when ``anneal_lr``)."""
    anneal_lr: bool = True
    """Linear learning-rate decay to 0 over the budget."""
    epochs: int = 10
    """Passes over each rollout."""
    minibatches: int = 4
    """Minibatches per pass."""
    clip: float = 0.2
    """PPO ratio clip epsilon."""
    value_coef: float = 0.5
    """Weight of the value loss."""
    entropy_coef: float = 0.005
    """Entropy bonus at the start (annealed linearly to ``entropy_coef_final``)."""
    entropy_coef_final: float = 0.0
    """Entropy bonus at the end of the budget."""
    gamma: float = 0.99
    """Discount."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip."""

    def __post_init__(self) -> None:
        for name in ("num_envs", "rollout_steps", "hidden", "epochs", "minibatches"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.layers < 0:
            raise ValueError(f"layers must be >= 0, got {self.layers}")
        if self.activation not in ("tanh", "relu"):
            raise ValueError(f"activation must be one of tanh, relu, got {self.activation!r}")
        for name in ("lr", "clip", "max_grad_norm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("value_coef", "entropy_coef", "entropy_coef_final"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("gamma", "gae_lambda"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")


class IPPOAgent(nn.Module):
    """Actors and critics for N agents (shared or independent weights)."""

    def __init__(self, env_cfg: SpreadConfig, cfg: IPPOConfig) -> None:
        super().__init__()
        n, d = env_cfg.n_agents, env_cfg.obs_dim
        self.n_agents = n
        self.share = cfg.share_parameters
        self.centralized = cfg.centralized_critic
        groups = 1 if self.share else n
        ident = n if self.share else 0
        critic_in = (env_cfg.state_dim if self.centralized else d) + ident
        self.actor = GroupedMLP(
            groups, d + ident, N_ACTIONS, cfg.hidden, cfg.layers, cfg.activation, out_gain=0.01
        )
        self.critic = GroupedMLP(groups, critic_in, 1, cfg.hidden, cfg.layers, cfg.activation)
        self.obs_norm = RunningNorm(d) if cfg.normalize_obs else None
        self.register_buffer("agent_id", torch.eye(n))

    def _with_id(self, x: Tensor) -> Tensor:
        if not self.share:
            return x
        ident = self.agent_id.to(x.dtype).expand(*x.shape[:-2], -1, -1)
        return torch.cat((x, ident), dim=-1)

    def normalize(self, obs: Tensor) -> Tensor:
        return obs if self.obs_norm is None else self.obs_norm(obs)

    def logits(self, obs_n: Tensor) -> Tensor:
        """Action logits ``[B, N, 5]`` from normalised observations ``[B, N, D]``."""
        return self.actor(self._with_id(obs_n))

    def value(self, obs_n: Tensor) -> Tensor:
        """Per-agent values ``[B, N]`` from normalised observations ``[B, N, D]``."""
        b, n, d = obs_n.shape
        critic_in = obs_n.reshape(b, 1, n * d).expand(b, n, n * d) if self.centralized else obs_n
        return self.critic(self._with_id(critic_in)).squeeze(-1)

    @torch.no_grad()
    def act(self, obs: Tensor, greedy: bool = False) -> Tensor:
        """Actions ``[B, N]`` for raw observations (what a deployed agent does)."""
        logits = self.logits(self.normalize(obs))
        return logits.argmax(-1) if greedy else Categorical(logits=logits).sample()


@dataclass
class Rollout:
    obs: Tensor  # [T, E, N, D] normalised
    actions: Tensor  # [T, E, N]
    logp: Tensor  # [T, E, N]
    values: Tensor  # [T, E, N]
    advantages: Tensor  # [T, E, N]
    returns: Tensor  # [T, E, N]


def collect(
    agent: IPPOAgent, env: SpreadEnv, cfg: IPPOConfig, episode_returns: list[Tensor]
) -> Rollout:
    """Run ``rollout_steps`` steps in every env and compute GAE targets."""
    t_len = cfg.rollout_steps
    obs_raw = env.observations()
    obs_l, act_l, logp_l, val_l, rew_l, term_l, end_l, final_l = ([] for _ in range(8))
    with torch.no_grad():
        for _ in range(t_len):
            obs_n = agent.normalize(obs_raw)
            dist = Categorical(logits=agent.logits(obs_n))
            actions = dist.sample()
            obs_l.append(obs_n)
            act_l.append(actions)
            logp_l.append(dist.log_prob(actions))
            val_l.append(agent.value(obs_n))
            obs_raw, reward, terminated, truncated, info = env.step(actions)
            rew_l.append(reward)
            term_l.append(terminated)
            end_l.append(terminated | truncated)
            final_l.append(info["final_obs"])
            if bool(truncated.any()):
                episode_returns.append(info["episode_return"][truncated].sum(-1))
        final = torch.stack(final_l)  # [T, E, N, D]: the state each step reached
        next_values = agent.value(agent.normalize(final.flatten(0, 1))).view(
            t_len, env.num_envs, -1
        )
        values = torch.stack(val_l)
        n = env.n_agents
        terminated = torch.stack(term_l).unsqueeze(-1).expand(-1, -1, n)
        ended = torch.stack(end_l).unsqueeze(-1).expand(-1, -1, n)
        advantages, returns = gae(
            torch.stack(rew_l), values, next_values, terminated, ended, cfg.gamma, cfg.gae_lambda
        )
    if agent.obs_norm is not None:
        agent.obs_norm.update(final)
    return Rollout(
        torch.stack(obs_l), torch.stack(act_l), torch.stack(logp_l), values, advantages, returns
    )


def ppo_update(
    agent: IPPOAgent,
    optimizer: torch.optim.Optimizer,
    batch: Rollout,
    cfg: IPPOConfig,
    entropy_coef: float,
    generator: torch.Generator,
) -> dict[str, float]:
    """``epochs`` passes of clipped-surrogate PPO over the rollout, in ``minibatches`` chunks."""
    obs = batch.obs.flatten(0, 1)  # [B, N, D] with B = T * E (agents of one env-step stay together)
    actions, old_logp = batch.actions.flatten(0, 1), batch.logp.flatten(0, 1)
    adv_all, ret_all = batch.advantages.flatten(0, 1), batch.returns.flatten(0, 1)
    size = obs.shape[0]
    mb = max(1, size // cfg.minibatches)
    stats = {
        "loss/policy": 0.0,
        "loss/value": 0.0,
        "loss/entropy": 0.0,
        "loss/approx_kl": 0.0,
        "loss/clip_frac": 0.0,
    }
    count = 0
    for _ in range(cfg.epochs):
        order = torch.randperm(size, generator=generator, device="cpu").to(obs.device)
        for start in range(0, size - mb + 1, mb):
            idx = order[start : start + mb]
            dist = Categorical(logits=agent.logits(obs[idx]))
            logp = dist.log_prob(actions[idx])
            adv = adv_all[idx]
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            log_ratio = logp - old_logp[idx]
            ratio = log_ratio.exp()
            # Clipped surrogate, Schulman et al. (2017) Eq. 7.
            surrogate = torch.min(ratio * adv, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * adv)
            policy_loss = -surrogate.mean()
            value_loss = 0.5 * (agent.value(obs[idx]) - ret_all[idx]).pow(2).mean()
            entropy = dist.entropy().mean()
            loss = policy_loss + cfg.value_coef * value_loss - entropy_coef * entropy
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(agent.parameters(), cfg.max_grad_norm)
            optimizer.step()
            with torch.no_grad():
                stats["loss/policy"] += float(policy_loss)
                stats["loss/value"] += float(value_loss)
                stats["loss/entropy"] += float(entropy)
                stats["loss/approx_kl"] += float(((ratio - 1) - log_ratio).mean())
                stats["loss/clip_frac"] += float(((ratio - 1).abs() > cfg.clip).float().mean())
            count += 1
    return {k: v / max(count, 1) for k, v in stats.items()}


def train(
    env_cfg: SpreadConfig,
    cfg: IPPOConfig,
    env_steps: int,
    seed: int = 0,
    device: str = "cpu",
    compile_env: bool = True,
    on_iteration: Callable[[int, IPPOAgent, dict[str, float]], None] | None = None,
) -> IPPOAgent:
    """Train for ``env_steps`` joint env steps; calls ``on_iteration(i, agent, row)`` after each
    update with that iteration's ``train/``, ``loss/`` and ``time/`` values."""
    torch.manual_seed(seed)
    env = SpreadEnv(
        env_cfg,
        num_envs=cfg.num_envs,
        device=device,
        seed=seed,
        compile=compile_env,
        check_actions=False,
    )
    agent = IPPOAgent(env_cfg, cfg).to(env.device)
    optimizer = torch.optim.Adam(agent.parameters(), lr=cfg.lr, eps=1e-5)
    generator = torch.Generator().manual_seed(seed)
    per_iteration = cfg.num_envs * cfg.rollout_steps
    iterations = max(1, math.ceil(env_steps / per_iteration))
    start = time.perf_counter()
    for i in range(iterations):
        progress = i / iterations
        if cfg.anneal_lr:
            for group in optimizer.param_groups:
                group["lr"] = cfg.lr * (1.0 - progress)
        entropy_coef = cfg.entropy_coef + (cfg.entropy_coef_final - cfg.entropy_coef) * progress
        finished: list[Tensor] = []
        t0 = time.perf_counter()
        batch = collect(agent, env, cfg, finished)
        t1 = time.perf_counter()
        row = ppo_update(agent, optimizer, batch, cfg, entropy_coef, generator)
        t2 = time.perf_counter()
        if finished:
            team = torch.cat(finished)
            row["train/team_return"] = float(team.mean())
            row["train/agent_return"] = float(team.mean()) / env_cfg.n_agents
        row["train/env_steps"] = float((i + 1) * per_iteration)
        row["time/rollout_s"] = t1 - t0
        row["time/update_s"] = t2 - t1
        row["time/elapsed_s"] = t2 - start
        row["time/env_steps_per_s"] = (i + 1) * per_iteration / (t2 - start)
        if on_iteration is not None:
            on_iteration(i, agent, row)
    return agent
