"""What each config key is to a run, declared once, on the config classes.

A config dataclass lists its keys that are not plain experiment settings in a class attribute
``ROLES = {"field": Role.X, ...}``; every other field has ``Role.EXPERIMENT``. Subclasses inherit
their parents' roles and may override them. Three rules follow from the roles alone:

* resuming a run refuses a change to any ``FIXED`` or ``PLACEMENT`` key;
* a sweep (or compare, reproduce) keeps an existing run directory only if every key but the
  ``LOGGING`` ones is the same;
* analysis pools runs whose ``EXPERIMENT`` and ``FIXED`` keys are the same as seeds of one
  experiment (``PLACEMENT`` and ``LOGGING`` keys do not change what is learned).

This module imports nothing heavy, so algorithm configs and the analysis side can both use it.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

ALGO_LOGGING_KEYS = ("compile",)
"""Algorithm keys whose role is ``LOGGING`` wherever a config has them (``algo.compile``: the same
function to float rounding, compiled or not). ``config.experiment_settings`` reads saved configs
without importing any algorithm, so it knows them by name; a test holds every registered
algorithm config to this list."""


class Role(enum.Enum):
    FIXED = "fixed"
    """Defines the experiment and may not change on resume: the env, the networks' shapes, the
    step count per iteration, the algorithm."""
    EXPERIMENT = "experiment"
    """Defines the experiment; a resume may change it (a larger budget, a learning rate)."""
    PLACEMENT = "placement"
    """Which instance of an experiment, or where it runs (the seed, the device): fixed on
    resume, but runs differing only here are seeds of one experiment."""
    LOGGING = "logging"
    """How a run reports and is kept (progress output, checkpoint cadence, compiling the env):
    free on resume, and not part of the experiment."""

    @property
    def fixed_on_resume(self) -> bool:
        return self in (Role.FIXED, Role.PLACEMENT)

    @property
    def defines_experiment(self) -> bool:
        return self in (Role.FIXED, Role.EXPERIMENT)


def roles(cls: type) -> dict[str, Role]:
    """Every field of dataclass ``cls`` and its role. A ``ROLES`` entry that names no field of
    its class is a TypeError (a misspelt key must never silently stop protecting a run)."""
    out = {f.name: Role.EXPERIMENT for f in dataclasses.fields(cls)}
    for klass in reversed(cls.__mro__):
        declared: dict[str, Role] = klass.__dict__.get("ROLES", {})
        for name, role in declared.items():
            if name not in out or not isinstance(role, Role):
                raise TypeError(f"{klass.__name__}.ROLES: {name!r} is not a field with a Role")
            out[name] = role
    return out


def flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts -> ``{"env.n_agents": 3, ...}``."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


__all__ = ["Role", "flatten", "roles"]
