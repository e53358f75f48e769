"""Field checks for config dataclasses: each raises ``ValueError("<field> must ..., got ...")``.

The config loader prefixes the section path, so users read ``algo.lr must be > 0, got 0.0``.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any


def at_least(obj: Any, names: Iterable[str], minimum: float) -> None:
    for name in names:
        value = getattr(obj, name)
        if value < minimum:
            raise ValueError(f"{name} must be >= {minimum}, got {value}")


def positive(obj: Any, names: Iterable[str]) -> None:
    for name in names:
        value = getattr(obj, name)
        if not value > 0:
            raise ValueError(f"{name} must be > 0, got {value}")


def in_unit_interval(obj: Any, names: Iterable[str]) -> None:
    for name in names:
        value = getattr(obj, name)
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {value}")


def one_of(obj: Any, name: str, choices: Iterable[str]) -> None:
    options = tuple(choices)
    value = getattr(obj, name)
    if value not in options:
        raise ValueError(f"{name} must be one of {', '.join(options)}, got {value!r}")
