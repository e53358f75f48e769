"""Rewrite the generated tables in README.md and docs/ from their results files.

Usage: python scripts/tables.py            rewrite every ``<!-- table: NAME FILE -->`` region
       python scripts/tables.py --check    list the regions that differ; exit 1 if any does
       python scripts/tables.py --redraw   first draw each results file's stored tables again
                                           from its figures (after a change to a command's
                                           ``result_tables``; the figures are not touched)
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from spreadlab.analysis.tables import TableError, stale, write_all

ROOT = Path(__file__).resolve().parents[1]


def result_tables_of(command: str, root: Path = ROOT) -> Callable[[dict[str, Any]], dict[str, Any]]:
    """The ``result_tables`` of the command that wrote a results file (its ``command``):
    ``spreadlab NAME ...`` -> ``spreadlab.NAME``, ``python benchmarks/X.py ...`` -> that script."""
    words = command.split()
    if words[:1] == ["spreadlab"] and len(words) > 1:
        return importlib.import_module(f"spreadlab.{words[1]}").result_tables
    script = root / words[1] if len(words) > 1 else root
    if words[:1] != ["python"] or script.parent != root / "benchmarks" or not script.is_file():
        raise TableError(f"{command!r}: not a command whose tables can be drawn again")
    spec = importlib.util.spec_from_file_location(f"{script.stem}_tables", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(script.parent))  # a benchmark imports its siblings
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(script.parent))
    return module.result_tables


def drawn(data: dict[str, Any], root: Path = ROOT) -> dict[str, Any]:
    """The tables a results file's command draws from its figures, as the file would hold them
    (through JSON: NaN as null)."""
    from spreadlab.rundir import to_json

    figures = {k: v for k, v in data.items() if k != "tables"}
    found = result_tables_of(str(data.get("command", "")), root)(figures)
    return json.loads(to_json(found))


def redraw(root: Path) -> list[str]:
    """Each ``results/*.json`` with its ``tables`` drawn again from its figures; the files that
    changed."""
    from spreadlab.rundir import write_json

    changed = []
    for path in sorted((root / "results").glob("*.json")):
        data = json.loads(path.read_text())
        tables = drawn(data, root)
        if tables != data.get("tables"):
            write_json(path, {**{k: v for k, v in data.items() if k != "tables"}, "tables": tables})
            changed.append(str(path.relative_to(root)))
    return changed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true", help="change nothing; exit 1 if stale")
    parser.add_argument("--redraw", action="store_true", help="redraw the results files' tables")
    parser.add_argument(
        "--root", type=Path, default=ROOT, help="the repository (default: this one)"
    )
    args = parser.parse_args()
    try:
        if args.check:
            found = stale(args.root)
            for line in found:
                print(f"stale: {line}")
            if found:
                print("run: python scripts/tables.py", file=sys.stderr)
            return 1 if found else 0
        if args.redraw:
            for name in redraw(args.root):
                print(f"redrew {name}")
        for name in write_all(args.root):
            print(f"rewrote {name}")
    except TableError as err:
        print(f"tables: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
