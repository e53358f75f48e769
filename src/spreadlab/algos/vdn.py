"""VDN: value decomposition networks (Sunehag et al. 2018): ``Q_tot(s, a) = sum_i Q_i(o_i, a_i)``.

The team's Q is the sum of the agents' Q-values, trained on the team reward (the sum of the
agents' rewards); each agent still acts greedily on its own ``Q_i``, and since the sum is
maximised by maximising each term, decentralised greedy actions are greedy for ``Q_tot``. The
training loop is ``spreadlab.algos.qlearning``.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from spreadlab.algos.qlearning import Mixer, QConfig, QTrainer
from spreadlab.envs.spread import BatchedEnv


@dataclass(frozen=True)
class VDNConfig(QConfig):
    """VDN's settings: those of every Q-learner, with the defaults its search chose
    (results/tune_vdn.json): larger batches from a
    larger replay, a wider network, a shorter horizon and a shorter exploration schedule."""

    hidden: int = 128
    gamma: float = 0.95
    buffer_episodes: int = 10000
    batch_size: int = 1024
    epsilon_fraction: float = 0.05


class SumMixer(Mixer):
    """``Q_tot = sum_i Q_i``, ``[B, N] -> [B]`` (the state is not used)."""

    def forward(self, q: Tensor, state: Tensor) -> Tensor:
        return q.sum(-1)


def make_trainer(env: BatchedEnv, cfg: VDNConfig, env_steps: int, seed: int) -> QTrainer:
    return QTrainer(env, cfg, SumMixer(), env_steps, seed, "vdn")
