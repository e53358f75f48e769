"""Replay of whole episodes for the off-policy algorithms (IQL, VDN, QMIX, MADDPG).

simple_spread truncates every env at ``max_cycles``, and the off-policy trainers play exactly one
episode per env per iteration, so every stored episode has the same length T and the buffer is a
ring of ``[capacity, T, ...]`` tensors. Each episode keeps its T + 1 observations (the last one is
the truncated episode's final observation), so an n-step target can bootstrap from the state the
episode really reached, not from the next episode's first observation.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from spreadlab.common import validation as check
from spreadlab.common.nets import ObservationInput, RunningNorm, all_finite, entity_order
from spreadlab.common.returns import episode_rows
from spreadlab.envs.spread import SpreadConfig
from spreadlab.roles import Role


@dataclass(frozen=True)
class ReplayConfig:
    """Settings every off-policy learner here shares (IQL, VDN, QMIX, MADDPG)."""

    ROLES: ClassVar[dict[str, Role]] = dict.fromkeys(
        (
            "num_envs",
            "hidden",
            "layers",
            "share_parameters",
            "agent_ids",
            "normalize_obs",
            "sort_entities",
            "normalize_rewards",
            "buffer_episodes",
        ),
        Role.FIXED,
    )
    """Keys a resumed run must keep (they shape the networks or the samples per iteration)."""

    num_envs: int = 64
    """Envs per iteration; each plays one whole episode per iteration."""
    hidden: int = 64
    """Width of each hidden layer of the agents' networks (ReLU)."""
    layers: int = 2
    """Hidden layers of the agents' networks."""
    share_parameters: bool = True
    """One network (of each kind) for all agents, told apart by an agent id; False: one per
    agent."""
    agent_ids: bool = True
    """Shared networks are told which agent they run for (a learned per-agent bias, the same
    function as a one-hot id input); false: one function for every agent, which also runs at
    another N (zero-shot transfer, with partial observability)."""
    normalize_obs: bool = True
    """Running mean/std normalisation of observations."""
    sort_entities: bool = True
    """Networks see the landmarks and the other agents nearest first instead of in index order
    (as IPPO's option of the same name); False: index order."""
    normalize_rewards: bool = True
    """Train on rewards divided by their running std (and, with ``center_rewards``, less their
    running mean: EPyMARL's ``standardise_rewards``)."""
    center_rewards: bool = True
    """With ``normalize_rewards``: subtract the running mean too. The mean of every reward seen so
    far lags the policy's current rewards, and with bootstrapping at the time limit that offset
    is summed over 1 / (1 - gamma) steps, so the targets drift while the policy improves; false:
    scale by the std only (the rewards keep their sign)."""
    bootstrap_truncation: bool = True
    """Bootstrap from the final observation where an episode is truncated (the time limit is not
    an end of the task); false: treat the time limit as the episode's end, as EPyMARL does on MPE
    (the last steps' targets sum the rewards left, nothing after). simple_spread's observation has
    no time in it, so with bootstrapping the values are those of a task 1 / (1 - gamma) steps long
    rather than of the 25 steps that are scored."""
    gamma: float = 0.99
    """Discount."""
    n_step: int = 3
    """Steps of reward summed before bootstrapping (1: one-step targets)."""
    buffer_episodes: int = 4000
    """Replay capacity in episodes (100,000 transitions at 25 steps)."""
    batch_size: int = 512
    """Transitions per gradient step."""
    updates_per_iteration: int = 8
    """Gradient steps after each iteration's episodes."""
    learning_starts: int = 256
    """Episodes in the replay before the first gradient step."""
    target_tau: float = 0.01
    """Polyak step of the target networks toward the online ones, per gradient step."""
    max_grad_norm: float | None = 10.0
    """Gradient-norm clip; None for no clipping."""

    def __post_init__(self) -> None:
        check.at_least(
            self,
            ("num_envs", "hidden", "n_step", "buffer_episodes", "batch_size",
             "updates_per_iteration"),
            1,
        )  # fmt: skip
        check.at_least(self, ("layers", "learning_starts"), 0)
        check.positive(self, ("target_tau",))
        check.in_unit_interval(self, ("gamma", "target_tau"))
        if self.max_grad_norm is not None and not self.max_grad_norm > 0:
            raise ValueError(f"max_grad_norm must be > 0 or none, got {self.max_grad_norm}")
        # A replay must hold one iteration's episodes and fill up to learning_starts (else a run
        # would overwrite episodes it is still writing, or never train).
        if self.buffer_episodes < self.num_envs:
            raise ValueError(
                f"buffer_episodes must be >= num_envs ({self.num_envs}), got {self.buffer_episodes}"
            )
        if self.learning_starts > self.buffer_episodes:
            raise ValueError(
                f"learning_starts must be <= buffer_episodes ({self.buffer_episodes}), "
                f"got {self.learning_starts}"
            )


