"""Environments: the batched torch simple_spread and the PettingZoo reference behind one API.

Importing the package does not import torch: ``SpreadEnv`` and ``SpreadState`` are loaded from
``spreadlab.envs.spread`` on first use, and ``make_env`` imports its backend when called, so
``spreadlab.envs.config`` (the settings and world constants) stays torch-free.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from spreadlab.envs.config import SpreadConfig

if TYPE_CHECKING:
    import torch

    from spreadlab.envs.spread import BatchedEnv, SpreadEnv, SpreadState

BACKENDS = ("torch", "pettingzoo")


def make_env(
    config: SpreadConfig,
    backend: str = "torch",
    num_envs: int = 1,
    device: str | torch.device = "cpu",
    seed: int = 0,
    dtype: str | torch.dtype = "float32",
    **torch_options: Any,
) -> BatchedEnv:
    """A batched env on the chosen backend: ``torch`` (``SpreadEnv``, fast) or ``pettingzoo``
    (mpe2 + SuperSuit, the paper's pipeline). Both have the same ``reset``/``step`` contract.

    ``torch_options`` (``compile``, ``check_actions``) apply to the torch backend only.
    """
    if backend == "torch":
        from spreadlab.envs.spread import SpreadEnv

        return SpreadEnv(config, num_envs, device=device, seed=seed, dtype=dtype, **torch_options)
    if backend == "pettingzoo":
        from spreadlab.envs.pettingzoo import PettingZooSpreadEnv

        return PettingZooSpreadEnv(config, num_envs, device=device, seed=seed, dtype=dtype)
    raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")


def __getattr__(name: str) -> Any:
    """``SpreadEnv`` and ``SpreadState`` on first use (importing them imports torch)."""
    if name in ("SpreadEnv", "SpreadState"):
        from spreadlab.envs import spread

        return getattr(spread, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["BACKENDS", "SpreadConfig", "SpreadEnv", "SpreadState", "make_env"]
