"""Deep Q-learning for N agents on the batched env: the machinery IQL, VDN and QMIX share.

Each agent's Q-network reads only its own observation (decentralised execution: the greedy action
of ``Q_i(o_i, .)``); the algorithms differ only in how the agents' chosen Q-values are trained:

* ``iql``: each ``Q_i`` on its own reward (independent learners, Tan 1993);
* ``vdn``: ``Q_tot = sum_i Q_i`` on the team reward (Sunehag et al. 2018);
* ``qmix``: ``Q_tot = f(Q_1..Q_N; s)`` monotonic in each ``Q_i``, with ``f`` from hypernetworks on
  the global state (Rashid et al. 2018).

The team reward is the sum of the agents' rewards (the metrics' ``team_return``). One iteration
plays one whole episode in each of ``num_envs`` envs with epsilon-greedy actions, stores them in an
episode replay, then takes ``updates_per_iteration`` gradient steps on uniformly sampled
transitions: double-Q n-step targets from target networks that follow the online ones by Polyak
averaging, bootstrapped through the time limit (simple_spread never terminates).

Shapes: E envs, N agents, D observation size, S = N * D global state, T episode steps, B batch.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from spreadlab.common import validation as check
from spreadlab.common.nets import GroupedMLP, agent_groups, clip_grad_norm, load_parts
from spreadlab.common.replay import (
    EpisodeReplay,
    ReplayAgents,
    ReplayConfig,
    ReplayTrainer,
    nstep_targets,
)
from spreadlab.envs.spread import N_ACTIONS, BatchedEnv, SpreadConfig
from spreadlab.eval.rollout import Policy


@dataclass(frozen=True)
class QConfig(ReplayConfig):
    """Settings every Q-learner shares (defaults: docs/algorithms.md): the replay learners'
    (``common/replay.py``) and these."""

    lr: float = 5e-4
    """Adam learning rate."""
    double_q: bool = True
    """Double Q-learning: the online network picks the bootstrap action, the target values it."""
    epsilon_start: float = 1.0
    """Exploration: probability of a uniform random action at the start..."""
    epsilon_final: float = 0.05
    """...annealed linearly to this (also the sampled evaluation's epsilon)..."""
    epsilon_fraction: float = 0.3
    """...over this fraction of the budget."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check.positive(self, ("lr",))
        check.in_unit_interval(self, ("epsilon_start", "epsilon_final", "epsilon_fraction"))


class Mixer(nn.Module):
    """Maps the agents' chosen Q-values ``[B, N]`` and the global state ``[B, S]`` to what the TD
    loss trains: ``[B]`` (a team value) or ``[B, N]`` (per-agent values, IQL)."""

    team = True
    """Trained on the team reward (sum over agents); False: each agent on its own."""


class QAgents(ReplayAgents):
    """The agents' Q-networks (shared or per agent), with the replay learners' observation and
    reward statistics."""

    def __init__(self, env_cfg: SpreadConfig, cfg: QConfig) -> None:
        super().__init__(env_cfg, cfg)
        groups, ids = agent_groups(env_cfg.n_agents, cfg.share_parameters, cfg.agent_ids)
        self.q = GroupedMLP(
            groups, env_cfg.obs_dim, N_ACTIONS, cfg.hidden, cfg.layers, "relu", 1.0, agent_ids=ids
        )

    def forward(self, obs_n: Tensor) -> Tensor:
        """Q-values ``[B, N, 5]`` from normalised observations ``[B, N, D]``."""
        return self.q(obs_n)


def epsilon_greedy(q: Tensor, epsilon: float, generator: torch.Generator) -> Tensor:
    """Greedy actions ``[B, N]``, each replaced by a uniform one with probability epsilon."""
    shape = q.shape[:-1]
    explore = torch.rand(shape, generator=generator, device=q.device) < epsilon
    uniform = torch.randint(0, N_ACTIONS, shape, generator=generator, device=q.device)
    return torch.where(explore, uniform, q.argmax(-1))


def td_loss(
    agents: QAgents,
    target_agents: QAgents,
    mixer: Mixer,
    target_mixer: Mixer,
    replay: EpisodeReplay,
    episode: Tensor,
    step: Tensor,
    cfg: QConfig,
) -> tuple[Tensor, Tensor]:
    """The mean squared TD error of a batch of transitions and the mean chosen Q (for logging)."""
    obs = agents.normalize(replay.obs[episode, step])  # [B, N, D]
    actions = replay.actions[episode, step]  # [B, N]
    rewards = agents.scale_rewards(replay.rewards[episode])  # [B, T, N]
    terminated = replay.terminated[episode]  # [B, T]
    ret, boot, discount = nstep_targets(
        rewards, terminated, step, cfg.n_step, cfg.gamma, cfg.bootstrap_truncation
    )
    q_taken = agents(obs).gather(-1, actions.unsqueeze(-1)).squeeze(-1)  # [B, N]
    pred = mixer(q_taken, obs.flatten(1))
    with torch.no_grad():
        next_obs = agents.normalize(replay.obs[episode, boot])
        next_q = target_agents(next_obs)
        if cfg.double_q:
            best = agents(next_obs).argmax(-1, keepdim=True)
        else:
            best = next_q.argmax(-1, keepdim=True)
        next_value = target_mixer(next_q.gather(-1, best).squeeze(-1), next_obs.flatten(1))
        if mixer.team:
            target = ret.sum(-1) + discount * next_value
        else:
            target = ret + discount.unsqueeze(-1) * next_value
    loss = (pred - target).pow(2).mean()
    return loss, q_taken.detach().mean()


@torch.no_grad()
def polyak(target: nn.Module, online: nn.Module, tau: float) -> None:
    """``target <- (1 - tau) target + tau online``; buffers (the normaliser) are copied."""
    for param, source in zip(target.parameters(), online.parameters(), strict=True):
        param.lerp_(source, tau)
    for buffer, value in zip(target.buffers(), online.buffers(), strict=True):
        buffer.copy_(value)


class QTrainer(ReplayTrainer):
    """One Q-learning run with a given mixer; ``state_dict`` holds everything, replay included,
    so a resumed run continues exactly."""

    agents: QAgents

    def __init__(
        self, env: BatchedEnv, cfg: QConfig, mixer: Mixer, env_steps: int, seed: int, name: str
    ) -> None:
        super().__init__(env, cfg, env_steps, seed, name)
        torch.manual_seed(seed)  # network initialisation
        self.agents = QAgents(env.config, cfg).to(env.device)
        self.mixer = mixer.to(env.device)
        self.target_agents = copy.deepcopy(self.agents)
        self.target_mixer = copy.deepcopy(self.mixer)
        for p in (*self.target_agents.parameters(), *self.target_mixer.parameters()):
            p.requires_grad_(False)
        params = [*self.agents.parameters(), *self.mixer.parameters()]
        self.optimizer = torch.optim.Adam(params, lr=cfg.lr)

    def epsilon(self) -> float:
        """Linear from ``epsilon_start`` to ``epsilon_final`` over ``epsilon_fraction`` of the
        iterations (a resumed run with a larger budget stretches it, as it does the lr anneal)."""
        cfg = self.cfg
        progress = min(1.0, self.iteration / max(1.0, cfg.epsilon_fraction * self.iterations))
        return cfg.epsilon_start + (cfg.epsilon_final - cfg.epsilon_start) * progress

    loss_names = ("td", "q_mean", "grad_norm")

    def behaviour(self) -> tuple[Callable[[Tensor], Tensor], dict[str, float]]:
        agents, generator, epsilon = self.agents, self.action_generator, self.epsilon()

        def act(obs: Tensor) -> Tensor:
            return epsilon_greedy(agents(agents.normalize(obs)), epsilon, generator)

        return act, {"train/epsilon": epsilon}

    def update(self) -> Tensor:
        """One TD step of the agents' networks and the mixer; the targets follow."""
        cfg = self.cfg
        episode, step = self.replay.sample(cfg.batch_size, self.generator)
        loss, q_mean = td_loss(
            self.agents, self.target_agents, self.mixer, self.target_mixer,
            self.replay, episode, step, cfg,
        )  # fmt: skip
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        params = [*self.agents.parameters(), *self.mixer.parameters()]
        grad_norm = clip_grad_norm(params, cfg.max_grad_norm)
        self.optimizer.step()
        polyak(self.target_agents, self.agents, cfg.target_tau)
        polyak(self.target_mixer, self.mixer, cfg.target_tau)
        return torch.stack((loss.detach(), q_mean, grad_norm))

    def policy(self, greedy: bool, generator: torch.Generator | None = None) -> Policy:
        """Greedy in Q, or epsilon-greedy with ``epsilon_final`` (no action probabilities: a
        Q-learner has no stochastic policy whose entropy would mean anything)."""
        agents, epsilon = self.agents, self.cfg.epsilon_final

        @torch.no_grad()
        def act(obs: Tensor) -> tuple[Tensor, Tensor | None]:
            q = agents(agents.normalize(obs))
            if greedy:
                return q.argmax(-1), None
            assert generator is not None, "a sampled policy needs its own generator"
            return epsilon_greedy(q, epsilon, generator), None

        return act

    def parts(self) -> dict[str, Any]:
        return {
            "agents": self.agents,
            "mixer": self.mixer,
            "target_agents": self.target_agents,
            "target_mixer": self.target_mixer,
            "optimizer": self.optimizer,
        }

    def load_policy_state(self, state: dict[str, Any]) -> None:
        """Only what acting needs: the agents' Q-networks and observation statistics."""
        load_parts(self.agents, state["agents"], ("q.", "obs_norm."))