class ReplayAgents(ObservationInput, nn.Module):
    """What the off-policy learners' networks share: the observation input (``ObservationInput``:
    entity order, running normalisation) and, with ``normalize_rewards``, the running statistics
    that standardise the rewards they train on. Subclasses add the networks."""

    def __init__(self, env_cfg: SpreadConfig, cfg: ReplayConfig) -> None:
        super().__init__()
        self.obs_norm = RunningNorm(env_cfg.obs_dim) if cfg.normalize_obs else None
        self.order = entity_order(env_cfg, cfg.sort_entities)
        # One mean and std over every agent's reward, not clipped (a reward is not an outlier).
        self.reward_norm = RunningNorm(1, clip=math.inf) if cfg.normalize_rewards else None
        self.center_rewards = cfg.center_rewards

    def scale_rewards(self, rewards: Tensor) -> Tensor:
        """Rewards ``[..., N]`` as the losses see them: standardised (or divided by the std only,
        without ``center_rewards``), or as they are."""
        norm = self.reward_norm
        if norm is None:
            return rewards
        if self.center_rewards:
            return norm(rewards.unsqueeze(-1)).squeeze(-1)
        return rewards / torch.sqrt(norm.var.to(rewards.dtype) + norm.eps)

    def update_reward_norm(self, rewards: Tensor) -> None:
        """Merge collected rewards ``[..., N]`` into the statistics (if any)."""
        if self.reward_norm is not None:
            self.reward_norm.update(rewards.reshape(-1, 1))


