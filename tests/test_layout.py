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
    """The spreadlab modules ``path`` imports, at module level or inside functions alike. A
    package's own ``__init__`` is left out: Python imports it before any of its submodules,
    which is not a circle."""
    name = module_name(path)
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            candidates = {node.module, *(f"{node.module}.{a.name}" for a in node.names)}
        elif isinstance(node, ast.Import):
            candidates = {a.name for a in node.names}
        else:
            continue
        found |= {c for c in candidates if c in known}
    return {m for m in found if m != name and not name.startswith(f"{m}.")}


def test_no_import_circles():
    files = {module_name(p): p for p in ROOT.rglob("*.py")}
    graph = {m: imports(p, set(files)) for m, p in files.items()}
    # a package importing its own submodules (a registry) is its parent edge, not a circle
    graph = {m: {d for d in deps if not d.startswith(f"{m}.")} for m, deps in graph.items()}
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
