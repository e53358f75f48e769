"""MADDPG (Lowe et al. 2017): decentralised actors, one centralised critic per agent.

Each agent's actor reads its own observation; each agent's critic ``Q_i(s, a_1, ..., a_N)`` reads
the global state and every agent's action and is trained on that agent's own reward. Actions are
discrete, so an actor outputs logits and is trained through a straight-through Gumbel-softmax
sample (Jang et al. 2017): one-hot in the forward pass, the relaxed sample's gradient in the
backward pass, as the MADDPG paper does for its discrete MPE tasks. The critic's target is
``y_i = R_i + gamma^m Q'_i(s_m, mu'_1(o_1m), ..., mu'_N(o_Nm))`` with the target actors' greedy
actions (one-hot) and n-step rewards bootstrapped through the time limit. Actors and critics have
target copies that follow by Polyak averaging. Collection samples each agent's action from its
actor's softmax; replay, n-step targets and reward standardisation are shared with the Q-learners
(``spreadlab.common.replay``, ``spreadlab.algos.qlearning``).

Shapes: E envs, N agents, D observation size, S = N * D global state, B batch, A = 5 actions.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor
from torch.nn.functional import one_hot

from spreadlab.algos.ippo import logits_policy
from spreadlab.algos.qlearning import polyak
from spreadlab.common import validation as check
from spreadlab.common.nets import GroupedMLP, agent_groups, clip_grad_norm, load_parts
from spreadlab.common.replay import ReplayAgents, ReplayConfig, ReplayTrainer, nstep_targets
from spreadlab.common.sampling import sample
from spreadlab.envs.spread import N_ACTIONS, BatchedEnv, SpreadConfig
from spreadlab.eval.rollout import Policy


@dataclass(frozen=True)
class MADDPGConfig(ReplayConfig):
    """MADDPG's settings: the replay learners' (``common/replay.py``) and these, with the defaults
    its search chose (results/tune_maddpg.json):
    a shorter horizon (gamma 0.95, shared by the search's three best points and by none of the
    others), larger batches, a faster critic and a softer relaxed sample."""

    gamma: float = 0.95
    batch_size: int = 1024
    actor_lr: float = 5e-4
    """Adam learning rate of the actors."""
    critic_lr: float = 3e-3
    """Adam learning rate of the critics."""
    temperature: float = 2.0
    """Gumbel-softmax temperature of the actor's relaxed sample."""
    logit_penalty: float = 1e-3
    """Weight of the mean squared logits in the actor loss (the reference code's regulariser)."""
    max_grad_norm: float | None = 0.5
    """Gradient-norm clip of actors and critics (each); None for no clipping."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check.at_least(self, ("logit_penalty",), 0)
        check.positive(self, ("actor_lr", "critic_lr", "temperature"))


class MADDPGAgents(ReplayAgents):
    """Actors ``[B, N, D] -> [B, N, A]`` logits and critics ``[B, N, S + N A] -> [B, N]``, with
    the replay learners' observation and reward statistics."""

    def __init__(self, env_cfg: SpreadConfig, cfg: MADDPGConfig) -> None:
        super().__init__(env_cfg, cfg)
        n, d = env_cfg.n_agents, env_cfg.obs_dim
        self.n_agents = n
        groups, ids = agent_groups(n, cfg.share_parameters, cfg.agent_ids)
        self.actor = GroupedMLP(groups, d, N_ACTIONS, cfg.hidden, cfg.layers, "relu", 0.01, ids)
        critic_in = env_cfg.state_dim + n * N_ACTIONS
        self.critic = GroupedMLP(groups, critic_in, 1, cfg.hidden, cfg.layers, "relu", 1.0, ids)

    def q(self, obs_n: Tensor, joint: Tensor) -> Tensor:
        """Each agent's critic ``[B, N]`` on the state and a joint action per agent.

        ``joint`` is ``[B, N, A]`` (one joint action for every critic) or ``[B, N, N, A]`` (agent
        i's critic sees ``joint[:, i]``, for the actor update where only agent i's own action
        carries a gradient)."""
        b, n = obs_n.shape[:2]
        state = obs_n.flatten(1)
        if joint.dim() == 3:
            joint = joint.unsqueeze(1).expand(b, n, n, N_ACTIONS)
        x = torch.cat((state.unsqueeze(1).expand(b, n, state.shape[1]), joint.flatten(2)), -1)
        return self.critic(x).squeeze(-1)


def critic_targets(
    target: MADDPGAgents, next_obs_n: Tensor, ret: Tensor, discount: Tensor
) -> Tensor:
    """``y_i = R_i + discount * Q'_i(s', onehot(argmax mu'(o')))``, ``[B, N]``."""
    greedy = one_hot(target.actor(next_obs_n).argmax(-1), N_ACTIONS).to(next_obs_n.dtype)
    return ret + discount.unsqueeze(-1) * target.q(next_obs_n, greedy)


