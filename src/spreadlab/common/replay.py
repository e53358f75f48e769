"""Replay of whole episodes for the off-policy algorithms (IQL, VDN, QMIX, MADDPG).

simple_spread truncates every env at ``max_cycles``, and the off-policy trainers play exactly one
episode per env per iteration, so every stored episode has the same length T and the buffer is a
ring of ``[capacity, T, ...]`` tensors. Each episode keeps its T + 1 observations (the last one is
the truncated episode's final observation), so an n-step target can bootstrap from the state the
episode really reached, not from the next episode's first observation.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor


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
    rewards: Tensor, terminated: Tensor, step: Tensor, n: int, gamma: float
) -> tuple[Tensor, Tensor, Tensor]:
    """The n-step pieces of ``y = R + discount * Q(s_m)`` for transitions starting at ``step``.

    ``rewards [B, T, ...]`` and ``terminated [B, T]`` are each sampled transition's episode;
    ``step [B]`` its start. Returns ``R [B, ...] = sum_{k < m - t} gamma^k r_{t+k}``, the bootstrap
    index ``m [B] = min(t + n, T)`` (T: the episode's final observation, reached by truncation,
    which is bootstrapped from, not treated as an end) and ``discount [B] = gamma^(m - t)``, 0 where
    a true termination falls inside the window (no bootstrap past it; the rewards after it are
    not summed).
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
    discount = torch.where(alive, discount, torch.zeros_like(discount))
    return total, boot, discount
