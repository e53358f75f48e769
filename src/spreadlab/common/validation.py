"""Field checks for config dataclasses: each raises ``ValueError("<field> must ..., got ...")``.

The config loader prefixes the section path, so users read ``algo.lr must be > 0, got 0.0``.
"""

from __future__ import annotations

import decimal
from collections.abc import Iterable
from typing import Any

from spreadlab.envs.config import MAX_SEED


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


INT64_MIN, INT64_MAX = -(2**63), MAX_SEED
"""The range of integer settings: counters and seeds are 64-bit in torch and in checkpoints
(the largest is the largest seed torch takes)."""


def exact_int(value: Any) -> int | None:
    """An integer from YAML or a command-line string, exactly (``10_000_000``, ``1e6`` and
    ``2.0`` are integers; ``1.5`` and ``true`` are not), or None. Digits are parsed as
    integers, never through a float, so a large value is never rounded."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        return int(value) if value.is_integer() else None
    if not isinstance(value, str):
        return None
    text = value.strip().replace("_", "")
    try:
        return int(text)
    except ValueError:
        pass
    try:
        exact = decimal.Decimal(text)
    except decimal.InvalidOperation:
        return None
    if not exact.is_finite() or exact != exact.to_integral_value():
        return None
    if exact.adjusted() > 18:  # past int64 whatever its digits: never build a huge int
        return INT64_MIN - 1 if exact < 0 else INT64_MAX + 1
    return int(exact)
