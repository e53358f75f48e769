"""The package's layout: no module imports another that (directly or not) imports it back."""

from __future__ import annotations

import ast
from pathlib import Path

import spreadlab

ROOT = Path(spreadlab.__file__).parent


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path, known: set[str]) -> set[str]:
    """The spreadlab modules ``path`` imports, at module level or inside functions alike.
    Importing a submodule through its package (``from spreadlab.envs import scenarios``) is an
    edge to the submodule only: Python runs a package's ``__init__`` before any submodule, which
    is not a circle; importing a *name* from the package (``from spreadlab.algos import
    ALGOS``) is an edge to the package."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            submodules = {f"{node.module}.{a.name}" for a in node.names} & known
            names = [a for a in node.names if f"{node.module}.{a.name}" not in known]
            found |= submodules | ({node.module} & known if names else set())
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names} & known
    return found - {module_name(path)}


def test_no_import_circles():
    files = {module_name(p): p for p in ROOT.rglob("*.py")}
    graph = {m: imports(p, set(files)) for m, p in files.items()}
    circles = []

    def visit(node: str, path: list[str]) -> None:
        for dep in sorted(graph[node]):
            if dep == path[0]:
                circles.append(" -> ".join([*path, dep]))
            elif dep not in path and dep > path[0]:
                visit(dep, [*path, dep])

    for start in sorted(graph):
        visit(start, [start])
    assert circles == []
