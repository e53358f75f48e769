"""Rewrite the generated tables in README.md and docs/ from their results files.

Usage: python scripts/tables.py            rewrite every ``<!-- table: NAME FILE -->`` region
       python scripts/tables.py --check    list the regions that differ; exit 1 if any does
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from spreadlab.analysis.tables import TableError, stale, write_all

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true", help="change nothing; exit 1 if stale")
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
        for name in write_all(args.root):
            print(f"rewrote {name}")
    except TableError as err:
        print(f"tables: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
