"""YAML as spreadlab reads it: safe, and a key given twice in one mapping refused (PyYAML's
own loaders keep the last value silently, so ``env: {n_agents: 3}`` then ``env: {n_agents: 4}``
would train N = 4 without a word)."""

from __future__ import annotations

from typing import Any

import yaml


class DuplicateKeyError(yaml.YAMLError):
    """A mapping that gives one key twice."""

    def __init__(self, key: Any, line: int) -> None:
        super().__init__(f"key {key!r} appears twice in one mapping (line {line})")
        self.key, self.line = key, line


class _UniqueKeyLoader(yaml.SafeLoader):
    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        # The mapping's own keys only: a merge (``<<: *base``) may be overridden, as YAML says.
        seen: set[Any] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge" or not isinstance(
                key_node, yaml.ScalarNode
            ):
                continue
            key = self.construct_scalar(key_node), key_node.tag
            if key in seen:
                raise DuplicateKeyError(key[0], key_node.start_mark.line + 1)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def safe_load(text: str) -> Any:
    """``yaml.safe_load``, but a key given twice in one mapping is a ``DuplicateKeyError``."""
    return yaml.load(text, Loader=_UniqueKeyLoader)  # a SafeLoader: no arbitrary objects
