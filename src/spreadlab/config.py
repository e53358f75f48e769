"""Typed configs: nested frozen dataclasses built from YAML and ``key=value`` overrides.

One loader serves every section. Each leaf is type-checked against its dataclass field (int,
float, bool, str, optional), numbers must be finite, and unknown keys are refused; any error is a
``ConfigError`` whose message starts with the dotted key path (``algo.lr: must be > 0, got 0``),
raised before anything is written. Values come from, in order: the dataclass defaults, the preset,
the YAML file, then command-line overrides (later wins).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A bad config value; the message names the key path."""


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """``["env.n_agents=5", "algo.lr=3e-4"]`` -> nested dict of *strings* (typed later)."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip()
        if not sep or not key or any(not part for part in key.split(".")):
            raise ConfigError(f"{pair}: expected key=value (e.g. env.n_agents=5)")
        set_path(out, key.split("."), value.strip())
    return out


def set_path(tree: dict[str, Any], path: list[str], value: Any) -> None:
    """Set ``tree[a][b][c] = value`` for ``path = [a, b, c]``, creating dicts on the way."""
    node = tree
    for i, part in enumerate(path[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"{'.'.join(path[: i + 1])}: is a value, not a section")
        node = child
    node[path[-1]] = value


def merge(base: Mapping[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    """Deep merge of nested dicts; ``update`` wins."""
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def load_yaml(path: str | Path) -> dict[str, Any]:
    """A YAML mapping from a file, or a ConfigError saying what is wrong with it."""
    try:
        text = Path(path).read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read ({err.strerror or err})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise ConfigError(f"{path}: not valid YAML{where}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of keys to values at the top level")
    return data


def build(cls: type[T], values: Mapping[str, Any], path: str = "") -> T:
    """An instance of dataclass ``cls`` from a nested mapping, every leaf checked."""
    if not isinstance(values, Mapping):
        raise ConfigError(f"{path or cls.__name__}: expected a section (mapping), got {values!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(values) - set(fields))
    if unknown:
        known = ", ".join(sorted(fields))
        raise ConfigError(f"{_join(path, unknown[0])}: unknown key (known here: {known})")
    kwargs = {}
    for name, value in values.items():
        kwargs[name] = coerce(hints[name], value, _join(path, name))
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except ValueError as err:
        # Field validators name the field ("lr must be > 0"); prefix the section path.
        raise ConfigError(f"{_join(path, '')}{err}" if path else str(err)) from None


def coerce(kind: Any, value: Any, path: str) -> Any:
    """``value`` (from YAML or a command-line string) as type ``kind``, or a ConfigError."""
    origin = typing.get_origin(kind)
    if origin in (typing.Union, types.UnionType):
        options = [k for k in typing.get_args(kind) if k is not type(None)]
        is_none = value is None or (isinstance(value, str) and value.lower() in ("none", "null"))
        if is_none and type(None) in typing.get_args(kind):
            return None
        errors = []
        for option in options:
            try:
                return coerce(option, value, path)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(errors[0])
    if origin is typing.Literal:
        choices = typing.get_args(kind)
        if value not in choices:
            raise ConfigError(
                f"{path}: must be one of {', '.join(map(str, choices))}, got {value!r}"
            )
        return value
    if dataclasses.is_dataclass(kind):
        return build(kind, value, path)  # type: ignore[arg-type]
    if kind is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "yes", "on", "1"):
            return True
        if isinstance(value, str) and value.lower() in ("false", "no", "off", "0"):
            return False
        raise ConfigError(f"{path}: must be true or false, got {value!r}")
    if kind is int:
        if isinstance(value, bool):
            raise ConfigError(f"{path}: must be an integer, got {value!r}")
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str):
            try:
                number = float(value.replace("_", ""))
            except ValueError:
                number = math.nan
            if math.isfinite(number) and number.is_integer():
                return int(number)
        raise ConfigError(f"{path}: must be an integer, got {value!r}")
    if kind is float:
        if isinstance(value, bool):
            raise ConfigError(f"{path}: must be a number, got {value!r}")
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{path}: must be a number, got {value!r}") from None
        if not math.isfinite(number):
            raise ConfigError(f"{path}: must be a finite number, got {value!r}")
        return number
    if kind is str:
        if isinstance(value, (dict, list)):
            raise ConfigError(f"{path}: must be a string, got {value!r}")
        return str(value)
    raise ConfigError(f"{path}: unsupported config type {kind!r}")


def to_dict(config: Any) -> dict[str, Any]:
    """A plain nested dict of a config (what ``config.yaml`` holds)."""
    return dataclasses.asdict(config)


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name
