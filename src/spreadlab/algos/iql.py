"""IQL: independent Q-learning (Tan 1993) with deep Q-networks, each agent on its own reward.

Every agent treats the others as part of the environment. With ``share_parameters`` (the default)
the agents share one Q-network told apart by an agent id, as in EPyMARL's IQL. The training loop
(replay, n-step double-Q targets, epsilon schedule, target networks) is
``spreadlab.algos.qlearning``.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from spreadlab.algos.qlearning import Mixer, QConfig, QTrainer
from spreadlab.envs.spread import BatchedEnv


@dataclass(frozen=True)
class IQLConfig(QConfig):
    """IQL's settings: those of every Q-learner, with the defaults its search chose
    (results/tune_iql.json), the same point VDN's search chose."""

    hidden: int = 128
    gamma: float = 0.95
    buffer_episodes: int = 10000
    batch_size: int = 1024
    epsilon_fraction: float = 0.05


class Independent(Mixer):
    """No mixing: each agent's chosen Q-value is trained on that agent's own reward."""

    team = False

    def forward(self, q: Tensor, state: Tensor) -> Tensor:
        return q


def make_trainer(env: BatchedEnv, cfg: IQLConfig, env_steps: int, seed: int) -> QTrainer:
    return QTrainer(env, cfg, Independent(), env_steps, seed, "iql")
