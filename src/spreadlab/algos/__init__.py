"""The algorithm registry: name -> (config class, trainer factory).

A trainer factory takes ``(env, config, env_steps, seed)`` and returns an object with
``iterate() -> dict``, ``iterations``, ``iteration``, ``env_steps``, ``policy(greedy, generator)``,
``parameters_finite()``, ``state_dict()`` and ``load_state_dict()``; ``spreadlab.training`` drives
any of them the same way (run directory, evaluation, checkpoints, resume).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

from spreadlab.algos import ippo, iql, maddpg, mappo, qmix, references, vdn


class Algo(NamedTuple):
    config: type
    make_trainer: Callable[..., Any]
    summary: str


ALGOS: dict[str, Algo] = {
    "ippo": Algo(
        ippo.IPPOConfig,
        ippo.make_trainer,
        "independent PPO actors, per-agent critics on the global state",
    ),
    "mappo": Algo(
        mappo.MAPPOConfig,
        mappo.make_trainer,
        "PPO, shared actor and centralised critic (agent id), value normalization",
    ),
    "qmix": Algo(
        qmix.QMIXConfig,
        qmix.make_trainer,
        "Q-learning with a monotonic mixing network on the global state",
    ),
    "vdn": Algo(vdn.VDNConfig, vdn.make_trainer, "Q-learning of the sum of the agents' Q-values"),
    "iql": Algo(iql.IQLConfig, iql.make_trainer, "independent Q-learners on their own rewards"),
    "maddpg": Algo(
        maddpg.MADDPGConfig,
        maddpg.make_trainer,
        "deterministic-policy actors (Gumbel-softmax) with a centralised critic per agent",
    ),
    "random": Algo(
        references.RandomConfig,
        references.make_random,
        "uniform random actions (the floor; no training)",
    ),
    "scripted": Algo(
        references.ScriptedConfig,
        references.make_scripted,
        "assignment + stopping-point lookahead oracle from each agent's observation (no training)",
    ),
}

VARIANTS: dict[str, tuple[str, tuple[str, ...], str]] = {
    "ippo-ns": ("ippo", ("algo.share_parameters=false",), "IPPO, one network per agent"),
    "ippo-local": (
        "ippo",
        ("algo.centralized_critic=false",),
        "IPPO, each critic on its own observation (de Witt et al. 2020)",
    ),
}
"""Names beside the registry's: an algorithm with other settings."""

Trainer = Any

__all__ = ["ALGOS", "VARIANTS", "Algo", "Trainer"]
