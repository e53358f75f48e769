"""Networks shared by the algorithms: per-agent MLPs that run all N agents in one call.

``GroupedMLP`` keeps one set of weights per group: a single group is parameter sharing (every agent
uses the same weights, told apart by an agent id), N groups are independent networks (as the
paper's IPPO: no sharing). Either way a forward pass takes ``[B, N, in]`` (or ``[B, in]``, one input
for all agents) and returns ``[B, N, out]`` with one matrix product per layer, not a Python loop
over agents.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any

import torch
from torch import Tensor, nn

from spreadlab.envs.spread import SpreadConfig


class _SigmoidTanh(torch.autograd.Function):
    """``tanh(x) = 2 sigmoid(2x) - 1`` with tanh's own backward, ``g (1 - y^2)`` from the output
    (one tensor kept per layer for the backward pass): tanh to float32 rounding (tested). One
    form for eager and compiled runs; on the CPU ATen's tanh and the compiler's own were slower
    (docs/performance.md, "What the speed work kept")."""

    @staticmethod
    def forward(x: Tensor) -> Tensor:
        y = x * 2.0  # then in place (in place on sigmoid's own output was slower)
        return y.sigmoid_().mul_(2.0).sub_(1.0)

    @staticmethod
    def setup_context(ctx: Any, inputs: tuple[Tensor], output: Tensor) -> None:
        ctx.save_for_backward(output)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> Tensor:
        (y,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(grad, y)


def tanh(x: Tensor) -> Tensor:
    """tanh for the networks' hidden layers (``_SigmoidTanh``); ``torch.func.grad`` takes it."""
    return _SigmoidTanh.apply(x)


class Tanh(nn.Module):
    """``tanh`` (above) as a layer."""

    def forward(self, x: Tensor) -> Tensor:
        return tanh(x)


ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": Tanh, "relu": nn.ReLU}


class GroupedLinear(nn.Module):
    """``y[b, i] = x[b, i] @ W[g(i)] + c[g(i)] (+ e[i])`` with ``g(i) = 0`` (shared) or ``i`` (per
    agent).

    ``agent_ids = N`` tells a shared layer which agent it runs for. It is the same function as
    appending a one-hot agent id to the input (``onehot(i) @ W_id`` is row ``i`` of ``W_id``), kept
    as a learned per-agent bias ``e[i]`` so no id columns are concatenated or multiplied.

    ``x`` is ``[B, N, in]``, or ``[B, in]`` when every agent gets the same input (a centralised
    critic's global state): then the product is computed once per row, not once per agent.
    """

    def __init__(
        self, groups: int, n_in: int, n_out: int, gain: float = math.sqrt(2), agent_ids: int = 0
    ) -> None:
        super().__init__()
        self.groups = groups
        self.weight = nn.Parameter(torch.empty(groups, n_in, n_out))
        self.bias = nn.Parameter(torch.zeros(groups, 1, n_out))
        self.agent_bias = nn.Parameter(torch.empty(agent_ids, n_out)) if agent_ids else None
        for g in range(groups):  # orthogonal init, as CleanRL/SB3 PPO (Engstrom et al. 2020)
            full = torch.empty(n_out, n_in + agent_ids)  # the id rows as if they were inputs
            nn.init.orthogonal_(full, gain=gain)
            self.weight.data[g] = full[:, :n_in].T
            if self.agent_bias is not None:
                self.agent_bias.data.copy_(full[:, n_in:].T)

    def forward(self, x: Tensor) -> Tensor:
        g, n_in, n_out = self.weight.shape
        # The bias is added to a view of the product, not inside it (addmm): compiled, the add
        # joins the loop that reads the product next (the activation, the loss), where ATen's
        # addmm on the CPU would first copy the broadcast bias into its output, a whole pass;
        # the view keeps the compiler's own mm + add -> addmm rewrite off.
        if x.dim() == 2:  # one input for every agent: [B, in] -> [B, G, out]
            w = self.weight.transpose(0, 1).reshape(n_in, g * n_out)
            y = torch.mm(x, w).view(x.shape[0], g, n_out) + self.bias.view(1, g, n_out)
        elif self.groups == 1:
            rows = x.reshape(-1, n_in)
            y = torch.mm(rows, self.weight[0]).view(*x.shape[:-1], n_out) + self.bias[0, 0]
        else:  # [B, N, in] -> [N, B, in] @ [N, in, out] -> [N, B, out] -> [B, N, out]
            y = (torch.bmm(x.transpose(0, 1), self.weight) + self.bias).transpose(0, 1)
        return y if self.agent_bias is None else y + self.agent_bias


