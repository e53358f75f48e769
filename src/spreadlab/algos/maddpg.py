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
import math
import time
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn
from torch.nn.functional import one_hot

from spreadlab.algos.ippo import sample
from spreadlab.algos.qlearning import check_replay, polyak
from spreadlab.common import validation as check
from spreadlab.common.nets import GroupedMLP, RunningNorm, load_parts
from spreadlab.common.replay import EpisodeReplay, nstep_targets
from spreadlab.envs.spread import N_ACTIONS, BatchedEnv, SpreadConfig
from spreadlab.eval.rollout import Policy


@dataclass(frozen=True)
class MADDPGConfig:
    """MADDPG's settings."""

    num_envs: int = 64
    """Envs per iteration; each plays one whole episode per iteration."""
    hidden: int = 64
    """Width of each hidden layer, actors and critics (ReLU)."""
    layers: int = 2
    """Hidden layers, actors and critics."""
    share_parameters: bool = True
    """One actor and one critic for all agents, told apart by an agent id; False: one per agent."""
    agent_ids: bool = True
    """Shared networks are told which agent they run for (a learned per-agent bias, the same
    function as a one-hot id input); false: one function for every agent, which also runs at
    another N (zero-shot transfer, with partial observability)."""
    normalize_obs: bool = True
    """Running mean/std normalisation of observations."""
    normalize_rewards: bool = True
    """Train on rewards standardised by their running mean and std (see the Q-learners)."""
    actor_lr: float = 5e-4
    """Adam learning rate of the actors."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critics."""
    gamma: float = 0.99
    """Discount."""
    n_step: int = 3
    """Steps of reward summed before bootstrapping (1: the paper's one-step target)."""
    buffer_episodes: int = 4000
    """Replay capacity in episodes."""
    batch_size: int = 512
    """Transitions per gradient step."""
    updates_per_iteration: int = 8
    """Gradient steps (critic, then actor) after each iteration's episodes."""
    learning_starts: int = 256
    """Episodes in the replay before the first gradient step."""
    temperature: float = 1.0
    """Gumbel-softmax temperature of the actor's relaxed sample."""
    logit_penalty: float = 1e-3
    """Weight of the mean squared logits in the actor loss (the reference code's regulariser)."""
    target_tau: float = 0.01
    """Polyak step of the target networks, per gradient step."""
    max_grad_norm: float | None = 0.5
    """Gradient-norm clip of actors and critics (each); None for no clipping."""

    def __post_init__(self) -> None:
        check.at_least(
            self,
            ("num_envs", "hidden", "n_step", "buffer_episodes", "batch_size",
             "updates_per_iteration"),
            1,
        )  # fmt: skip
        check.at_least(self, ("layers", "learning_starts"), 0)
        check.at_least(self, ("logit_penalty",), 0)
        check.positive(self, ("actor_lr", "critic_lr", "temperature", "target_tau"))
        check_replay(self)
        check.in_unit_interval(self, ("gamma", "target_tau"))
        if self.max_grad_norm is not None and not self.max_grad_norm > 0:
            raise ValueError(f"max_grad_norm must be > 0 or none, got {self.max_grad_norm}")


class MADDPGAgents(nn.Module):
    """Actors ``[B, N, D] -> [B, N, A]`` logits and critics ``[B, N, S + N A] -> [B, N]``."""

    def __init__(self, env_cfg: SpreadConfig, cfg: MADDPGConfig) -> None:
        super().__init__()
        n, d = env_cfg.n_agents, env_cfg.obs_dim
        self.n_agents = n
        groups, ids = (1, n if cfg.agent_ids else 0) if cfg.share_parameters else (n, 0)
        self.actor = GroupedMLP(groups, d, N_ACTIONS, cfg.hidden, cfg.layers, "relu", 0.01, ids)
        critic_in = env_cfg.state_dim + n * N_ACTIONS
        self.critic = GroupedMLP(groups, critic_in, 1, cfg.hidden, cfg.layers, "relu", 1.0, ids)
        self.obs_norm = RunningNorm(d) if cfg.normalize_obs else None
        self.reward_norm = RunningNorm(1, clip=math.inf) if cfg.normalize_rewards else None

    def normalize(self, obs: Tensor) -> Tensor:
        obs = obs.to(torch.float32)
        return obs if self.obs_norm is None else self.obs_norm(obs)

    def scale_rewards(self, rewards: Tensor) -> Tensor:
        if self.reward_norm is None:
            return rewards
        return self.reward_norm(rewards.unsqueeze(-1)).squeeze(-1)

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


