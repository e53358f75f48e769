"""MAPPO (Yu et al. 2022, "The surprising effectiveness of PPO in cooperative multi-agent games").

MAPPO is PPO with one actor shared by all agents (told apart by an agent id), one centralised
critic on the global state (shared by the agents, told apart by the agent id: MAPPO's agent-
specific global state), GAE and value normalization. Every one of those parts is already a
switch of this package's PPO (``spreadlab.algos.ippo``), so MAPPO here is that trainer with
MAPPO's choices as defaults. The fast IPPO preset already shares its networks and, as the
paper's IPPO does (section 3.3), feeds the global state to the critic, so the one part that
differs from ``algo=ippo`` is value normalization (``value_norm``): the critic learns
standardised returns. Its schedule (envs, epochs, minibatches, clip, entropy, GAE lambda, width)
is the one its search chose (``spreadlab tune mappo``). The literature's IPPO (de Witt et al.
2020: each critic on its own observation) is ``algo=ippo algo.centralized_critic=false``;
``spreadlab compare`` lists it as ``ippo-local``."""

from __future__ import annotations

from dataclasses import dataclass

from spreadlab.algos.ippo import IPPOConfig, IPPOTrainer
from spreadlab.envs.spread import BatchedEnv


@dataclass(frozen=True)
class MAPPOConfig(IPPOConfig):
    """MAPPO's settings: IPPO's keys with MAPPO's defaults."""

    share_parameters: bool = True
    """One actor (and critic trunk) for all agents, with an agent id."""
    centralized_critic: bool = True
    """The critic sees the global state (must stay true: it is what makes MAPPO)."""
    value_norm: bool = True
    """Critics learn standardised returns (running statistics of the targets)."""
    # The settings its search chose (spreadlab tune mappo; docs/algorithms.md): more envs per
    # rollout, fewer passes in smaller minibatches, a wider clip, more entropy, a longer GAE
    # horizon and wider networks than IPPO's fast preset. (Their docs are IPPOConfig's:
    # field_docs reads them through the class's bases.)
    num_envs: int = 512
    epochs: int = 5
    minibatches: int = 8
    clip: float = 0.3
    entropy_coef: float = 0.03
    gae_lambda: float = 0.98
    hidden: int = 128

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.centralized_critic:
            raise ValueError("centralized_critic must be true for mappo (use algo=ippo instead)")


def make_trainer(env: BatchedEnv, cfg: MAPPOConfig, env_steps: int, seed: int) -> IPPOTrainer:
    """The registry's entry point (see ``spreadlab.algos.ALGOS``)."""
    return IPPOTrainer(env, cfg, env_steps, seed)
