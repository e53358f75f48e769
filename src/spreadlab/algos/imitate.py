"""``algo=imitate``: the IPPO actor trained by DAgger alone (``algos/dagger.py``) for its whole
budget, from the scripted oracle or a teacher of one's own (``algos/teachers.py``).

The student is the actor IPPO uses (``IPPOAgent``: ``net=mlp`` or ``attention``, the same
network keys), so a PPO run can start from it (``train.init_from``); an IPPO run can also
imitate first by itself (``algo.imitation_steps``), in one run directory.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import torch

from spreadlab.algos.dagger import Dagger, DaggerConfig
from spreadlab.algos.ippo import ActorPolicy, IPPOAgent, IPPOConfig, NetworkConfig
from spreadlab.algos.teachers import Teacher
from spreadlab.common import validation as check
from spreadlab.envs.spread import BatchedEnv
from spreadlab.roles import Role


@dataclass(frozen=True)
class ImitateConfig(NetworkConfig, DaggerConfig):
    """DAgger's settings; the student's network keys are IPPO's (``NetworkConfig``)."""

    ROLES: ClassVar[dict[str, Role]] = dict.fromkeys(("num_envs", "rollout_steps"), Role.FIXED)
    """The env a checkpoint holds and the samples per iteration (and ``DaggerConfig``'s)."""

    num_envs: int = 256
    """Parallel envs per rollout."""
    rollout_steps: int = 25
    """Steps per env per rollout (25 = one whole episode at max_cycles 25)."""

    def __post_init__(self) -> None:
        NetworkConfig.__post_init__(self)
        DaggerConfig.__post_init__(self)
        check.at_least(self, ("num_envs", "rollout_steps"), 1)

    def student(self) -> IPPOConfig:
        """The IPPO config whose actor is the student (its critic, on the agent's own
        observation, is never trained)."""
        return IPPOConfig(**dataclasses.asdict(self.network()), centralized_critic=False)


class ImitateTrainer(ActorPolicy):
    """One DAgger run: ``iterate()`` does one mixed rollout, labels it and fits the student;
    everything it needs to continue exactly is in ``state_dict()``."""

    def __init__(
        self,
        env: BatchedEnv,
        cfg: ImitateConfig,
        env_steps: int,
        seed: int,
        teacher: Teacher | None = None,
    ) -> None:
        """``teacher``: a planner of one's own instead of ``algo.teacher``."""
        self.env = env
        self.cfg = cfg
        self.env_cfg = env.config
        torch.manual_seed(seed)  # network initialisation
        self.agent = IPPOAgent(env.config, cfg.student()).to(env.device)
        self.generator = torch.Generator().manual_seed(seed)  # minibatches (CPU)
        self.action_generator = torch.Generator(device=env.device).manual_seed(seed + 1)
        generators = (self.generator, self.action_generator)
        self.dagger = Dagger(self.agent, env, cfg, cfg.rollout_steps, generators, teacher)
        self.steps_per_iteration = env.num_envs * cfg.rollout_steps
        self.iterations = max(1, math.ceil(env_steps / self.steps_per_iteration))
        self.iteration = 0

    @property
    def env_steps(self) -> int:
        return self.iteration * self.steps_per_iteration

    def iterate(self) -> dict[str, float]:
        """One labelled rollout and one fit; that iteration's train/, loss/, time/ values."""
        row = self.dagger.iterate(self.iteration, self.iterations)
        self.iteration += 1
        return row

    def state_dict(self) -> dict[str, Any]:
        return {**self.core_state(), "dagger": self.dagger.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.load_core_state(state)
        self.dagger.load_state_dict(state["dagger"])


def make_trainer(env: BatchedEnv, cfg: ImitateConfig, env_steps: int, seed: int) -> ImitateTrainer:
    """The registry's entry point (see ``spreadlab.algos.ALGOS``)."""
    return ImitateTrainer(env, cfg, env_steps, seed)