class MADDPGTrainer:
    """One MADDPG run; ``state_dict`` holds everything, replay included (exact resume)."""

    def __init__(self, env: BatchedEnv, cfg: MADDPGConfig, env_steps: int, seed: int) -> None:
        if env.config.continuous_actions:
            raise ValueError("env.continuous_actions must be false for maddpg (discrete actions)")
        self.env = env
        self.cfg = cfg
        self.t_len = env.config.max_cycles
        torch.manual_seed(seed)
        self.agents = MADDPGAgents(env.config, cfg).to(env.device)
        self.target = copy.deepcopy(self.agents)
        for p in self.target.parameters():
            p.requires_grad_(False)
        self.actor_optimizer = torch.optim.Adam(self.agents.actor.parameters(), lr=cfg.actor_lr)
        self.critic_optimizer = torch.optim.Adam(self.agents.critic.parameters(), lr=cfg.critic_lr)
        self.replay = EpisodeReplay(
            cfg.buffer_episodes, self.t_len, env.n_agents, env.obs_dim, env.device
        )
        self.generator = torch.Generator().manual_seed(seed)  # replay sampling (CPU)
        self.action_generator = torch.Generator(device=env.device).manual_seed(seed + 1)
        self.steps_per_iteration = env.num_envs * self.t_len
        self.iterations = max(1, math.ceil(env_steps / self.steps_per_iteration))
        self.iteration = 0
        self.updates = 0

    @property
    def env_steps(self) -> int:
        return self.iteration * self.steps_per_iteration

    def collect(self) -> Tensor:
        """One episode in every env into the replay; returns the per-agent returns ``[E, N]``."""
        env = self.env
        obs = env.observations()
        obs_l, act_l, rew_l, term_l = [], [], [], []
        with torch.no_grad():
            for t in range(self.t_len):
                actions = sample(
                    self.agents.actor(self.agents.normalize(obs)), self.action_generator
                )
                obs_l.append(obs)
                act_l.append(actions)
                obs, reward, terminated, truncated, info = env.step(actions)
                rew_l.append(reward)
                term_l.append(terminated)
                if t < self.t_len - 1 and bool((terminated | truncated).any()):
                    raise RuntimeError("an episode ended early: maddpg needs whole episodes")
            if not bool(truncated.all()):
                raise RuntimeError("envs out of step: every env must end its episode together")
            obs_l.append(info["final_obs"])
        episodes = torch.stack(obs_l, 1)
        rewards = torch.stack(rew_l, 1)
        self.replay.add(episodes, torch.stack(act_l, 1), rewards, torch.stack(term_l, 1))
        if self.agents.obs_norm is not None:
            self.agents.obs_norm.update(episodes[:, 1:])
        if self.agents.reward_norm is not None:
            self.agents.reward_norm.update(rewards.reshape(-1, 1))
        return rewards.sum(1)

    def update(self) -> Tensor:
        """One critic step and one actor step on one batch, then the target networks follow;
        returns (critic loss, actor loss, mean Q)."""
        cfg, agents, replay = self.cfg, self.agents, self.replay
        episode, step = replay.sample(cfg.batch_size, self.generator)
        obs = agents.normalize(replay.obs[episode, step])  # [B, N, D]
        taken = one_hot(replay.actions[episode, step], N_ACTIONS).to(obs.dtype)  # [B, N, A]
        rewards = agents.scale_rewards(replay.rewards[episode])
        ret, boot, discount = nstep_targets(
            rewards, replay.terminated[episode], step, cfg.n_step, cfg.gamma
        )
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
        nn.utils.clip_grad_norm_(self.agents.critic.parameters(), self._clip(), foreach=True)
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
        nn.utils.clip_grad_norm_(agents.actor.parameters(), self._clip(), foreach=True)
        self.actor_optimizer.step()
        return loss.detach()

    def _clip(self) -> float:
        return self.cfg.max_grad_norm if self.cfg.max_grad_norm is not None else math.inf

    def iterate(self) -> dict[str, float]:
        cfg = self.cfg
        t0 = time.perf_counter()
        returns = self.collect()
        t1 = time.perf_counter()
        row: dict[str, float] = {}
        if self.replay.size >= max(1, cfg.learning_starts):
            sums = torch.zeros(3, device=self.env.device)
            for _ in range(cfg.updates_per_iteration):
                sums += self.update()
                self.updates += 1
            critic, actor, q_mean = (sums / cfg.updates_per_iteration).tolist()
            row.update({"loss/critic": critic, "loss/actor": actor, "loss/q_mean": q_mean})
        t2 = time.perf_counter()
        self.iteration += 1
        per_agent = returns.mean(0).tolist()
        row["train/team_return"] = sum(per_agent)
        row["train/agent_return"] = sum(per_agent) / len(per_agent)
        for i, value in enumerate(per_agent):
            row[f"train/agent_return/{i}"] = value
        row["train/episodes"] = float(returns.shape[0])
        row["train/updates"] = float(self.updates)
        row["time/rollout_s"] = t1 - t0
        row["time/update_s"] = t2 - t1
        return row

    def policy(self, greedy: bool, generator: torch.Generator | None = None) -> Policy:
        agents = self.agents

        @torch.no_grad()
        def act(obs: Tensor) -> tuple[Tensor, Tensor]:
            logits = agents.actor(agents.normalize(obs))
            probs = torch.softmax(logits, dim=-1)
            if greedy:
                return logits.argmax(-1), probs
            assert generator is not None, "a sampled policy needs its own generator"
            return sample(logits, generator), probs

        return act

    def parameters_finite(self) -> bool:
        return all(bool(torch.isfinite(p).all()) for p in self.agents.parameters())

    def state_dict(self) -> dict[str, Any]:
        return {
            "agents": self.agents.state_dict(),
            "target": self.target.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "replay": self.replay.state_dict(),
            "generator": self.generator.get_state(),
            "action_generator": self.action_generator.get_state().cpu(),
            "env": self.env.state_dict(),
            "iteration": self.iteration,
            "updates": self.updates,
        }

    def load_policy_state(self, state: dict[str, Any]) -> None:
        """Only what acting needs: the actors and the observation statistics."""
        load_parts(self.agents, state["agents"], ("actor.", "obs_norm."))

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.agents.load_state_dict(state["agents"])
        self.target.load_state_dict(state["target"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.replay.load_state_dict(state["replay"])
        self.generator.set_state(state["generator"])
        self.action_generator.set_state(state["action_generator"])
        self.env.load_state_dict(state["env"])
        self.iteration = int(state["iteration"])
        self.updates = int(state["updates"])


def make_trainer(env: BatchedEnv, cfg: MADDPGConfig, env_steps: int, seed: int) -> MADDPGTrainer:
    return MADDPGTrainer(env, cfg, env_steps, seed)