class EpisodeReplay:
    """A ring buffer of ``capacity`` episodes of ``t_len`` steps, ``n_agents`` agents each."""

    def __init__(
        self, capacity: int, t_len: int, n_agents: int, obs_dim: int, device: torch.device
    ) -> None:
        self.capacity = capacity
        self.t_len = t_len
        self.obs = torch.zeros(capacity, t_len + 1, n_agents, obs_dim, device=device)
        self.actions = torch.zeros(capacity, t_len, n_agents, dtype=torch.int64, device=device)
        self.rewards = torch.zeros(capacity, t_len, n_agents, device=device)
        self.terminated = torch.zeros(capacity, t_len, dtype=torch.bool, device=device)
        self.size = 0
        self.cursor = 0

    def add(self, obs: Tensor, actions: Tensor, rewards: Tensor, terminated: Tensor) -> None:
        """Store E episodes: ``obs [E, T+1, N, D]``, ``actions``/``rewards`` ``[E, T, N]``,
        ``terminated [E, T]``; the oldest are overwritten once the ring is full."""
        count = obs.shape[0]
        index = (self.cursor + torch.arange(count, device=self.obs.device)) % self.capacity
        self.obs[index] = obs.to(self.obs.dtype)
        self.actions[index] = actions
        self.rewards[index] = rewards.to(self.rewards.dtype)
        self.terminated[index] = terminated
        self.cursor = (self.cursor + count) % self.capacity
        self.size = min(self.size + count, self.capacity)

    def sample(self, batch: int, generator: torch.Generator) -> tuple[Tensor, Tensor]:
        """Uniform transitions: ``(episode [B], step [B])`` indices (on the buffer's device)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        flat = torch.randint(0, self.size * self.t_len, (batch,), generator=generator)
        flat = flat.to(self.obs.device)
        return flat // self.t_len, flat % self.t_len

    def state_dict(self) -> dict[str, Any]:
        """The filled part only (a checkpoint of a young buffer stays small)."""
        n = self.size
        return {
            "obs": self.obs[:n].clone(),
            "actions": self.actions[:n].clone(),
            "rewards": self.rewards[:n].clone(),
            "terminated": self.terminated[:n].clone(),
            "size": n,
            "cursor": self.cursor,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        n = int(state["size"])
        if n > self.capacity or state["obs"].shape[1:] != self.obs.shape[1:]:
            raise ValueError(
                f"replay buffer of {tuple(state['obs'].shape)} does not fit "
                f"[{self.capacity}, {', '.join(map(str, self.obs.shape[1:]))}]"
            )
        self.obs[:n] = state["obs"].to(self.obs.device)
        self.actions[:n] = state["actions"].to(self.obs.device)
        self.rewards[:n] = state["rewards"].to(self.obs.device)
        self.terminated[:n] = state["terminated"].to(self.obs.device)
        self.size = n
        self.cursor = int(state["cursor"])


def nstep_targets(
    rewards: Tensor,
    terminated: Tensor,
    step: Tensor,
    n: int,
    gamma: float,
    bootstrap_truncation: bool = True,
) -> tuple[Tensor, Tensor, Tensor]:
    """The n-step pieces of ``y = R + discount * Q(s_m)`` for transitions starting at ``step``.

    ``rewards [B, T, ...]`` and ``terminated [B, T]`` are each sampled transition's episode;
    ``step [B]`` its start. Returns ``R [B, ...] = sum_{k < m - t} gamma^k r_{t+k}``, the bootstrap
    index ``m [B] = min(t + n, T)`` (T: the episode's final observation, reached by truncation,
    which is bootstrapped from, not treated as an end) and ``discount [B] = gamma^(m - t)``, 0 where
    a true termination falls inside the window (no bootstrap past it; the rewards after it are
    not summed), and, without ``bootstrap_truncation``, where the window reaches the time limit
    (the truncation is then an end too).
    """
    b, t_len = rewards.shape[:2]
    rows = torch.arange(b, device=rewards.device)
    total = torch.zeros_like(rewards[:, 0])
    alive = torch.ones(b, dtype=torch.bool, device=rewards.device)
    discount = torch.ones(b, dtype=rewards.dtype, device=rewards.device)
    for k in range(n):
        t = step + k
        inside = alive & (t < t_len)
        safe = t.clamp_max(t_len - 1)
        scale = torch.where(inside, discount, torch.zeros_like(discount))
        total = total + scale.view(b, *[1] * (rewards.dim() - 2)) * rewards[rows, safe]
        discount = torch.where(inside, discount * gamma, discount)
        alive = alive & ~(inside & terminated[rows, safe])
    boot = (step + n).clamp_max(t_len)
    if not bootstrap_truncation:
        alive = alive & (step + n < t_len)
    discount = torch.where(alive, discount, torch.zeros_like(discount))
    return total, boot, discount


class ReplayTrainer:
    """What the off-policy trainers share: one whole episode per env per iteration into an
    ``EpisodeReplay``, the replay-sampling and action generators, the counters, and their part
    of ``state_dict``. Subclasses build their networks as ``agents`` (a ``ReplayAgents``) and
    implement the updates."""

    agents: ReplayAgents

    def __init__(self, env: Any, cfg: Any, env_steps: int, seed: int, name: str) -> None:
        if env.config.continuous_actions:
            raise ValueError(f"env.continuous_actions must be false for {name} (discrete actions)")
        self.env = env
        self.cfg = cfg
        self.name = name
        self.t_len = env.config.max_cycles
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

    def collect(self, act: Callable[[Tensor], Tensor]) -> Tensor:
        """One episode in every env with ``act(obs) -> actions``, stored in the replay (and the
        running statistics updated); returns the per-agent returns ``[E, N]``."""
        env = self.env
        obs = env.observations()
        obs_l, act_l, rew_l, term_l, trunc_l = [], [], [], [], []
        with torch.no_grad():
            for _ in range(self.t_len):
                actions = act(obs)
                obs_l.append(obs)
                act_l.append(actions)
                obs, reward, terminated, truncated, info = env.step(actions)
                rew_l.append(reward)
                term_l.append(terminated)
                trunc_l.append(truncated)
            obs_l.append(info["final_obs"])
        # Checked once the episode is over, not at every step (each check waits for the device).
        terminations, truncations = torch.stack(term_l, 1), torch.stack(trunc_l, 1)  # [E, T]
        if bool((terminations | truncations)[:, :-1].any()):
            raise RuntimeError(f"an episode ended early: {self.name} needs whole episodes")
        if not bool(truncations[:, -1].all()):
            raise RuntimeError("envs out of step: every env must end its episode together")
        episodes = torch.stack(obs_l, 1)  # [E, T+1, N, D]
        rewards = torch.stack(rew_l, 1)
        self.replay.add(episodes, torch.stack(act_l, 1), rewards, terminations)
        self.agents.update_obs_norm(episodes[:, 1:])  # targets use the online statistics
        self.agents.update_reward_norm(rewards)
        return rewards.sum(1)

    loss_names: tuple[str, ...] = ()
    """Names of the values ``update`` returns (logged as ``loss/<name>``, means per iteration)."""

    def behaviour(self) -> tuple[Callable[[Tensor], Tensor], dict[str, float]]:
        """The exploring policy of this iteration, ``obs -> actions``, and rows that describe it
        (e.g. ``train/epsilon``)."""
        raise NotImplementedError

    def update(self) -> Tensor:
        """One gradient step of every network on a replayed batch; ``loss_names`` values."""
        raise NotImplementedError

    def iterate(self) -> dict[str, float]:
        """One episode in every env, then ``updates_per_iteration`` updates once the replay
        holds ``learning_starts`` episodes; returns the iteration's rows."""
        cfg = self.cfg
        act, row = self.behaviour()
        t0 = time.perf_counter()
        returns = self.collect(act)
        t1 = time.perf_counter()
        if self.replay.size >= max(1, cfg.learning_starts):
            sums = torch.zeros(len(self.loss_names), device=self.env.device)
            for _ in range(cfg.updates_per_iteration):
                sums += self.update()
                self.updates += 1
            means = (sums / cfg.updates_per_iteration).tolist()
            row.update({f"loss/{k}": v for k, v in zip(self.loss_names, means, strict=True)})
        t2 = time.perf_counter()
        self.iteration += 1
        row.update(episode_rows(returns))
        row["train/updates"] = float(self.updates)
        row["time/rollout_s"] = t1 - t0
        row["time/update_s"] = t2 - t1
        return row

    def parts(self) -> dict[str, Any]:
        """The networks and optimisers a checkpoint holds, by name (each has ``state_dict``)."""
        raise NotImplementedError

    def parameters_finite(self) -> bool:
        modules = [m for m in self.parts().values() if isinstance(m, torch.nn.Module)]
        return all_finite(p for m in modules for p in m.parameters())

    def state_dict(self) -> dict[str, Any]:
        return {
            **{name: part.state_dict() for name, part in self.parts().items()},
            **self.base_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name, part in self.parts().items():
            part.load_state_dict(state[name])
        self.load_base_state(state)

    def base_state(self) -> dict[str, Any]:
        return {
            "replay": self.replay.state_dict(),
            "generator": self.generator.get_state(),
            "action_generator": self.action_generator.get_state().cpu(),
            "env": self.env.state_dict(),
            "iteration": self.iteration,
            "updates": self.updates,
        }

    def load_base_state(self, state: dict[str, Any]) -> None:
        self.replay.load_state_dict(state["replay"])
        self.generator.set_state(state["generator"])
        self.action_generator.set_state(state["action_generator"])
        self.env.load_state_dict(state["env"])
        self.iteration = int(state["iteration"])
        self.updates = int(state["updates"])
