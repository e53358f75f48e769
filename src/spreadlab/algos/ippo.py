"""IPPO on the batched env: independent PPO actors, one critic per agent on the global state.

Reads top to bottom: config -> networks -> rollout -> losses -> training loop. PPO is Schulman et
al. (2017); the multi-agent form with per-agent critics on the global state follows the paper's
section 3.3 (and de Witt et al. 2020 / Yu et al. 2022 for the details that make PPO work well:
GAE, advantage normalisation, value bootstrapping through time limits, annealing).

Shapes: E envs, N agents, D observation size, S = N * D global state, T rollout steps.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Literal

import torch
from scipy.optimize import linear_sum_assignment
from torch import Tensor, nn

from spreadlab.algos.dagger import Dagger, DaggerConfig
from spreadlab.common import validation as check
from spreadlab.common.compiling import compiled_or_eager
from spreadlab.common.entities import (
    EntityActor,
    EntityCritic,
    EntityEncoder,
    EntityLayout,
    EntityNorm,
)
from spreadlab.common.nets import (
    GroupedMLP,
    Moments,
    ObservationInput,
    RunningNorm,
    ValueNorm,
    agent_groups,
    all_finite,
    clip_grad_norm,
    column_major,
    entity_order,
    float32_moments,
    float64_moments,
    load_parts,
    state_like_parameters,
)
from spreadlab.common.returns import discounted_returns, episode_rows, gae
from spreadlab.common.sampling import sample, sample_weights
from spreadlab.envs.spread import AGENT_SIZE, N_ACTIONS, BatchedEnv, SpreadConfig
from spreadlab.eval.metrics import DELTA
from spreadlab.eval.rollout import Policy
from spreadlab.roles import Role

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class NetworkConfig:
    """The actor's networks: the keys every learner of a PPO actor shares (IPPO, MAPPO and
    imitation), so that one run's actor loads into another's (``train.init_from``)."""

    ROLES: ClassVar[dict[str, Role]] = dict.fromkeys(
        (
            "net",
            "token_dim",
            "attention_heads",
            "hidden",
            "layers",
            "activation",
            "share_parameters",
            "agent_ids",
            "normalize_obs",
            "sort_entities",
            "own_position",
        ),
        Role.FIXED,
    )
    """They shape the networks: a resumed run must keep them."""

    net: str = "mlp"
    """mlp (the observation as one vector) or attention (entities as tokens, attention over
    them: one set of weights for any N and blind to the entities' order; common/entities.py).
    attention needs algo.agent_ids=false."""
    token_dim: int = 32
    """Width of each entity token (net=attention)."""
    attention_heads: int = 4
    """Attention-pooling heads over the tokens (net=attention)."""
    hidden: int = 64
    """Width of each hidden layer, actor and critic."""
    layers: int = 2
    """Hidden layers, actor and critic."""
    activation: str = "tanh"
    """Hidden activation: tanh or relu."""
    share_parameters: bool = True
    """One actor and one critic for all agents, with a one-hot agent id as input."""
    agent_ids: bool = True
    """Shared networks are told which agent they run for (a learned per-agent bias, the same
    function as a one-hot id input); false: one function for every agent, which also runs at
    another N (zero-shot transfer, with partial observability)."""
    normalize_obs: bool = True
    """Running mean/std normalisation of observations."""
    sort_entities: bool = True
    """Networks see the landmarks and the other agents nearest first instead of in index order
    (the same observation, reordered: mpe2's k-nearest order with k = all; common/nets.py
    EntityOrder). No effect where partial observability already sorts. False: index order, as
    the env lists them (the paper preset)."""

    own_position: str = "absolute"
    """The agent's own position in what the networks see: absolute (as the env gives it),
    scaled (divided by the world's half-width: the same range at every N with
    env.scale_world) or none (left out, read as 0). The rest of an observation is relative."""

    def __post_init__(self) -> None:
        check.at_least(self, ("hidden", "token_dim", "attention_heads"), 1)
        check.at_least(self, ("layers",), 0)
        check.one_of(self, "net", ("mlp", "attention"))
        check.one_of(self, "own_position", ("absolute", "scaled", "none"))
        check.one_of(self, "activation", ("tanh", "relu"))
        if self.net == "attention":
            if not self.share_parameters:
                raise ValueError("net=attention shares its networks: share_parameters must be true")
            if self.agent_ids:
                raise ValueError(
                    "net=attention runs one network for every agent and any N: set "
                    "agent_ids=false too (preset=many does)"
                )

    def network(self) -> NetworkConfig:
        """These keys alone (what another learner's actor must match to load this one's)."""
        return NetworkConfig(**{f.name: getattr(self, f.name) for f in fields(NetworkConfig)})


@dataclass(frozen=True)
class IPPOConfig(NetworkConfig, DaggerConfig):
    """Hyperparameters of the fast IPPO (defaults: the ``fast`` preset; its search's choice on
    seed 100 did not learn on seeds 0 and 1, so they are not that choice: docs/algorithms.md)."""

    ROLES: ClassVar[dict[str, Role]] = dict.fromkeys(
        (
            "num_envs",
            "rollout_steps",
            "centralized_critic",
            "critic_heads",
            "value_norm",
            "imitation_steps",
        ),
        Role.FIXED,
    ) | {"compile": Role.LOGGING}  # compile: the same function to float rounding
    """Keys a resumed run must keep (they shape the critics or the samples per iteration; the
    networks' keys are ``NetworkConfig``'s), and ``compile``, which does not define the
    experiment (``roles.ALGO_LOGGING_KEYS``)."""

    num_envs: int = 256
    """Parallel envs per rollout."""
    rollout_steps: int = 25
    """Steps per env per rollout (25 = one whole episode at max_cycles 25)."""
    centralized_critic: bool = True
    """Critic sees the global state (all observations); False: only the agent's own."""
    critic_heads: bool = False
    """One centralised critic network with a value head per agent (the agents' critics share
    everything but the last layer: less of the critic's work); False: a whole
    critic per agent. Needs ``centralized_critic``."""
    value_norm: bool = False
    """Critics learn standardised returns (running statistics of the targets; MAPPO's value
    normalization); values are de-standardised for the advantages."""
    lr: float = 1e-3
    """Adam learning rate (annealed linearly to 0 when ``anneal_lr``)."""
    anneal_lr: bool = True
    """Linear learning-rate decay to 0 over the budget (under a curriculum, over its last stage;
    the earlier ones hold the starting lr)."""
    epochs: int = 10
    """Passes over each rollout."""
    minibatches: int = 4
    """Minibatches per pass."""
    clip: float = 0.2
    """PPO ratio clip epsilon."""
    value_coef: float = 0.5
    """Weight of the value loss."""
    entropy_coef: float = 0.01
    """Entropy bonus at the start (annealed linearly to ``entropy_coef_final``)."""
    entropy_coef_final: float = 0.0
    """Entropy bonus at the end of the budget (under a curriculum, annealed over its last
    stage)."""
    gamma: float = 0.99
    """Discount."""
    gae_lambda: float = 0.95
    """GAE lambda (used when ``advantage`` is gae)."""
    credit: str = "team"
    """What each agent learns from: team (the env's reward, whose coverage term is the whole
    team's); difference (that term replaced by the agent's own share of it: the team's coverage
    minus the coverage without the agent, Wolpert and Tumer's difference reward); assignment
    (that term replaced by minus the agent's distance to its landmark in the one-to-one matching
    of agents to landmarks of least total distance; success asks for a one-to-one matching).
    Both need per-agent values. Training only: evaluation and the logged returns are the env's."""
    advantage: str = "gae"
    """gae, or mc: discounted Monte Carlo return minus V(s) (the paper's Eq. 9-10)."""
    bootstrap_truncation: bool = True
    """At a time-limit truncation, bootstrap from V(final observation); False treats the end of an
    episode as terminal (what plain Monte Carlo returns over an episode do)."""
    normalize_advantages: bool = True
    """Standardise advantages per minibatch."""
    max_grad_norm: float | None = 0.5
    """Gradient-norm clip; None for no clipping."""
    clip_per_network: bool = True
    """Clip the actor's and the critic's gradients separately instead of their joint norm."""
    excuse_matched_contacts: bool = False
    """Training only: no contact penalty between two touching agents that each sit on a
    different landmark (within 0.1 of it, their nearest). Landmarks closer than 0.3 can only
    both be covered by agents that touch, which the env's reward punishes and success needs.
    Evaluation and the logged returns are the env's."""
    coverage_bonus: float = 0.0
    """Training only: each step every agent also gets this times the fraction of landmarks
    held (by an agent within 0.1 whose nearest landmark it is): a signal at the success radius,
    where the env's distance term barely changes. Evaluation and logged returns are the env's."""
    final_coverage_bonus: float = 0.0
    """Training only: at the last step of each episode (where success is judged) every agent
    also gets this times the fraction of landmarks held, as ``coverage_bonus`` counts them. The
    observation holds no clock, so the critics learn it as an average over the steps."""
    imitation_steps: int = 0
    """Env steps of imitation before PPO, in the same run: DAgger from the teacher (the
    imitation keys: teacher, labels, imitation_lr, ...; algos/dagger.py), then PPO from the
    student it made. 0: PPO alone."""
    critic_warmup: int = 0
    """Iterations in which only the critics learn (the actor acts, unchanged) at the start of
    PPO (after the imitation steps): critics fitted to a policy that imitation or
    ``train.init_from`` gave before PPO moves it."""
    compile: bool | Literal["auto"] = "auto"
    """torch.compile each minibatch's step (``PPOStep``: loss, gradient, clip and Adam) and the
    rollout's policy and value passes: the same function to float rounding,
    with fewer passes over memory and no dispatch per operation (faster on both presets'
    schedules: docs/performance.md). The first iteration compiles (tens of seconds,
    cached for later runs); where torch cannot compile, a warning and eager. auto: on the CPU,
    for runs of at least 200 iterations (``COMPILE_ITERATIONS``); true/false: always/never."""

    def __post_init__(self) -> None:
        NetworkConfig.__post_init__(self)
        DaggerConfig.__post_init__(self)
        check.at_least(self, ("num_envs", "rollout_steps", "epochs", "minibatches"), 1)
        check.at_least(self, ("imitation_steps", "critic_warmup"), 0)
        check.at_least(self, ("coverage_bonus", "final_coverage_bonus"), 0)
        if self.net == "attention" and self.critic_heads:
            raise ValueError("critic_heads is for net=mlp (the attention critic is per agent)")
        check.at_least(self, ("value_coef", "entropy_coef", "entropy_coef_final"), 0)
        check.positive(self, ("lr", "clip"))
        check.in_unit_interval(self, ("gamma", "gae_lambda"))
        check.one_of(self, "advantage", ("gae", "mc"))
        check.one_of(self, "credit", ("team", "difference", "assignment"))
        if (
            self.credit != "team"
            and self.net == "mlp"
            and self.share_parameters
            and (self.centralized_critic and not self.agent_ids and not self.critic_heads)
        ):
            raise ValueError(
                f"credit={self.credit} gives each agent its own reward: a shared centralised "
                "critic without agent_ids gives them one value (set agent_ids=true or "
                "critic_heads=true)"
            )
        if self.critic_heads and not self.centralized_critic:
            raise ValueError("critic_heads needs centralized_critic (heads share the global state)")
        if self.max_grad_norm is not None and not self.max_grad_norm > 0:
            raise ValueError(f"max_grad_norm must be > 0 or none, got {self.max_grad_norm}")


def mlp_is_n_free(env_cfg: SpreadConfig, cfg: IPPOConfig) -> bool:
    """Whether ``net=mlp`` networks fit every N: one shared function (no agent ids) of an
    observation whose size a k-nearest view of both landmarks and agents fixes, with the critic
    on that observation too (the global state grows with N)."""
    view = env_cfg.num_landmark_neighbors is not None and env_cfg.num_agent_neighbors is not None
    return view and cfg.share_parameters and not cfg.agent_ids and not cfg.centralized_critic


def own_position_scale(own_position: str, env_cfg: SpreadConfig) -> float | None:
    """``ObservationInput.position_scale`` of ``algo.own_position`` in a world of ``env_cfg``."""
    return {"absolute": None, "scaled": 1.0 / env_cfg.arena, "none": 0.0}[own_position]


class IPPOAgent(ObservationInput, nn.Module):
    """Actors and critics for N agents (shared or independent weights, or with
    ``net=attention`` entity networks that run at any N)."""

    obs_norm: RunningNorm | EntityNorm | None  # type: ignore[assignment]
    actor: nn.Module
    critic: nn.Module

    def __init__(self, env_cfg: SpreadConfig, cfg: IPPOConfig) -> None:
        super().__init__()
        n, d = env_cfg.n_agents, env_cfg.obs_dim
        self.n_agents = n
        self.centralized = cfg.centralized_critic
        self.entities = cfg.net == "attention"
        self.value_norm = ValueNorm() if cfg.value_norm else None
        self.own_position = cfg.own_position
        self.position_scale = own_position_scale(cfg.own_position, env_cfg)
        self.heads = False
        self.n_free = self.entities
        if self.entities:
            self._entity_networks(env_cfg, cfg)
            return
        groups, ids = agent_groups(n, cfg.share_parameters, cfg.agent_ids)
        critic_in = env_cfg.state_dim if self.centralized else d
        self.actor = GroupedMLP(
            groups, d, N_ACTIONS, cfg.hidden, cfg.layers, cfg.activation, 0.01, agent_ids=ids
        )
        self.heads = cfg.critic_heads
        if self.heads:  # one network, N outputs: [B, S] -> [B, 1, N]
            self.critic = GroupedMLP(1, critic_in, n, cfg.hidden, cfg.layers, cfg.activation)
        else:
            self.critic = GroupedMLP(
                groups, critic_in, 1, cfg.hidden, cfg.layers, cfg.activation, agent_ids=ids
            )
        column_major(self)
        self.obs_norm = RunningNorm(d, float32_moments=True) if cfg.normalize_obs else None
        self.order = entity_order(env_cfg, cfg.sort_entities)
        self.obs_dim = d
        self.n_free = mlp_is_n_free(env_cfg, cfg)

    def _entity_networks(self, env_cfg: SpreadConfig, cfg: IPPOConfig) -> None:
        """``net=attention``: an entity actor and critic (a centralised one attends over the
        agents), with observation scales that do not depend on N; the order of the entities
        does not matter to them, so nothing is sorted."""
        layout = EntityLayout.of(env_cfg)
        size = (cfg.token_dim, cfg.attention_heads, cfg.hidden, cfg.layers, cfg.activation)
        self.actor = EntityActor(layout, N_ACTIONS, *size, out_gain=0.01)
        self.critic = (
            EntityCritic(layout, *size) if self.centralized
            else EntityActor(layout, 1, *size, out_gain=1.0)
        )  # fmt: skip
        self.obs_norm = EntityNorm(layout) if cfg.normalize_obs else None
        self.order = None

    def set_env_config(self, env_cfg: SpreadConfig) -> None:
        """Run on another env config (another N, view or world) with the same weights:
        ``net=attention`` reads any layout; an MLP only one of the same observation size whose
        networks are N-free (``n_free``)."""
        if self.entities:
            layout = EntityLayout.of(env_cfg)
            for module in self.modules():
                if isinstance(module, (EntityEncoder, EntityNorm, EntityCritic)):
                    module.layout = layout
        elif not (self.n_free and env_cfg.obs_dim == self.obs_dim):
            raise ValueError(
                "this MLP's weights fit one N: another N needs a fixed k-nearest view, "
                "agent_ids=false and a critic on the agent's own observation"
            )
        self.n_agents = env_cfg.n_agents
        self.position_scale = own_position_scale(self.own_position, env_cfg)

    def logits(self, obs_n: Tensor) -> Tensor:
        """Action logits ``[B, N, 5]`` from normalised observations ``[B, N, D]``."""
        return self.actor(obs_n)

    def value(self, obs_n: Tensor) -> Tensor:
        """Per-agent values ``[B, N]`` (in return units) from normalised observations."""
        out = self.critic_output(obs_n)
        return out if self.value_norm is None else self.value_norm.denormalize(out)

    def critic_output(self, obs_n: Tensor) -> Tensor:
        """What the critics compute ``[B, N]``: values, or standardised values with
        ``value_norm`` (what the value loss compares with ``value_target``)."""
        if self.entities:
            out = self.critic(obs_n)
            return out if self.centralized else out.squeeze(-1)
        if self.heads:
            return self.critic(obs_n.flatten(1)).squeeze(1)
        if self.centralized:  # the global state: every agent's critic reads the same [B, N * D]
            # Without agent ids a shared critic gives every agent the same value: [B, 1] -> [B, N].
            return self.critic(obs_n.flatten(1)).squeeze(-1).expand(-1, self.n_agents)
        return self.critic(obs_n).squeeze(-1)

    def value_target(self, returns: Tensor) -> Tensor:
        return returns if self.value_norm is None else self.value_norm.normalize(returns)


@dataclass
class Rollout:
    obs: Tensor  # [T, E, N, D] normalised
    actions: Tensor  # [T, E, N]
    logp: Tensor  # [T, E, N]
    values: Tensor  # [T, E, N]
    advantages: Tensor  # [T, E, N]
    returns: Tensor  # [T, E, N]
    episode_returns: Tensor  # [K, N] per-agent returns of the episodes that ended in this rollout


def logits_policy(
    logits_of: Callable[[Tensor], Tensor], greedy: bool, generator: torch.Generator | None
) -> Policy:
    """An evaluation policy from a logits function: the most likely action (greedy) or a sample
    from ``generator``, with the action probabilities (for the entropy metrics)."""

    @torch.no_grad()
    def act(obs: Tensor) -> tuple[Tensor, Tensor]:
        logits = logits_of(obs)
        probs = torch.softmax(logits, dim=-1)
        if greedy:
            return logits.argmax(-1), probs
        assert generator is not None, "a sampled policy needs its own generator"
        return sample(logits, generator), probs

    return act


def _distances(agent_pos: Tensor, landmark_pos: Tensor) -> Tensor:
    """``[..., N, 2]`` and ``[..., L, 2]`` -> agent-landmark distances ``[..., N, L]``."""
    return (agent_pos.unsqueeze(-2) - landmark_pos.unsqueeze(-3)).norm(dim=-1)


def _own_coverage(reward: Tensor, dist: Tensor, own: Tensor, weight: float) -> Tensor:
    """``reward`` with its coverage term, ``weight`` x the team's ``-sum_l min_j d_lj``,
    replaced by ``weight`` x each agent's ``own`` (same shape as ``reward``)."""
    team = -dist.amin(dim=-2).sum(dim=-1, keepdim=True)
    return reward + weight * (own - team)


def difference_rewards(
    reward: Tensor, agent_pos: Tensor, landmark_pos: Tensor, weight: float
) -> Tensor:
    """``reward [E, N]`` with its coverage term (``weight`` x the team's ``G = -sum_l min_j
    d_lj``) replaced by each agent's difference reward ``D_i = G - G_-i``, where ``G_-i`` is
    the coverage of the team without agent i: for each landmark whose nearest agent is i, the
    gap from i to the second nearest. ``G_-i`` does not depend on agent i's moves, so ``D_i``
    ranks them as ``G`` does. Positions ``[E, N, 2]`` and ``[E, L, 2]``; other terms (the
    contact penalty, a delivery bonus) stay. With one agent, ``D = G``."""
    if agent_pos.shape[1] < 2:
        return reward
    dist = _distances(agent_pos, landmark_pos)  # [E, N, L]
    two = dist.topk(2, dim=1, largest=False)  # nearest and second nearest agent per landmark
    gap = two.values[:, 1] - two.values[:, 0]  # [E, L]
    # Each agent's gaps summed densely (a scatter-add would add them in a different order on
    # every CUDA run: same seed, different rewards).
    agents = torch.arange(agent_pos.shape[1], device=agent_pos.device).view(1, -1, 1)
    mine = two.indices[:, :1] == agents  # [E, N, L]: agent i is landmark l's nearest
    return _own_coverage(reward, dist, (mine * gap.unsqueeze(1)).sum(dim=-1), weight)


def assignment_rewards(
    reward: Tensor, agent_pos: Tensor, landmark_pos: Tensor, weight: float
) -> Tensor:
    """``reward [..., N]`` with its coverage term (``weight`` x ``-sum_l min_j d_lj``) replaced
    by minus each agent's distance to its landmark in the one-to-one matching of least total
    distance (scipy's assignment solver, state by state). Where there are fewer landmarks than
    agents, an agent the matching leaves out gets minus its distance to its nearest landmark
    (0 would reward staying away). Positions ``[..., N, 2]`` and ``[..., L, 2]``."""
    dist = _distances(agent_pos, landmark_pos)  # [..., N, L]
    flat = dist.flatten(0, -3).cpu().double().numpy()
    own = -flat.min(axis=2)
    for k, cost in enumerate(flat):
        rows, cols = linear_sum_assignment(cost)
        own[k, rows] = -cost[rows, cols]
    own_t = torch.as_tensor(own, dtype=reward.dtype, device=reward.device).view_as(reward)
    return _own_coverage(reward, dist, own_t, weight)


def success_shaped(
    reward: Tensor,
    agent_pos: Tensor,
    landmark_pos: Tensor,
    contact_penalty: float,
    excuse_contacts: bool,
    bonus: float | Tensor,
) -> Tensor:
    """``reward [E, N]`` with the training signals aligned with success (``excuse_matched_contacts``
    and ``coverage_bonus``): an agent sits on its nearest landmark when within ``DELTA`` of it;
    each contact between two agents sitting on different landmarks gives back its
    ``contact_penalty`` (the env's ``local_ratio`` per contact), and every agent gets ``bonus``
    (a number, or one per env ``[E, 1]``) times the fraction of landmarks some agent sits on.
    Positions ``[E, N, 2]``, ``[E, L, 2]``."""
    near, nearest = _distances(agent_pos, landmark_pos).min(dim=-1)  # [E, N]
    sits = near < DELTA
    if excuse_contacts:
        gap = (agent_pos.unsqueeze(2) - agent_pos.unsqueeze(1)).norm(dim=-1)  # [E, N, N]
        apart = nearest.unsqueeze(2) != nearest.unsqueeze(1)  # different landmarks (never i, i)
        excused = (gap < 2 * AGENT_SIZE) & apart & sits.unsqueeze(2) & sits.unsqueeze(1)
        reward = reward + contact_penalty * excused.sum(-1).to(reward.dtype)
    if isinstance(bonus, Tensor) or bonus:
        count = landmark_pos.shape[1]
        held = (nn.functional.one_hot(nearest, count) * sits.unsqueeze(-1)).amax(dim=1)  # [E, L]
        reward = reward + bonus * held.sum(-1, keepdim=True).to(reward.dtype) / count
    return reward


def policy_pass(agent: IPPOAgent, obs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """What the rollout asks the policy at each step: ``(prepared obs, normalised obs, action
    log-probabilities)`` (``ObservationInput``: prepared is float32 with the entities in the
    networks' order)."""
    prepared = agent.prepare(obs)
    obs_n = agent.scale(prepared)
    return prepared, obs_n, torch.log_softmax(agent.logits(obs_n), dim=-1)


def value_pass(agent: IPPOAgent, obs_n: Tensor) -> Tensor:
    """The rollout's values of normalised observations ``[B, N, D] -> [B, N]``."""
    return agent.value(obs_n)


@dataclass(frozen=True)
class Passes:
    """The network passes ``collect`` makes, as written or compiled (``algo.compile``)."""

    policy: Callable[[IPPOAgent, Tensor], tuple[Tensor, Tensor, Tensor]] = policy_pass
    values: Callable[[IPPOAgent, Tensor], Tensor] = value_pass
    moments: Moments | None = None  # the observation statistics' (None: RunningNorm's own)

    @classmethod
    def compiled(cls) -> Passes:
        """Fixed shapes (a rollout's envs, and its steps + 1 for the values): compiled once."""
        return cls(
            compiled_or_eager(policy_pass, log, "the policy pass", fullgraph=True),
            compiled_or_eager(value_pass, log, "the value pass", fullgraph=True),
            compiled_or_eager(
                float64_moments, log, "the observation statistics", fullgraph=True,
                eager=float32_moments,
            ),
        )  # fmt: skip


def final_at(final_l: list[Tensor], ends: tuple[Tensor, ...]) -> Tensor:
    """``torch.stack(final_l)[ends]`` (the final observations of the episodes that ended, in
    step then env order, as ``nonzero`` lists them) without stacking every step's: only the
    steps where some episode ended are read (one read back of their counts from the device)."""
    steps, envs = ends
    if not steps.numel():
        return final_l[0][:0]
    at, counts = steps.unique_consecutive(return_counts=True)
    per_step = envs.split(counts.tolist())
    return torch.cat([final_l[t][e] for t, e in zip(at.tolist(), per_step, strict=True)])


def collect(
    agent: IPPOAgent,
    env: BatchedEnv,
    cfg: IPPOConfig,
    generator: torch.Generator,
    passes: Passes = Passes(),
) -> Rollout:
    """Run ``rollout_steps`` steps in every env and compute the advantage targets."""
    t_len = cfg.rollout_steps
    obs_raw = env.observations()
    obs_l, act_l, logp_l, rew_l, term_l, trunc_l, final_l, return_l = ([] for _ in range(8))
    prep_l: list[Tensor] = []
    where_l: list[tuple[Tensor, Tensor]] = []
    with torch.no_grad():
        for _ in range(t_len):
            prepared, obs_n, log_probs = passes.policy(agent, obs_raw)
            actions = sample_weights(log_probs.exp(), generator)
            prep_l.append(prepared)
            obs_l.append(obs_n)
            act_l.append(actions)
            logp_l.append(log_probs.gather(-1, actions.unsqueeze(-1)).squeeze(-1))
            obs_raw, reward, terminated, truncated, info = env.step(actions)
            if cfg.credit == "difference":
                reward = difference_rewards(
                    reward, info["final_agent_pos"], info["final_landmark_pos"],
                    1.0 - env.config.local_ratio,
                )  # fmt: skip
            elif cfg.credit == "assignment":  # matched once per rollout, on the host
                where_l.append((info["final_agent_pos"], info["final_landmark_pos"]))
            if cfg.excuse_matched_contacts or cfg.coverage_bonus or cfg.final_coverage_bonus:
                bonus: float | Tensor = cfg.coverage_bonus
                if cfg.final_coverage_bonus:  # [E, 1]: more where an episode ended
                    ended_now = (terminated | truncated).unsqueeze(-1).to(reward.dtype)
                    bonus = bonus + cfg.final_coverage_bonus * ended_now
                reward = success_shaped(
                    reward, info["final_agent_pos"], info["final_landmark_pos"],
                    env.config.local_ratio, cfg.excuse_matched_contacts, bonus,
                )  # fmt: skip
            rew_l.append(reward)
            term_l.append(terminated)
            trunc_l.append(truncated)
            final_l.append(info["final_obs"])
            return_l.append(info["episode_return"])
        shape = (t_len, env.num_envs, env.n_agents)
        truncations = torch.stack(trunc_l)  # [T, E]
        terminations = torch.stack(term_l)
        # The values of the states visited and of the one after the last step, in one batch (the
        # rollout's actions need none of them); the state a step reached is the next step's
        # state except where an episode ended there: those take V(final obs).
        last = agent.prepare(obs_raw)
        visited_n = torch.stack((*obs_l, agent.scale(last)))  # [T + 1, E, N, D]; one copy
        visited = passes.values(agent, visited_n.flatten(0, 1)).view(
            t_len + 1, env.num_envs, env.n_agents
        )
        values, next_values = visited[:-1], visited[1:].clone()
        reached = torch.stack((*prep_l[1:], last))  # prepared, as the next step's states are
        episode_ends = terminations | truncations  # [T, E]
        ends = episode_ends.nonzero(as_tuple=True)
        if ends[0].numel():
            reached[ends] = agent.prepare(final_at(final_l, ends))
            next_values[ends] = agent.value(agent.scale(reached[ends]))
        ended = episode_ends.unsqueeze(-1).expand(shape)
        # Truncation bootstraps from V(final obs) unless disabled; then every end is terminal.
        terminated = terminations.unsqueeze(-1).expand(shape)
        terminal = terminated if cfg.bootstrap_truncation else ended
        rewards = torch.stack(rew_l)
        if where_l:
            agents, landmarks = (torch.stack(parts) for parts in zip(*where_l, strict=True))
            rewards = assignment_rewards(rewards, agents, landmarks, 1.0 - env.config.local_ratio)
        if cfg.advantage == "gae":
            advantages, returns = gae(
                rewards, values, next_values, terminal, ended, cfg.gamma, cfg.gae_lambda
            )
        else:
            returns = discounted_returns(rewards, next_values, terminal, ended, cfg.gamma)
            advantages = returns - values
    agent.update_obs_norm(reached, prepared=True, moments=passes.moments)  # the states reached
    # The returns of the episodes that ended, step by step and env by env: selected once here,
    # not at every step (a selection waits for the device to say how many there are).
    episode_returns = torch.stack(return_l)[truncations]  # [K, N]
    return Rollout(
        visited_n[:-1],
        torch.stack(act_l),
        torch.stack(logp_l),
        values,
        advantages,
        returns,
        episode_returns,
    )


STAT_NAMES = ("policy", "value", "entropy", "approx_kl", "clip_frac")


def ppo_loss(
    agent: IPPOAgent,
    obs: Tensor,
    actions: Tensor,
    old_logp: Tensor,
    adv: Tensor,
    returns: Tensor,
    entropy_coef: float | Tensor,
    cfg: IPPOConfig,
) -> tuple[Tensor, Tensor]:
    """The PPO loss of one minibatch and its ``STAT_NAMES`` values (one tensor: no host sync)."""
    log_probs = torch.log_softmax(agent.logits(obs), dim=-1)
    logp = log_probs.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    if cfg.normalize_advantages:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    log_ratio = logp - old_logp
    ratio = log_ratio.exp()
    # Clipped surrogate, Schulman et al. (2017) Eq. 7 (the paper's Eq. 11).
    surrogate = torch.min(ratio * adv, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * adv)
    policy_loss = -surrogate.mean()
    value_loss = critic_loss(agent, obs, returns)
    entropy = -(log_probs.exp() * log_probs).sum(-1).mean()
    loss = policy_loss + cfg.value_coef * value_loss - entropy_coef * entropy
    with torch.no_grad():
        approx_kl = ((ratio - 1) - log_ratio).mean()
        clip_frac = ((ratio - 1).abs() > cfg.clip).float().mean()
        stats = torch.stack((policy_loss, value_loss, entropy, approx_kl, clip_frac))
    return loss, stats


def critic_loss(agent: IPPOAgent, obs: Tensor, returns: Tensor) -> Tensor:
    """Half the mean squared error of the critics' outputs against their targets."""
    return 0.5 * (agent.critic_output(obs) - agent.value_target(returns)).pow(2).mean()


Minibatch = tuple[Tensor, Tensor, Tensor, Tensor, Tensor]
"""``(obs, actions, old_logp, advantages, returns)`` of a minibatch, as ``ppo_loss`` takes them."""


class LossModule(nn.Module):
    """``ppo_loss`` as a module call, so ``torch.func.functional_call`` can run it on given
    parameters (``PPOStep`` differentiates it with ``torch.func.grad`` when compiled)."""

    def __init__(self, agent: IPPOAgent, cfg: IPPOConfig) -> None:
        super().__init__()
        self.agent = agent
        self.cfg = cfg

    def forward(self, minibatch: Minibatch, entropy_coef: Tensor) -> tuple[Tensor, Tensor]:
        return ppo_loss(self.agent, *minibatch, entropy_coef, self.cfg)


COMPILE_ITERATIONS = 200
"""``algo.compile=auto`` compiles runs of at least this many iterations (a shorter run would spend
more on compiling than it saves)."""


class PPOStep:
    """Train on one minibatch: the PPO loss's gradient, torch's gradient clip, the trainer's
    ``torch.optim.Adam`` step. One function, run as it is or through ``torch.compile``
    (``compiled``: ``algo.compile``).

    Compiled, the gradient is taken by ``torch.func.grad``, which the compiler traces into the
    same graph as the loss (forward and backward fused into fewer passes); ``loss.backward()``
    would end the graph there. Eagerly it is ``backward()``, the cheaper of the two without a
    compiler. Both give autograd's gradient; the clip and the optimizer step are the same calls
    either way. The entropy weight goes in as a tensor, so annealing it does not
    recompile (the optimizer's lr is a tensor for the same reason: ``own_optimizer``)."""

    def __init__(
        self, agent: IPPOAgent, optimizer: torch.optim.Optimizer, cfg: IPPOConfig, compiled: bool
    ) -> None:
        self.loss = LossModule(agent, cfg)
        self.names = [name for name, _ in self.loss.named_parameters()]
        self.params = [p for _, p in self.loss.named_parameters()]
        self.networks = (agent.actor, agent.critic) if cfg.clip_per_network else (agent,)
        self.optimizer = optimizer
        self.max_norm = cfg.max_grad_norm
        self.functional = compiled
        """Whether the step is compiled (until the compiler fails): the gradient by
        ``torch.func.grad`` and Adam in its compiled form."""
        self.run = (
            compiled_or_eager(self.step, log, "the PPO update", eager=self.after_failure)
            if compiled else self.step
        )  # fmt: skip
        self.own_optimizer()

    def own_optimizer(self) -> None:
        """Set the optimizer's implementation for this step (``adam_form``) and a tensor lr: at
        the start, after a checkpoint's state is loaded (a checkpoint carries its writer's:
        compiled or not, or an earlier version's float lr), and when the compiler fails."""
        for group in self.optimizer.param_groups:
            lr, device = group["lr"], group["params"][0].device
            # The same tensor where it is one (a compiled step reads it), on the parameters'
            # device (capturable Adam needs it there).
            if not (isinstance(lr, Tensor) and lr.device == device):
                lr = torch.tensor(float(lr), device=device)
            group.update(adam_form(self.functional), lr=lr)

    def critic_only(self, minibatch: Minibatch, entropy_coef: float) -> Tensor:
        """``critic_step`` (``critic_warmup``), eager, with Adam in its eager form for it (the
        compiled form's needs the compiler on the CPU)."""
        compiled, self.functional = self.functional, False
        self.own_optimizer()
        try:
            return critic_step(self.loss.agent, self.optimizer, self.loss.cfg, minibatch,
                               entropy_coef)  # fmt: skip
        finally:
            self.functional = compiled
            self.own_optimizer()

    def after_failure(self, minibatch: Minibatch, entropy_coef: Tensor) -> Tensor:
        """The eager step, from the first call the compiler failed on (its Adam form with it:
        the compiled form's needs the compiler on the CPU)."""
        if self.functional:
            self.functional = False
            self.own_optimizer()
        return self.step(minibatch, entropy_coef)

    def __call__(self, minibatch: Minibatch, entropy_coef: float) -> Tensor:
        """Train on one minibatch; its ``STAT_NAMES`` values and the gradient norm (one tensor:
        no host sync)."""
        return self.run(minibatch, torch.tensor(entropy_coef, device=minibatch[0].device))

    def step(self, minibatch: Minibatch, entropy_coef: Tensor) -> Tensor:
        if self.functional:

            def loss_of(values: list[Tensor]) -> tuple[Tensor, Tensor]:
                named = dict(zip(self.names, values, strict=True))
                return torch.func.functional_call(self.loss, named, (minibatch, entropy_coef))

            detached = [p.detach() for p in self.params]
            grads, stats = torch.func.grad(loss_of, has_aux=True)(detached)
            for p, g in zip(self.params, grads, strict=True):
                # Laid out as its parameter, as backward() lays .grad out: fused Adam walks a
                # parameter, its gradient and its state in memory order.
                p.grad = g if g.stride() == p.stride() else torch.empty_like(p).copy_(g)
        else:
            total, stats = self.loss(minibatch, entropy_coef)
            self.optimizer.zero_grad(set_to_none=True)
            total.backward()
        # Actor and critic are separate networks (clip_per_network): clipping them apart keeps
        # a large value gradient (early returns are ~-20 per agent) from shrinking the policy's.
        norms = [clip_grad_norm(net.parameters(), self.max_norm) for net in self.networks]
        grad_norm = norms[0] if len(norms) == 1 else torch.sqrt(norms[0] ** 2 + norms[1] ** 2)
        self.optimizer.step()
        return torch.cat((stats, grad_norm.reshape(1)))


def adam_form(compiled: bool) -> dict[str, Any]:
    """The PPO trainers' Adam implementation. Eager, ``fused`` (each parameter's whole step in one
    kernel, on the CPU as on CUDA); in a compiled step, the ``foreach`` form, which the compiler
    turns into a few loops over every parameter (``capturable``: its step counts stay tensors)."""
    if compiled:
        return {"foreach": True, "fused": None, "capturable": True}
    return {"foreach": None, "fused": True, "capturable": False}


def set_lr(optimizer: torch.optim.Optimizer, lr: float) -> None:
    """Set every parameter group's lr in place: the lr is a tensor (``PPOStep.own_optimizer``),
    so a compiled step does not recompile as it anneals."""
    for group in optimizer.param_groups:
        group["lr"].fill_(lr)


def critic_step(
    agent: IPPOAgent,
    optimizer: torch.optim.Optimizer,
    cfg: IPPOConfig,
    minibatch: Minibatch,
    entropy_coef: float,
) -> Tensor:
    """A step with the actor left as it is (``critic_warmup``): the value loss alone, the critics'
    gradient clip and step (Adam passes over parameters without a gradient); ``PPOStep``'s
    values, the policy's and its ratio's 0."""
    obs, _, _, _, returns = minibatch
    value_loss = critic_loss(agent, obs, returns)
    optimizer.zero_grad(set_to_none=True)
    (cfg.value_coef * value_loss).backward()
    grad_norm = clip_grad_norm(agent.critic.parameters(), cfg.max_grad_norm)
    optimizer.step()
    with torch.no_grad():
        log_probs = torch.log_softmax(agent.logits(obs), dim=-1)
        entropy = -(log_probs.exp() * log_probs).sum(-1).mean()
    zero = value_loss.new_zeros(())
    return torch.stack((zero, value_loss.detach(), entropy, zero, zero, grad_norm))


def ppo_update(
    agent: IPPOAgent,
    batch: Rollout,
    cfg: IPPOConfig,
    entropy_coef: float,
    generator: torch.Generator,
    step: PPOStep,
    critic_only: bool = False,
) -> dict[str, float]:
    """``epochs`` passes of clipped-surrogate PPO over the rollout, in ``minibatches`` chunks,
    each trained on by ``step``, or by its ``critic_only`` step (``critic_only``)."""
    obs = batch.obs.flatten(0, 1)  # [B, N, D] with B = T * E (agents of one env-step stay together)
    actions, old_logp = batch.actions.flatten(0, 1), batch.logp.flatten(0, 1)
    adv_all, ret_all = batch.advantages.flatten(0, 1), batch.returns.flatten(0, 1)
    if agent.value_norm is not None:  # the statistics the whole update standardises with
        agent.value_norm.update(ret_all)
    size = obs.shape[0]
    mb = max(1, size // cfg.minibatches)
    sums = obs.new_zeros(len(STAT_NAMES) + 1)
    count = 0
    train_on = step.critic_only if critic_only else step
    for _ in range(cfg.epochs):
        order = torch.randperm(size, generator=generator).to(obs.device)
        # Shuffled once per epoch, so each minibatch is a contiguous slice (one gather per tensor
        # and epoch, not one per minibatch); the same minibatches as indexing by order's chunks.
        # index_select: the same rows as part[order], faster on the CPU.
        e_obs, e_act, e_logp, e_adv, e_ret = (
            part.index_select(0, order) for part in (obs, actions, old_logp, adv_all, ret_all)
        )
        for start in range(0, size - mb + 1, mb):
            part = slice(start, start + mb)
            sums += train_on((e_obs[part], e_act[part], e_logp[part], e_adv[part], e_ret[part]),
                             entropy_coef)  # fmt: skip
            count += 1
    means = (sums / max(count, 1)).tolist()
    return {f"loss/{k}": v for k, v in zip((*STAT_NAMES, "grad_norm"), means, strict=True)}


class ActorPolicy:
    """What a trainer of an ``IPPOAgent``'s actor (IPPO, MAPPO, imitation) gives the driver to
    evaluate and move its policy."""

    agent: IPPOAgent
    env: BatchedEnv
    generator: torch.Generator
    action_generator: torch.Generator
    iteration: int

    def core_state(self) -> dict[str, Any]:
        """What every such trainer checkpoints: networks, generators, env, iteration."""
        return {
            "agent": self.agent.state_dict(),
            "generator": self.generator.get_state(),
            "action_generator": self.action_generator.get_state().cpu(),
            "env": self.env.state_dict(),
            "iteration": self.iteration,
        }

    def load_core_state(self, state: dict[str, Any]) -> None:
        """``core_state``'s part of a ``state_dict`` back into the trainer."""
        self.agent.load_state_dict(state["agent"])
        self.generator.set_state(state["generator"])
        self.action_generator.set_state(state["action_generator"])
        self.env.load_state_dict(state["env"])
        self.iteration = int(state["iteration"])

    def policy(self, greedy: bool, generator: torch.Generator | None = None) -> Policy:
        """The current decentralised policy for evaluation: obs -> (actions, probabilities)."""
        agent = self.agent
        return logits_policy(lambda obs: agent.logits(agent.normalize(obs)), greedy, generator)

    def parameters_finite(self) -> bool:
        return all_finite(self.agent.parameters())

    def load_policy_state(self, state: dict[str, Any]) -> None:
        """Only what acting needs (the actor and the observation statistics), so a policy can be
        evaluated on an env whose critic input differs (another N), or start another run."""
        load_parts(self.agent, state["agent"], ("actor.", "obs_norm."))


class IPPOTrainer(ActorPolicy):
    """One IPPO run: ``iterate()`` does one rollout and one update; everything it needs to
    continue exactly is in ``state_dict()``."""

    def __init__(self, env: BatchedEnv, cfg: IPPOConfig, env_steps: int, seed: int) -> None:
        if env.config.continuous_actions:
            raise ValueError(
                "env.continuous_actions must be false for ippo and mappo (discrete actions only)"
            )
        if cfg.minibatches > env.num_envs * cfg.rollout_steps:
            raise ValueError(
                f"algo.minibatches must be <= num_envs x rollout_steps "
                f"({env.num_envs * cfg.rollout_steps}), got {cfg.minibatches}"
            )
        self.env = env
        self.cfg = cfg
        self.env_cfg = env.config
        torch.manual_seed(seed)  # network initialisation
        self.agent = IPPOAgent(env.config, cfg).to(env.device)
        self.generator = torch.Generator().manual_seed(seed)  # minibatch order (CPU)
        self.action_generator = torch.Generator(device=env.device).manual_seed(seed + 1)
        self.steps_per_iteration = env.num_envs * cfg.rollout_steps
        self.iterations = max(1, math.ceil(env_steps / self.steps_per_iteration))
        self.compiled = cfg.compile is True or (
            cfg.compile == "auto"
            and env.device.type == "cpu"
            and self.iterations >= COMPILE_ITERATIONS
        )
        """Whether this run compiles its passes and update step (``algo.compile``)."""
        self.optimizer = torch.optim.Adam(
            self.agent.parameters(), lr=torch.tensor(cfg.lr), eps=1e-5, **adam_form(self.compiled)
        )
        # Fixed shapes (a rollout's envs, a minibatch's rows): compiled once, never again.
        self.passes = Passes.compiled() if self.compiled else Passes()
        self.update_step = PPOStep(self.agent, self.optimizer, cfg, self.compiled)
        self.iteration = 0
        self.anneal_from: int | None = 0
        """Iteration from which lr and entropy anneal to the end of the budget (None: held at
        their starting values; a curriculum holds them in its earlier stages), and never before
        PPO begins."""
        self.imitation_iterations = math.ceil(cfg.imitation_steps / self.steps_per_iteration)
        """The first iterations, which imitate (``algo.imitation_steps``; a budget can end
        among them, and a larger one, on resume, goes on with them)."""
        generators = (self.generator, self.action_generator)
        self.dagger = (
            Dagger(self.agent, env, cfg, cfg.rollout_steps, generators)
            if self.imitation_iterations else None
        )  # fmt: skip

    @property
    def env_steps(self) -> int:
        return self.iteration * self.steps_per_iteration

    def set_env(self, env: BatchedEnv) -> None:
        """Train on ``env`` from now on (a curriculum's next stage: another N; networks whose
        weights fit any N only). Same number of envs, so an iteration's samples stay."""
        if env.num_envs != self.env.num_envs:
            raise ValueError(f"the new env has {env.num_envs} envs, not {self.env.num_envs}")
        self.agent.set_env_config(env.config)
        self.env = env
        self.env_cfg = env.config
        if self.dagger is not None:
            self.dagger.set_env(env)

    @property
    def progress(self) -> float:
        """How far the schedules (lr, entropy) have annealed: 0 at ``anneal_from``, 1 at the end."""
        if self.anneal_from is None:
            return 0.0
        start = max(self.anneal_from, self.imitation_iterations)
        left = self.iterations - start
        return max(0.0, (self.iteration - start) / left) if left > 0 else 1.0

    @property
    def imitating(self) -> bool:
        """Whether the next iteration imitates (``algo.imitation_steps``)."""
        return self.iteration < self.imitation_iterations

    def iterate(self) -> dict[str, float]:
        """One rollout and one PPO update (or, in the imitation steps, one DAgger iteration);
        returns that iteration's train/, loss/, time/ values."""
        if self.dagger is not None and self.imitating:
            row = self.dagger.iterate(self.iteration, self.imitation_iterations)
            self.iteration += 1
            return row
        cfg = self.cfg
        progress = self.progress
        # Set every iteration (not only when annealing), so a resumed run uses the config's lr.
        lr = cfg.lr * (1.0 - progress) if cfg.anneal_lr else cfg.lr
        set_lr(self.optimizer, lr)
        entropy_coef = cfg.entropy_coef + (cfg.entropy_coef_final - cfg.entropy_coef) * progress
        t0 = time.perf_counter()
        batch = collect(self.agent, self.env, cfg, self.action_generator, self.passes)
        t1 = time.perf_counter()
        row = ppo_update(
            self.agent, batch, cfg, entropy_coef, self.generator,
            self.update_step,
            critic_only=self.iteration < self.imitation_iterations + cfg.critic_warmup,
        )  # fmt: skip
        t2 = time.perf_counter()
        self.iteration += 1
        if batch.episode_returns.numel():
            row.update(episode_rows(batch.episode_returns))
        row["train/lr"] = lr
        row["train/entropy_coef"] = entropy_coef
        row["time/rollout_s"] = t1 - t0
        row["time/update_s"] = t2 - t1
        return row

    def state_dict(self) -> dict[str, Any]:
        return {
            **self.core_state(),
            "optimizer": self.optimizer.state_dict(),
            # The label buffer, until PPO begins (PPO does not read it).
            **({"dagger": self.dagger.state_dict()} if self.dagger and self.imitating else {}),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.load_core_state(state)
        self.optimizer.load_state_dict(state["optimizer"])
        self.update_step.own_optimizer()
        state_like_parameters(self.optimizer)
        if self.dagger is not None and self.imitating:
            self.dagger.load_state_dict(state["dagger"])


def make_trainer(env: BatchedEnv, cfg: IPPOConfig, env_steps: int, seed: int) -> IPPOTrainer:
    """The registry's entry point (see ``spreadlab.algos.ALGOS``)."""
    return IPPOTrainer(env, cfg, env_steps, seed)
