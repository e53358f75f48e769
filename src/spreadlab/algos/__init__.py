"""The algorithm registry: name -> (config class, trainer factory), and the variants: names
beside the registry's for an algorithm with other settings.

A trainer factory takes ``(env, config, env_steps, seed)`` and returns a ``Trainer``
(``spreadlab.algos.base``: what ``spreadlab.training`` calls to drive any of them the same way,
with run directory, evaluation, checkpoints and resume). The registry's type makes mypy check
every factory's trainer against that protocol.
"""

from __future__ import annotations

from typing import NamedTuple

from spreadlab.algos import imitate, ippo, iql, maddpg, mappo, qmix, references, vdn
from spreadlab.algos.base import Trainer, TrainerFactory


class Algo(NamedTuple):
    config: type
    """The algorithm's frozen config dataclass (the ``algo.*`` keys); ``make_trainer`` takes an
    instance of it."""
    make_trainer: TrainerFactory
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
    "imitate": Algo(
        imitate.ImitateConfig,
        imitate.make_trainer,
        "DAgger: the IPPO actor fitted to the scripted oracle's labels from the env's state",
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


class Variant(NamedTuple):
    """A registered algorithm with other settings, under a name of its own (``spreadlab compare``
    and sweeps accept it wherever they accept an algorithm)."""

    algo: str
    """The registered algorithm (a key of ``ALGOS``)."""
    settings: tuple[str, ...]
    """``algo.KEY=VALUE`` overrides, applied before the caller's own."""
    summary: str


VARIANTS: dict[str, Variant] = {
    "ippo-ns": Variant("ippo", ("algo.share_parameters=false",), "IPPO, one network per agent"),
    "ippo-local": Variant(
        "ippo",
        ("algo.centralized_critic=false",),
        "IPPO, each critic on its own observation (de Witt et al. 2020)",
    ),
    "ippo-assignment": Variant(
        "ippo",
        ("algo.credit=assignment",),
        "IPPO, each agent rewarded for its own landmark of the nearest matching",
    ),
    "ippo-attention": Variant(
        "ippo",
        ("algo.net=attention", "algo.agent_ids=false"),
        "IPPO with entity-attention networks (one set of weights for any N)",
    ),
    "mappo-attention": Variant(
        "mappo",
        ("algo.net=attention", "algo.agent_ids=false"),
        "MAPPO with entity-attention networks (one set of weights for any N)",
    ),
}

__all__ = ["ALGOS", "VARIANTS", "Algo", "Trainer", "TrainerFactory", "Variant"]
