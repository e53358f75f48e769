"""spreadlab's batched env as a BenchMARL task (BenchMARL's custom-task route).

``spread_task(n_agents=3, ...)`` is a BenchMARL ``TaskClass`` over ``SpreadTorchRLEnv``: hand it to
``benchmarl.experiment.Experiment(task=...)`` as any BenchMARL task, and every BenchMARL algorithm
trains on the batched env (one env of batch size ``num_envs``, no ``SerialEnv`` of single envs):

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig
    from spreadlab.envs.benchmarl import spread_task

    Experiment(task=spread_task(n_agents=3), algorithm_config=MappoConfig.get_from_yaml(),
               model_config=MlpConfig.get_from_yaml(), seed=0,
               config=ExperimentConfig.get_from_yaml()).run()

The task's config holds any ``SpreadConfig`` field (``n_agents``, ``max_cycles``,
``num_landmark_neighbors``, ...); ``continuous_actions`` comes from the algorithm, as BenchMARL
decides it. BenchMARL is not a spreadlab dependency: it needs torchvision, whose PyPI build does not
load beside the CPU torch 2.13.0, so it lives in its own environment
(``bash benchmarks/benchmarl/setup.sh``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from benchmarl.environments.common import TaskClass
from torchrl.data import Composite
from torchrl.envs import EnvBase

from spreadlab.envs.config import SpreadConfig
from spreadlab.envs.torchrl import GROUP, SpreadTorchRLEnv

ENV_NAME = "spreadlab"
_FIELDS = {f.name for f in dataclasses.fields(SpreadConfig)}


class SpreadTask(TaskClass):
    """simple_spread on ``SpreadEnv``; ``config`` holds ``SpreadConfig`` fields."""

    def spread_config(self, continuous_actions: bool) -> SpreadConfig:
        unknown = sorted(set(self.config) - _FIELDS - {"continuous_actions"})
        if unknown:
            raise ValueError(f"unknown SpreadConfig field(s) in the task config: {unknown}")
        settings = {k: v for k, v in self.config.items() if k != "continuous_actions"}
        return SpreadConfig(**settings, continuous_actions=continuous_actions)

    def get_env_fun(
        self, num_envs: int, continuous_actions: bool, seed: int | None, device: Any
    ) -> Callable[[], EnvBase]:
        config = self.spread_config(continuous_actions)
        return lambda: SpreadTorchRLEnv(
            config, num_envs=num_envs, device=device, seed=0 if seed is None else seed
        )

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return True

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return int(env.spread_env.config.max_cycles)

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return {GROUP: [f"agent_{i}" for i in range(env.n_agents)]}

    def observation_spec(self, env: EnvBase) -> Composite:
        return env.full_observation_spec_unbatched.clone()

    def info_spec(self, env: EnvBase) -> Composite | None:
        return None

    def state_spec(self, env: EnvBase) -> Composite | None:
        return None

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched.clone()

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    @staticmethod
    def env_name() -> str:
        return ENV_NAME


def spread_task(**settings: Any) -> SpreadTask:
    """The BenchMARL task for ``SpreadConfig(**settings)`` (mpe2's simple_spread by default)."""
    task = SpreadTask(name="simple_spread", config=dict(settings))
    task.spread_config(bool(settings.get("continuous_actions", False)))  # fail here, not later
    return task
