"""Networks shared by the algorithms: per-agent MLPs that run all N agents in one call.

``GroupedMLP`` keeps one set of weights per group: a single group is parameter sharing (every agent
uses the same weights, told apart by an agent-id input), N groups are independent networks (as the
paper's IPPO: no sharing). Either way a forward pass takes ``[B, N, in]`` and returns
``[B, N, out]`` with one batched matrix product per layer, not a Python loop over agents.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}


class GroupedLinear(nn.Module):
    """``y[b, i] = x[b, i] @ W[g(i)] + c[g(i)]`` with ``g(i) = 0`` (shared) or ``i`` (per agent)."""

    def __init__(self, groups: int, n_in: int, n_out: int, gain: float = math.sqrt(2)) -> None:
        super().__init__()
        self.groups = groups
        self.weight = nn.Parameter(torch.empty(groups, n_in, n_out))
        self.bias = nn.Parameter(torch.zeros(groups, 1, n_out))
        for g in range(groups):  # orthogonal init, as CleanRL/SB3 PPO (Engstrom et al. 2020)
            nn.init.orthogonal_(self.weight.data[g].T, gain=gain)

    def forward(self, x: Tensor) -> Tensor:
        if self.groups == 1:
            return x @ self.weight[0] + self.bias[0]
        # [B, N, in] -> [N, B, in] @ [N, in, out] -> [N, B, out] -> [B, N, out]
        return torch.baddbmm(self.bias, x.transpose(0, 1), self.weight).transpose(0, 1)


class GroupedMLP(nn.Module):
    """``in -> hidden x layers (activation) -> out``, per group; the last layer's gain is set by
    the caller (0.01 for policy logits, 1 for values, as in the PPO implementation details)."""

    def __init__(
        self,
        groups: int,
        n_in: int,
        n_out: int,
        hidden: int,
        layers: int,
        activation: str = "tanh",
        out_gain: float = 1.0,
    ) -> None:
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(
                f"activation must be one of {', '.join(ACTIVATIONS)}, got {activation!r}"
            )
        blocks: list[nn.Module] = []
        width = n_in
        for _ in range(layers):
            blocks += [GroupedLinear(groups, width, hidden), ACTIVATIONS[activation]()]
            width = hidden
        blocks.append(GroupedLinear(groups, width, n_out, gain=out_gain))
        self.net = nn.Sequential(*blocks)

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class RunningNorm(nn.Module):
    """Running mean and variance of features (Welford/Chan merge), for observation normalisation.

    Stored as buffers, so they travel with ``state_dict`` into checkpoints.
    """

    mean: Tensor
    var: Tensor
    count: Tensor

    def __init__(self, size: int, clip: float = 10.0, eps: float = 1e-8) -> None:
        super().__init__()
        self.clip = clip
        self.eps = eps
        self.register_buffer("mean", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("var", torch.ones(size, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(0.0, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: Tensor) -> None:
        """Merge a batch ``[..., size]`` into the statistics."""
        flat = x.reshape(-1, x.shape[-1]).to(torch.float64)
        n = float(flat.shape[0])
        batch_mean, batch_var = flat.mean(0), flat.var(0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        self.mean += delta * n / total
        self.var = (
            self.var * self.count + batch_var * n + delta**2 * self.count * n / total
        ) / total
        self.count = total

    def forward(self, x: Tensor) -> Tensor:
        mean = self.mean.to(x.dtype)
        std = torch.sqrt(self.var.to(x.dtype) + self.eps)
        return ((x - mean) / std).clamp(-self.clip, self.clip)
