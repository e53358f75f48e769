"""Sampling actions from a policy's probabilities with an explicit generator (so a checkpoint can
capture it and evaluation cannot disturb it)."""

from __future__ import annotations

import torch
from torch import Tensor

from spreadlab.envs.config import N_ACTIONS


def sample(logits: Tensor, generator: torch.Generator) -> Tensor:
    """Categorical sample ``[B, N]`` from logits ``[B, N, 5]`` with an explicit generator (so a
    checkpoint can capture it and evaluation cannot disturb it): by inverting the cumulative
    distribution at one uniform draw per agent (cheaper than ``torch.multinomial``).
    The draw is scaled by the total so float rounding of the sum never favours the last action,
    and ``<=`` never picks an action of probability 0."""
    return sample_weights(torch.softmax(logits, dim=-1), generator)


def sample_weights(weights: Tensor, generator: torch.Generator) -> Tensor:
    """``sample`` from action weights ``[B, N, 5]`` proportional to the probabilities (they need
    not sum to 1: the draw is scaled by their total), e.g. ``exp`` of log-probabilities the
    caller has already (the rollout's: ATen's ``softmax`` over 5 actions costs many ``exp``)."""
    cdf = weights.cumsum(-1)
    u = torch.rand((*weights.shape[:-1], 1), generator=generator, device=weights.device)
    return (cdf <= u * cdf[..., -1:]).sum(-1).clamp_max(N_ACTIONS - 1)
