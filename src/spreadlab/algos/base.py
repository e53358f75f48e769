"""The trainer contract: what ``spreadlab.training`` (the loop, evaluation, checkpoints, resume)
calls on every registered algorithm, so one driver runs them all the same way.

A trainer owns its env, networks, optimisers, replay and generators; ``state_dict`` holds all of
them, so a run restored from it (with the global generators that ``common/checkpoint.rng_states``
captures beside it) writes the same next rows as one never interrupted.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import torch

from spreadlab.envs.spread import BatchedEnv
from spreadlab.eval.rollout import Policy


@runtime_checkable
class Trainer(Protocol):
    """One run of one algorithm, driven iteration by iteration to its env-step budget."""

    @property
    def iteration(self) -> int:
        """Iterations done so far (0 when fresh; restored by ``load_state_dict``)."""
        ...

    @property
    def iterations(self) -> int:
        """Iterations in the budget; the driver stops once ``iteration`` reaches it."""
        ...

    @property
    def steps_per_iteration(self) -> int:
        """Env steps one ``iterate`` takes (0 for a policy that does not train)."""
        ...

    @property
    def env_steps(self) -> int:
        """Env steps taken so far: ``iteration * steps_per_iteration``."""
        ...

    def iterate(self) -> dict[str, float]:
        """One iteration (collection and updates); its ``train/``, ``loss/`` and ``time/`` rows."""
        ...

    def policy(self, *, greedy: bool, generator: torch.Generator | None = None) -> Policy:
        """The current policy for evaluation: greedy, or sampled from ``generator`` alone
        (keywords only here, so mypy holds every trainer to these names)."""
        ...

    def parameters_finite(self) -> bool:
        """False once any weight is NaN or infinite (the driver then fails the run)."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly, in types ``torch.load(weights_only=True)``
        reads; tensors may share storage with the trainer, so save or copy before iterating."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from a ``state_dict`` of a trainer of the same env and networks; a KeyError,
        ValueError or RuntimeError says it does not fit (the driver reports it)."""
        ...

    def load_policy_state(self, state: dict[str, Any]) -> None:
        """Load only what acting needs from a ``state_dict`` (e.g. of a run at another N); the
        same errors as ``load_state_dict`` where the policy's part does not fit."""
        ...


TrainerFactory = Callable[[BatchedEnv, Any, int, int], Trainer]
"""``(env, the algorithm's config, env-step budget, seed) -> a fresh Trainer``: how
``spreadlab.training.build_trainer`` calls an ``Algo.make_trainer``."""
