"""QMIX (Rashid et al. 2018): ``Q_tot = f(Q_1, ..., Q_N; s)``, monotonic in every ``Q_i``.

The mixing network is a two-layer network over the agents' chosen Q-values whose weights come from
hypernetworks on the global state ``s`` and are made non-negative by an absolute value, so
``dQ_tot / dQ_i >= 0``: the greedy joint action of ``Q_tot`` is every agent's greedy action in its
own ``Q_i``, and execution stays decentralised. Biases are unconstrained (the last one is a small
network V(s)), as in the paper (section 4.1). The training loop is ``spreadlab.algos.qlearning``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor, nn

from spreadlab.algos.qlearning import Mixer, QConfig, QTrainer
from spreadlab.common import validation as check
from spreadlab.envs.spread import BatchedEnv
from spreadlab.roles import Role


@dataclass(frozen=True)
class QMIXConfig(QConfig):
    """QMIX's settings: every Q-learner's, and the mixer's sizes, with the defaults its search
    chose (results/tune_qmix.json): VDN's and IQL's choice, larger batches from a larger replay,
    a wider network, a shorter horizon and a shorter exploration schedule, at QMIX's own slower
    target step."""

    ROLES: ClassVar[dict[str, Role]] = dict.fromkeys(
        ("mixing_embed", "hypernet_hidden"), Role.FIXED
    )
    """Keys a resumed run must keep (they shape the networks or the samples per iteration)."""

    hidden: int = 128
    gamma: float = 0.95
    buffer_episodes: int = 10000
    batch_size: int = 1024
    epsilon_fraction: float = 0.05
    target_tau: float = 0.001
    """Polyak step of the target networks per gradient step: ten times slower than the other
    Q-learners' 0.01, which let QMIX diverge within 1M env steps here (docs/algorithms.md)."""
    mixing_embed: int = 32
    """Width of the mixing network's hidden layer."""
    hypernet_hidden: int = 64
    """Width of the hidden layer of the hypernetworks that produce the mixing weights."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check.at_least(self, ("mixing_embed", "hypernet_hidden"), 1)


class QMixer(Mixer):
    """``[B, N]`` chosen Q-values and ``[B, S]`` states -> ``[B]`` team values."""

    def __init__(self, n_agents: int, state_dim: int, embed: int, hidden: int) -> None:
        super().__init__()
        self.n_agents, self.embed = n_agents, embed

        def hyper(n_out: int) -> nn.Module:
            return nn.Sequential(nn.Linear(state_dim, hidden), nn.ReLU(), nn.Linear(hidden, n_out))

        self.hyper_w1 = hyper(n_agents * embed)
        self.hyper_w2 = hyper(embed)
        self.hyper_b1 = nn.Linear(state_dim, embed)
        self.value = hyper(1)

    def forward(self, q: Tensor, state: Tensor) -> Tensor:
        b = q.shape[0]
        w1 = self.hyper_w1(state).abs().view(b, self.n_agents, self.embed)
        b1 = self.hyper_b1(state).view(b, 1, self.embed)
        hidden = nn.functional.elu(torch.bmm(q.view(b, 1, self.n_agents), w1) + b1)  # [B, 1, H]
        w2 = self.hyper_w2(state).abs().view(b, self.embed, 1)
        return (torch.bmm(hidden, w2)).view(b) + self.value(state).view(b)


def make_trainer(env: BatchedEnv, cfg: QMIXConfig, env_steps: int, seed: int) -> QTrainer:
    # The mixer's initialisation; the trainer then reseeds with the same seed for the agents'
    # networks (two different modules: sharing a stream start does no harm).
    torch.manual_seed(seed)
    mixer = QMixer(env.n_agents, env.state_dim, cfg.mixing_embed, cfg.hypernet_hidden)
    return QTrainer(env, cfg, mixer, env_steps, seed, "qmix")
