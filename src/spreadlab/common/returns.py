"""Advantages and returns, with time-limit truncation handled as SB3 and Pardo et al. (2018) do.

simple_spread episodes end only by truncation, so a value target must bootstrap from the value of
the episode's *final* observation (``info["final_obs"]``), not from the first observation of the
next episode (which the env returns after an auto-reset), and not from zero.
"""

from __future__ import annotations

import torch
from torch import Tensor


def gae(
    rewards: Tensor,
    values: Tensor,
    next_values: Tensor,
    terminated: Tensor,
    episode_end: Tensor,
    gamma: float,
    lam: float,
) -> tuple[Tensor, Tensor]:
    """Generalized advantage estimation (Schulman et al. 2016, Eq. 16), shapes ``[T, ...]``.

    ``next_values[t]`` is V of the state reached by step t (for a step that ended an episode: of its
    final observation). ``terminated`` zeroes that bootstrap (a true end); ``episode_end`` (ended by
    termination *or* truncation) stops the recursion from leaking into the next episode. With
    ``lam = 1`` this is the discounted Monte Carlo return (bootstrapped at truncation) minus V.

    Returns ``(advantages, returns)`` with ``returns = advantages + values``.
    """
    not_terminal = 1.0 - terminated.to(values.dtype)
    carry_on = 1.0 - episode_end.to(values.dtype)
    deltas = rewards + gamma * next_values * not_terminal - values
    advantages = torch.empty_like(values)
    running = torch.zeros_like(values[0])
    for t in range(rewards.shape[0] - 1, -1, -1):
        running = deltas[t] + gamma * lam * carry_on[t] * running
        advantages[t] = running
    return advantages, advantages + values


def discounted_returns(
    rewards: Tensor,
    next_values: Tensor,
    terminated: Tensor,
    episode_end: Tensor,
    gamma: float,
) -> Tensor:
    """Monte Carlo discounted returns ``G_t = r_t + gamma * G_{t+1}`` within each episode, shapes
    ``[T, ...]``. Where an episode ends the tail is ``gamma * V(final)`` unless ``terminated``
    (the paper's plain returns mark every end terminal); where the rollout stops mid-episode the
    tail is ``gamma * next_values[T-1]``."""
    not_terminal = 1.0 - terminated.to(rewards.dtype)
    carry_on = 1.0 - episode_end.to(rewards.dtype)
    out = torch.empty_like(rewards)
    # A rollout that stops mid-episode bootstraps from V of the state it reached, as GAE does.
    running = next_values[-1].clone()
    for t in range(rewards.shape[0] - 1, -1, -1):
        tail = carry_on[t] * running + (1.0 - carry_on[t]) * next_values[t] * not_terminal[t]
        running = rewards[t] + gamma * tail
        out[t] = running
    return out


def episode_rows(returns: Tensor) -> dict[str, float]:
    """The ``train/`` rows of the episodes an iteration finished, per-agent returns ``[K, N]``:
    team and agent return (means over the episodes), each agent's, and the episode count."""
    per_agent = returns.mean(0).tolist()
    row = {
        "train/team_return": sum(per_agent),
        "train/agent_return": sum(per_agent) / len(per_agent),
    }
    for i, value in enumerate(per_agent):
        row[f"train/agent_return/{i}"] = value
    row["train/episodes"] = float(returns.shape[0])
    return row
