"""Networks over entities: one set of weights for any number of agents, blind to their order.

An observation of simple_spread (``[vel 2, pos 2, landmark offsets 2 x Ls, other agents' offsets
2 x As, their silent comm 2 x As]``) is read as tokens, one per entity it shows: each landmark and
each other agent is a token of relative features (its offset from the observer and its distance;
its type picks the embedding), the observer itself a token of its velocity. Attention over the
tokens pools them into one vector per agent, whatever their number, so the same weights run at
N = 3 and N = 50; and it is a sum over tokens, so reordering the entities changes nothing
(permutation invariance). Slots that mpe2's k-nearest view pads with zeros (fewer entities than
k) are left out: which ones they are follows from the config (``EntityLayout``), so no mask is
computed and no work is spent on them.

* ``EntityActor``: tokens -> attention pooling -> MLP -> action logits, per agent.
* ``EntityCritic``: every agent encoded as the actor does, then attention over the agents (all of
  them, or under a k-nearest view the observer's k nearest, so its cost follows k, not N) with
  their positions, so the value of agent i sees the whole team; one value per agent, and the
  agents are equivariant: permuting them permutes the values.
* ``EntityNorm``: running scales of velocities, positions and offsets (three numbers, for any N),
  one scale for all offsets so distances and differences of offsets keep their geometry.

The attention is cheap by design: keys and pooling scores are linear in small token embeddings,
and the only pairwise term of the actor (each landmark attending over the other agents, to learn
which agent is nearest to it: the quantity that decides who covers what) works on raw offsets.
On two CPU cores the update, not the env, bounds training, and a transformer block per token
costs tens of times an MLP (docs/scaling.md has the measurements).

Shapes: B samples, N agents, D observation size, Ls/As landmark/agent slots of which Lr/Ar are
real, T = Lr + Ar tokens, H token width, K heads.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor, nn

from spreadlab.common.nets import GroupedMLP, Moments, tanh
from spreadlab.envs.config import COMM_DIM, SpreadConfig


class EntityLayout(NamedTuple):
    """Where the entities sit in an observation of one env config, and which slots are real."""

    landmarks: int
    """Landmark slots (L, or k under a k-nearest view)."""
    real_landmarks: int
    """Of those, the slots that hold a landmark (the rest pad a view of k > L)."""
    agents: int
    """Other-agent slots (N - 1, or k)."""
    real_agents: int
    """Of those, the slots that hold an agent (the rest pad a view of k > N - 1)."""
    neighbors: int | None
    """The k of the agents' k-nearest view (None: full view), which the critic follows."""

    @classmethod
    def of(cls, env_cfg: SpreadConfig) -> EntityLayout:
        if env_cfg.observe_landmark_velocity:
            raise ValueError(
                "env.observe_landmark_velocity: the attention network does not read landmark "
                "velocities; use algo.net=mlp"
            )
        others = env_cfg.n_agents - 1
        return cls(
            env_cfg.observed_landmarks,
            min(env_cfg.observed_landmarks, env_cfg.num_landmarks),
            env_cfg.observed_agents,
            min(env_cfg.observed_agents, others),
            env_cfg.num_agent_neighbors,
        )

    @property
    def obs_dim(self) -> int:
        return 4 + 2 * self.landmarks + (2 + COMM_DIM) * self.agents

    def split(self, obs: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``obs [..., D]`` -> own velocity ``[..., 2]``, own position ``[..., 2]``, the real
        landmark offsets ``[..., Lr, 2]`` and the real other agents' offsets ``[..., Ar, 2]``
        (padding slots left out)."""
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(f"observation has {obs.shape[-1]} values, this layout {self.obs_dim}")
        start = 4 + 2 * self.landmarks
        landmarks = obs[..., 4 : 4 + 2 * self.real_landmarks].unflatten(-1, (-1, 2))
        agents = obs[..., start : start + 2 * self.real_agents].unflatten(-1, (-1, 2))
        return obs[..., 0:2], obs[..., 2:4], landmarks, agents


class EntityNorm(nn.Module):
    """Running root-mean-square scales of an observation's velocities, positions and offsets
    (landmarks and agents together), for observations of any N: the statistics are three
    numbers, merged over the real slots only, and the observation is divided by them column
    by column (comm and padding stay zero). One scale for every offset keeps the geometry: a
    distance, or the offset between a landmark and another agent, is the world's, scaled.

    Buffers, so they travel with ``state_dict`` into checkpoints."""

    GROUPS = ("velocity", "position", "offset")
    mean_sq: Tensor
    count: Tensor

    def __init__(self, layout: EntityLayout, clip: float = 10.0, eps: float = 1e-8) -> None:
        super().__init__()
        self.layout = layout
        self.clip = clip
        self.eps = eps
        self.register_buffer("mean_sq", torch.ones(3, dtype=torch.float64))
        self.register_buffer("count", torch.zeros(3, dtype=torch.float64))

    def _groups(self, obs: Tensor) -> list[Tensor]:
        vel, pos, landmarks, agents = self.layout.split(obs)
        return [vel, pos, torch.cat((landmarks.flatten(-2), agents.flatten(-2)), dim=-1)]

    @torch.no_grad()
    def update(self, obs: Tensor, moments: Moments | None = None) -> None:
        """Merge raw observations ``[..., D]`` into the statistics (``RunningNorm.update``'s
        call; its per-column ``moments`` have no use here: these are mean squares per group)."""
        for g, values in enumerate(self._groups(obs)):
            if values.numel() == 0:
                continue
            x = values.to(torch.float64)
            n = float(x.numel())
            total = self.count[g] + n
            self.mean_sq[g] += (x.pow(2).mean() - self.mean_sq[g]) * n / total
            self.count[g] = total

    def scales(self, dtype: torch.dtype) -> Tensor:
        """``[D]``: what each column is divided by."""
        rms = torch.where(self.count > 0, self.mean_sq, torch.ones_like(self.mean_sq))
        rms = torch.sqrt(rms + self.eps).to(dtype)
        layout = self.layout
        ones = torch.ones(COMM_DIM * layout.agents, dtype=dtype, device=rms.device)
        return torch.cat((
            rms[0].expand(2), rms[1].expand(2),
            rms[2].expand(2 * (layout.landmarks + layout.agents)), ones,
        ))  # fmt: skip

    def forward(self, obs: Tensor) -> Tensor:
        return (obs / self.scales(obs.dtype)).clamp(-self.clip, self.clip)


def _features(offsets: Tensor) -> Tensor:
    """Offsets ``[..., M, 2]`` -> offset and distance ``[..., M, 3]``."""
    return torch.cat((offsets, offsets.norm(dim=-1, keepdim=True)), dim=-1)


class EntityEncoder(nn.Module):
    """One agent's observation -> a vector of fixed size ``out_dim``, for any number of
    entities, invariant to their order.

    1. Relation: each landmark attends over the other agents (scores from learned projections
       of their features) and reads the offset from the attended agents to itself and its
       length: how near the nearest other agent is, the quantity that decides who covers what.
    2. Tokens: each landmark (its features and that relation) and each other agent gets an
       embedding of width H through its own type's projection (the type embedding).
    3. Pooling: K attention heads, each a learned query over the tokens (Set Transformer's
       pooling by attention, Lee et al. 2019).
    Output: own velocity and the K pooled tokens, ``2 + K H`` values.
    """

    RELATION_DIM = 8

    def __init__(self, layout: EntityLayout, width: int, heads: int) -> None:
        super().__init__()
        self.layout = layout
        self.heads = heads
        self.width = width
        r = self.RELATION_DIM
        self.relation_query = nn.Linear(3, r)
        self.relation_key = nn.Linear(3, r)
        self.landmark_embed = nn.Linear(6, width)
        self.agent_embed = nn.Linear(3, width)
        self.pool_scores = nn.Linear(width, heads)

    @property
    def out_dim(self) -> int:
        return 2 + self.heads * self.width

    def forward(self, obs: Tensor) -> Tensor:
        """``[..., D]`` (normalised) -> ``[..., 2 + K H]``."""
        layout = self.layout
        vel, _, landmarks, agents = layout.split(obs)
        landmark_f, agent_f = _features(landmarks), _features(agents)  # [..., Lr|Ar, 3]
        if layout.real_agents:
            q = self.relation_query(landmark_f)  # [..., Lr, r]
            k = self.relation_key(agent_f)  # [..., Ar, r]
            scores = q @ k.transpose(-1, -2) / math.sqrt(q.shape[-1])  # [..., Lr, Ar]
            # From the attended agent to the landmark: sum_j a_lj (r_l - r_j).
            relation = _features(landmarks - scores.softmax(dim=-1) @ agents)  # [..., Lr, 3]
        else:  # alone: no agent to compare with
            relation = torch.zeros_like(landmark_f)
        tokens = torch.cat((
            torch.relu(self.landmark_embed(torch.cat((landmark_f, relation), dim=-1))),
            torch.relu(self.agent_embed(agent_f)),
        ), dim=-2)  # [..., T, H]  # fmt: skip
        weight = self.pool_scores(tokens).softmax(dim=-2)  # [..., T, K]
        pooled = weight.transpose(-1, -2) @ tokens  # [..., K, H]
        return torch.cat((vel, pooled.flatten(-2)), dim=-1)


class EntityActor(nn.Module):
    """Action logits ``[B, N, 5]`` from observations ``[B, N, D]`` (normalised by
    ``EntityNorm``): ``EntityEncoder`` then an MLP, the same weights for every agent and N."""

    def __init__(
        self,
        layout: EntityLayout,
        n_out: int,
        width: int,
        heads: int,
        hidden: int,
        layers: int,
        activation: str,
        out_gain: float,
    ) -> None:
        super().__init__()
        self.encoder = EntityEncoder(layout, width, heads)
        self.head = GroupedMLP(1, self.encoder.out_dim, n_out, hidden, layers, activation, out_gain)

    def forward(self, obs: Tensor) -> Tensor:
        return self.head(self.encoder(obs))


class EntityCritic(nn.Module):
    """Centralised values ``[B, N]`` from every agent's observation ``[B, N, D]``, for any N.

    Each agent is encoded as the actor encodes it (own weights) to ``h_i``; agent i then attends
    over the agents j (itself included): over all of them under a full view, over its k nearest
    (by position) under a k-nearest view, so the cost grows with N k, not N^2. Keys and values
    carry each agent's position, and the pooled value is taken relative to agent i's own
    (``sum_j a_ij P pos_j - P pos_i``), so the critic knows where its teammates are. Value:
    an MLP of ``[h_i, pooled]``.
    """

    KEY_DIM = 16

    def __init__(
        self, layout: EntityLayout, width: int, heads: int, hidden: int, layers: int,
        activation: str,
    ) -> None:  # fmt: skip
        super().__init__()
        self.encoder = EntityEncoder(layout, width, heads)
        self.embed = nn.Linear(self.encoder.out_dim, hidden)
        d = self.KEY_DIM
        self.query = nn.Linear(hidden, d)
        self.key = nn.Linear(hidden + 2, d)
        self.value = nn.Linear(hidden, hidden)
        self.value_position = nn.Linear(2, hidden, bias=False)
        self.head = GroupedMLP(1, 2 * hidden, 1, hidden, max(layers - 1, 0), activation)
        self.layout = layout

    def forward(self, obs: Tensor) -> Tensor:
        pos = obs[..., 2:4]  # [B, N, 2] (normalised positions)
        h = tanh(self.embed(self.encoder(obs)))  # [B, N, Hd]
        q = self.query(h)  # [B, N, d]
        k = self.key(torch.cat((h, pos), dim=-1))  # [B, N, d]
        v = self.value(h) + self.value_position(pos)  # [B, N, Hd]
        n = obs.shape[-2]
        scale = 1.0 / math.sqrt(q.shape[-1])
        k_near = self.layout.neighbors
        if k_near is None or k_near + 1 >= n:
            weight = (q @ k.transpose(-1, -2) * scale).softmax(dim=-1)  # [B, N, N]
            pooled = weight @ v
        else:  # the k nearest agents and itself: [B, N, k + 1] neighbours
            with torch.no_grad():
                dist = torch.cdist(pos, pos)
                near = dist.topk(k_near + 1, dim=-1, largest=False).indices
            rows = torch.arange(obs.shape[0], device=obs.device).view(-1, 1, 1)
            k_near, v_near = k[rows, near], v[rows, near]  # [B, N, k + 1, d | Hd]
            weight = ((k_near @ q.unsqueeze(-1)).squeeze(-1) * scale).softmax(dim=-1)
            pooled = (weight.unsqueeze(-2) @ v_near).squeeze(-2)
        pooled = pooled - self.value_position(pos)
        return self.head(torch.cat((h, pooled), dim=-1)).squeeze(-1)