class GroupedMLP(nn.Module):
    """``in -> hidden x layers (activation) -> out``, per group; the last layer's gain is set by
    the caller (0.01 for policy logits, 1 for values, as in the PPO implementation details).
    ``agent_ids`` goes to the first layer (see ``GroupedLinear``)."""

    def __init__(
        self,
        groups: int,
        n_in: int,
        n_out: int,
        hidden: int,
        layers: int,
        activation: str = "tanh",
        out_gain: float = 1.0,
        agent_ids: int = 0,
    ) -> None:
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(
                f"activation must be one of {', '.join(ACTIVATIONS)}, got {activation!r}"
            )
        blocks: list[nn.Module] = []
        width = n_in
        for layer in range(layers):
            ids = agent_ids if layer == 0 else 0
            blocks += [
                GroupedLinear(groups, width, hidden, agent_ids=ids),
                ACTIVATIONS[activation](),
            ]
            width = hidden
        ids = agent_ids if layers == 0 else 0
        blocks.append(GroupedLinear(groups, width, n_out, gain=out_gain, agent_ids=ids))
        self.net = nn.Sequential(*blocks)

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


def column_major(module: nn.Module) -> nn.Module:
    """Store each ``GroupedLinear`` weight of ``module`` (``[in, out]`` per group) as ``[out, in]``
    in memory, nn.Linear's layout; the same values and shapes. With MKL on the CPU the products
    with few outputs (logits, values) and the weight gradients run faster so (a gradient follows
    its weight's layout). Not bit-equal to the row-major products: IPPO/MAPPO
    use it (their learning checked alike, docs/performance.md); the other learners keep
    row-major."""
    for layer in module.modules():
        if isinstance(layer, GroupedLinear):
            stored = layer.weight.detach().transpose(1, 2).contiguous().transpose(1, 2)
            layer.weight = nn.Parameter(stored)
    return module


def state_like_parameters(optimizer: torch.optim.Optimizer) -> None:
    """Lay each of ``optimizer``'s state tensors out in memory as its parameter is (a checkpoint
    from before ``column_major`` holds them row-major). Fused Adam walks a parameter and its
    state in memory order: a state laid out otherwise would mix up its elements without a word."""
    for group in optimizer.param_groups:
        for p in group["params"]:
            state = optimizer.state.get(p, {})
            for key, value in state.items():
                laid_out_otherwise = isinstance(value, Tensor) and value.stride() != p.stride()
                if laid_out_otherwise and value.shape == p.shape:
                    state[key] = torch.empty_like(p).copy_(value)


def agent_groups(n_agents: int, share_parameters: bool, agent_ids: bool) -> tuple[int, int]:
    """``(groups, agent_ids)`` of a ``GroupedMLP`` for N agents: shared weights are one group,
    told which agent they run for when ``agent_ids``; independent weights are N groups, which
    know their agent already and get no id."""
    return (1, n_agents if agent_ids else 0) if share_parameters else (n_agents, 0)


Moments = Callable[[Tensor], tuple[Tensor, Tensor]]
"""Rows ``[B, D]`` -> their mean and (biased) variance ``[D]``, ``[D]``, in float64."""


def float64_moments(flat: Tensor) -> tuple[Tensor, Tensor]:
    """A ``Moments`` computed in float64. Compiled, the conversion is fused into the reduction
    (no float64 copy of the batch): on the CPU faster than ``float32_moments``, and exact to
    float64 rounding."""
    var, mean = torch.var_mean(flat.to(torch.float64), 0, unbiased=False)
    return mean, var


