"""What every learning test does: train a trainer to its budget, then score it beside random play
on the same evaluation episodes."""

from __future__ import annotations

import torch

from spreadlab.algos import Trainer
from spreadlab.envs.spread import SpreadConfig
from spreadlab.eval.metrics import compute_metrics
from spreadlab.eval.rollout import rollout_episodes


def random_policy(obs: torch.Tensor) -> tuple[torch.Tensor, None]:
    return torch.randint(0, 5, obs.shape[:2]), None


def train_and_score(
    trainer: Trainer, env_cfg: SpreadConfig, episodes: int = 200
) -> tuple[dict[str, float], dict[str, float], dict[str, float]]:
    """(learned greedy metrics, random metrics, the last iteration's row)."""
    row: dict[str, float] = {}
    while trainer.iteration < trainer.iterations:
        row = trainer.iterate()
    learned = rollout_episodes(trainer.policy(greedy=True), env_cfg, episodes)
    rand = rollout_episodes(random_policy, env_cfg, episodes)
    return compute_metrics(learned).summary(), compute_metrics(rand).summary(), row