def straight_through(logits: Tensor, temperature: float, generator: torch.Generator) -> Tensor:
    """A one-hot Gumbel-softmax sample whose gradient is the relaxed sample's."""
    u = torch.rand(logits.shape, generator=generator, device=logits.device)
    gumbel = -torch.log(-torch.log(u.clamp(1e-10, 1.0 - 1e-7)))
    soft = torch.softmax((logits + gumbel) / temperature, dim=-1)
    hard = one_hot(soft.argmax(-1), N_ACTIONS).to(soft.dtype)
    return hard + soft - soft.detach()


class MADDPGTrainer(ReplayTrainer):
    """One MADDPG run; ``state_dict`` holds everything, replay included (exact resume)."""

    agents: MADDPGAgents

    def __init__(self, env: BatchedEnv, cfg: MADDPGConfig, env_steps: int, seed: int) -> None:
        super().__init__(env, cfg, env_steps, seed, "maddpg")
        torch.manual_seed(seed)
        self.agents = MADDPGAgents(env.config, cfg).to(env.device)
        self.target = copy.deepcopy(self.agents)
        for p in self.target.parameters():
            p.requires_grad_(False)
        self.actor_optimizer = torch.optim.Adam(self.agents.actor.parameters(), lr=cfg.actor_lr)
        self.critic_optimizer = torch.optim.Adam(self.agents.critic.parameters(), lr=cfg.critic_lr)

    loss_names = ("critic", "actor", "q_mean")

    def update(self) -> Tensor:
        """One critic step and one actor step on one batch, then the target networks follow;
        returns (critic loss, actor loss, mean Q)."""
        cfg, agents, replay = self.cfg, self.agents, self.replay
        episode, step = replay.sample(cfg.batch_size, self.generator)
        obs = agents.normalize(replay.obs[episode, step])  # [B, N, D]
        taken = one_hot(replay.actions[episode, step], N_ACTIONS).to(obs.dtype)  # [B, N, A]
        rewards = agents.scale_rewards(replay.rewards[episode])
        ret, boot, discount = nstep_targets(
            rewards, replay.terminated[episode], step, cfg.n_step, cfg.gamma,
            cfg.bootstrap_truncation,
        )  # fmt: skip
        with torch.no_grad():
            next_obs = agents.normalize(replay.obs[episode, boot])
            y = critic_targets(self.target, next_obs, ret, discount)
        critic_loss, q_mean = self.critic_step(obs, taken, y)
        actor_loss = self.actor_step(obs, taken)
        polyak(self.target, agents, cfg.target_tau)
        return torch.stack((critic_loss, actor_loss, q_mean))

    def critic_step(self, obs: Tensor, taken: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
        """Regress every ``Q_i(s, a)`` of the replayed joint action on its target ``y``."""
        q = self.agents.q(obs, taken)
        loss = (q - y).pow(2).mean()
        self.critic_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        clip_grad_norm(self.agents.critic.parameters(), self.cfg.max_grad_norm)
        self.critic_optimizer.step()
        return loss.detach(), q.detach().mean()

    def actor_step(self, obs: Tensor, taken: Tensor) -> Tensor:
        """Ascend each ``Q_i`` in agent i's own action: a straight-through sample of its current
        policy in place of its replayed action, the others' replayed actions unchanged."""
        agents, cfg = self.agents, self.cfg
        logits = agents.actor(obs)
        own = straight_through(logits, cfg.temperature, self.action_generator)  # [B, N, A]
        n = obs.shape[1]
        eye = torch.eye(n, device=obs.device, dtype=obs.dtype).view(1, n, n, 1)
        joint = eye * own.unsqueeze(1) + (1 - eye) * taken.unsqueeze(1)  # [B, N(critic), N, A]
        # joint[:, i, j] = own[:, j] if i == j else taken[:, j]
        critic = list(agents.critic.parameters())
        for p in critic:  # the gradient goes through the critics to the actions, not into them
            p.requires_grad_(False)
        try:
            loss = -agents.q(obs, joint).mean() + cfg.logit_penalty * logits.pow(2).mean()
        finally:
            for p in critic:
                p.requires_grad_(True)
        self.actor_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        clip_grad_norm(agents.actor.parameters(), cfg.max_grad_norm)
        self.actor_optimizer.step()
        return loss.detach()

    def behaviour(self) -> tuple[Callable[[Tensor], Tensor], dict[str, float]]:
        agents, generator = self.agents, self.action_generator
        return lambda obs: sample(agents.actor(agents.normalize(obs)), generator), {}

    def policy(self, greedy: bool, generator: torch.Generator | None = None) -> Policy:
        agents = self.agents
        return logits_policy(lambda obs: agents.actor(agents.normalize(obs)), greedy, generator)

    def parts(self) -> dict[str, Any]:
        return {
            "agents": self.agents,
            "target": self.target,
            "actor_optimizer": self.actor_optimizer,
            "critic_optimizer": self.critic_optimizer,
        }

    def load_policy_state(self, state: dict[str, Any]) -> None:
        """Only what acting needs: the actors and the observation statistics."""
        load_parts(self.agents, state["agents"], ("actor.", "obs_norm."))


def make_trainer(env: BatchedEnv, cfg: MADDPGConfig, env_steps: int, seed: int) -> MADDPGTrainer:
    return MADDPGTrainer(env, cfg, env_steps, seed)