def float32_moments(flat: Tensor) -> tuple[Tensor, Tensor]:
    """A ``Moments`` from ``torch.var_mean`` on a float32 batch (which accumulates in float64 on
    the CPU): within float32 rounding of ``float64_moments``, and eager much faster than it (no
    float64 copy)."""
    var, mean = torch.var_mean(flat, 0, unbiased=False)
    return mean.double(), var.double()


class RunningNorm(nn.Module):
    """Running mean and variance of features (Welford/Chan merge), for observation normalisation.

    Stored as buffers, so they travel with ``state_dict`` into checkpoints.
    """

    mean: Tensor
    var: Tensor
    count: Tensor

    def __init__(
        self, size: int, clip: float = 10.0, eps: float = 1e-8, float32_moments: bool = False
    ) -> None:
        super().__init__()
        self.clip = clip
        self.eps = eps
        self.float32_moments = float32_moments
        """A float32 batch's mean and variance by ``float32_moments`` instead of on a float64
        copy (unless ``update`` is given its own ``moments``): within float32 rounding, and the
        copy took several times longer at the rollouts of ``preset=wide``. IPPO/MAPPO use it;
        False keeps the other learners' statistics bit for bit."""
        self.register_buffer("mean", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("var", torch.ones(size, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(0.0, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: Tensor, moments: Moments | None = None) -> None:
        """Merge a batch ``[..., size]`` into the statistics; ``moments`` computes the batch's
        (e.g. ``float64_moments`` compiled)."""
        flat = x.reshape(-1, x.shape[-1])
        n = float(flat.shape[0])
        if moments is None and self.float32_moments and flat.dtype == torch.float32:
            moments = float32_moments
        if moments is not None:
            batch_mean, batch_var = moments(flat)
        else:
            flat = flat.to(torch.float64)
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


def nearest_first(xy: Tensor) -> Tensor:
    """Entities' relative positions ``[..., K, 2]`` reordered nearest first, ties in listed order.

    For a few entities (2 to 8) by a sorting network: odd-even transposition, K rounds of swaps
    of adjacent entities where the first is strictly farther, so equally near ones never cross
    (stable). Its ``where``s are elementwise, so a compiled pass fuses the whole sort into one
    loop with what surrounds it (a sort and a gather are separate kernels whose indices the
    compiler reads back one at a time). More entities: a gather by ``argsort(stable=True)``. The
    same entries either way (copies, no arithmetic), for finite distances: NaN has no place in
    this order."""
    dist = (xy * xy).sum(-1)  # [..., K]
    count = dist.shape[-1]
    if not 2 <= count <= 8:
        order = dist.argsort(dim=-1, stable=True)
        return xy.gather(-2, order.unsqueeze(-1).expand_as(xy))
    keys, rows = list(dist.unbind(-1)), list(xy.unbind(-2))
    for round_ in range(count):
        for i in range(round_ % 2, count - 1, 2):
            swap = keys[i] > keys[i + 1]
            keys[i], keys[i + 1] = (torch.where(swap, keys[i + 1], keys[i]),
                                    torch.where(swap, keys[i], keys[i + 1]))  # fmt: skip
            turn = swap.unsqueeze(-1)
            rows[i], rows[i + 1] = (torch.where(turn, rows[i + 1], rows[i]),
                                    torch.where(turn, rows[i], rows[i + 1]))  # fmt: skip
    return torch.stack(rows, dim=-2)


class EntityOrder:
    """Reorders an observation's entity slots nearest first: the landmarks' relative positions by
    their distance, and the other agents' likewise (``sort_entities``).

    simple_spread lists landmarks and other agents in index order, so "the landmark in slot 0"
    is a different landmark for every agent and every episode; sorted, slot 0 is always the
    nearest. It is the same information (a permutation of the entries), the order mpe2's
    k-nearest view uses with k = all (checked against ``SpreadEnv`` with that view). Slots an
    env view already sorts (partial observability) are left as they are; the comm slots of
    simple_spread's silent agents are always zero and stay where they are.
    """

    def __init__(self, env_cfg: SpreadConfig) -> None:
        self.landmarks = env_cfg.num_landmarks if env_cfg.num_landmark_neighbors is None else 0
        self.others = env_cfg.n_agents - 1 if env_cfg.num_agent_neighbors is None else 0
        self.other_start = 4 + 2 * env_cfg.observed_landmarks
        self.motion_start = (
            env_cfg.obs_dim - 2 * env_cfg.observed_landmarks
            if env_cfg.observe_landmark_velocity else None
        )  # fmt: skip
        """Where the landmarks' velocities begin (``observe_landmark_velocity``; None: absent):
        they move with their landmarks."""

    @property
    def active(self) -> bool:
        return self.landmarks > 1 or self.others > 1

    def __call__(self, obs: Tensor) -> Tensor:
        """``[..., D] -> [..., D]``, the same entries reordered."""
        if not self.active:
            return obs
        out = obs.clone()
        if self.motion_start is not None and self.landmarks > 1:
            self._sort_moving_landmarks(obs, out)
        for start, count in ((4, self.landmarks), (self.other_start, self.others)):
            if count > 1 and not (start == 4 and self.motion_start is not None):
                stop = start + 2 * count
                xy = obs[..., start:stop].unflatten(-1, (count, 2))  # [..., count, 2]
                out[..., start:stop] = nearest_first(xy).flatten(-2)
        return out

    def _sort_moving_landmarks(self, obs: Tensor, out: Tensor) -> None:
        """Landmarks nearest first into ``out``, each velocity in its landmark's new slot."""
        count, start, motion = self.landmarks, 4, self.motion_start
        assert motion is not None
        xy = obs[..., start : start + 2 * count].unflatten(-1, (count, 2))
        vel = obs[..., motion : motion + 2 * count].unflatten(-1, (count, 2))
        order = (xy * xy).sum(-1).argsort(dim=-1, stable=True).unsqueeze(-1).expand_as(xy)
        out[..., start : start + 2 * count] = xy.gather(-2, order).flatten(-2)
        out[..., motion : motion + 2 * count] = vel.gather(-2, order).flatten(-2)


class ObservationInput:
    """What every algorithm's networks do to an observation first (a mixin for the module that
    holds them, with ``obs_norm`` and ``order`` attributes): float32 (whatever the env computes
    in), entities nearest first (``order``), running normalisation (``obs_norm``)."""

    obs_norm: RunningNorm | None
    order: EntityOrder | None
    position_scale: float | None = None
    """The agent's own position is multiplied by this (0: left out; None: as the env gives it)."""

    def prepare(self, obs: Tensor) -> Tensor:
        obs = obs.to(torch.float32)
        if self.position_scale is not None:  # [vel, pos, ...]: a new tensor, never the env's
            obs = torch.cat((obs[..., :2], obs[..., 2:4] * self.position_scale, obs[..., 4:]), -1)
        return obs if self.order is None else self.order(obs)

    def normalize(self, obs: Tensor) -> Tensor:
        return self.scale(self.prepare(obs))

    def scale(self, prepared: Tensor) -> Tensor:
        """The running normalisation of an observation ``prepare`` gave."""
        return prepared if self.obs_norm is None else self.obs_norm(prepared)

    def update_obs_norm(
        self, obs: Tensor, prepared: bool = False, moments: Moments | None = None
    ) -> None:
        """Merge raw observations ``[..., D]`` (or ones ``prepare`` gave: ``prepared``) into the
        normalisation statistics (if any), their moments from ``moments`` if given."""
        if self.obs_norm is not None:
            self.obs_norm.update(obs if prepared else self.prepare(obs), moments)


def entity_order(env_cfg: SpreadConfig, enabled: bool) -> EntityOrder | None:
    order = EntityOrder(env_cfg) if enabled else None
    return order if order is not None and order.active else None


class ValueNorm(nn.Module):
    """Running statistics of value targets, so a critic learns standardised values (Yu et al.
    2022, MAPPO's "value normalization"): the critic outputs ``(v - mean) / std`` and its loss
    compares that with the standardised return.

    Debiased exponential moving averages of the mean and the mean square (``beta`` per
    ``update``), so the statistics follow the returns as the policy improves instead of freezing
    as a cumulative average would. Buffers, so they travel in checkpoints.
    """

    mean: Tensor
    mean_sq: Tensor
    weight: Tensor

    def __init__(self, beta: float = 0.99, eps: float = 1e-5) -> None:
        super().__init__()
        self.beta = beta
        self.eps = eps
        self.register_buffer("mean", torch.tensor(0.0, dtype=torch.float64))
        self.register_buffer("mean_sq", torch.tensor(0.0, dtype=torch.float64))
        self.register_buffer("weight", torch.tensor(0.0, dtype=torch.float64))

    @torch.no_grad()
    def update(self, targets: Tensor) -> None:
        x = targets.detach().to(torch.float64)
        b = self.beta
        self.mean.mul_(b).add_((1 - b) * x.mean())
        self.mean_sq.mul_(b).add_((1 - b) * x.pow(2).mean())
        self.weight.mul_(b).add_(1 - b)

    def stats(self) -> tuple[Tensor, Tensor]:
        """Debiased mean and standard deviation (0 and 1 before the first update); no host
        synchronisation, so it costs nothing extra on a GPU."""
        seen = self.weight > 0
        weight = torch.where(seen, self.weight, torch.ones_like(self.weight))
        mean = self.mean / weight
        var = (self.mean_sq / weight - mean**2).clamp(min=self.eps)
        return mean, torch.where(seen, var.sqrt(), torch.ones_like(var))

    def normalize(self, values: Tensor) -> Tensor:
        mean, std = self.stats()
        return (values - mean.to(values.dtype)) / std.to(values.dtype)

    def denormalize(self, values: Tensor) -> Tensor:
        mean, std = self.stats()
        return values * std.to(values.dtype) + mean.to(values.dtype)


def load_parts(module: nn.Module, state: dict[str, Tensor], prefixes: tuple[str, ...]) -> None:
    """Load the entries of ``state`` under ``prefixes`` into ``module`` (strictly: each must
    exist and fit), leaving the rest of ``module`` as it is; a ValueError says what does not
    fit."""
    own = module.state_dict()
    wanted = {k: v for k, v in state.items() if k.startswith(prefixes)}
    missing = sorted(k for k in own if k.startswith(prefixes) and k not in wanted)
    extra = sorted(k for k in wanted if k not in own)
    if missing or extra:
        raise ValueError(f"checkpoint lacks {missing[:3]} / has unknown {extra[:3]}")
    for key, value in wanted.items():
        if tuple(value.shape) != tuple(own[key].shape):
            raise ValueError(
                f"{key} is {list(value.shape)} in the checkpoint, {list(own[key].shape)} here"
            )
    module.load_state_dict({**own, **wanted})


def all_finite(parameters: Iterable[Tensor]) -> bool:
    """Whether every value of every tensor is finite, with one wait for the device in all (not
    one per tensor)."""
    checks = [torch.isfinite(p).all() for p in parameters]
    return bool(torch.stack(checks).all()) if checks else True


def clip_grad_norm(parameters: Iterable[Tensor], max_norm: float | None) -> Tensor:
    """Clip the gradients' joint norm to ``max_norm`` (None: no clipping) and return the norm
    before clipping, which is measured either way (the algorithms log it). Without a limit the
    gradients are left alone (``clip_grad_norm_`` with an infinite one would still scale every
    gradient by 1, and by NaN where the norm is infinite)."""
    if max_norm is None:
        grads = [p.grad for p in parameters if p.grad is not None]
        return nn.utils.get_total_norm(grads, foreach=True)
    return nn.utils.clip_grad_norm_(parameters, max_norm, foreach=True)
