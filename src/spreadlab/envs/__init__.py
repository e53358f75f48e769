"""Environments: the batched torch simple_spread and the PettingZoo reference."""

from spreadlab.envs.spread import SpreadConfig, SpreadEnv, SpreadState

__all__ = ["SpreadConfig", "SpreadEnv", "SpreadState"]
