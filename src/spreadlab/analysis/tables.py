"""Tables in README.md and docs/, rendered from the results files the measuring commands wrote.

A command that measures writes its tables into its results file as data, beside the figures:

    "tables": {"jaxmarl": {
        "columns": [["schedule", "schedule", "{}"], ["env steps/s", "steps_per_s", "{:,.0f}"]],
        "rows": [{"schedule": "wide", "steps_per_s": 51234.5}],
        "notes": ["an optional line printed under the table"]}}

A column is ``[header, key, format]``: ``format`` is a ``str.format`` template for the row's
value at ``key`` (``table`` and ``cell`` say how each kind of value is written). A generated
table sits between two comment lines in a Markdown file::

    <!-- table: jaxmarl results/jaxmarl.json -->
    ...written by this module, never by hand...
    <!-- /table -->

``python scripts/tables.py`` rewrites every such region from its results file, and ``--check``
lists the regions that differ from what their files give (a test runs it over the repository, so
a table edited by hand, or a results file changed without its table, fails the suite). Each
table opens with the line naming the command, commit, date and machine that measured it. This
module knows no benchmark: one renderer draws every table.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from spreadlab.common.errors import UserError

REGION = re.compile(
    r"^<!-- table: (?P<name>\S+) (?P<source>\S+) -->\n(?P<body>.*?)^<!-- /table -->$",
    re.MULTILINE | re.DOTALL,
)
DOCS = ("README.md", "docs/*.md")
"""Where regions are looked for, relative to the repository root."""


def source_line(data: dict[str, Any], source: str) -> str:
    """Which command, commit, date and machine gave a results file's figures."""
    machine = data.get("machine") or {}
    where = ", ".join(
        part
        for part in (
            f"{machine['cpus']} CPU cores" if "cpus" in machine else "",
            str(machine["cpu_model"]) if machine.get("cpu_model") else "",
            f"torch {machine['torch']}" if "torch" in machine else "",
            f"device {machine['device']}" if "device" in machine else "",
        )
        if part
    )
    commit = short(data.get("commit")) or "unknown"
    date = str(data.get("date") or "unknown")[:10]
    return (
        f"From `{source}`, written by `{data.get('command', '?')}` at commit {commit} on {date}"
        + (f" ({where})." if where else ".")
    )


def short(commit: str | None) -> str:
    """A commit as 7 hex digits, keeping the ``+dirty`` mark of an uncommitted tree."""
    if not commit:
        return ""
    sha, plus, rest = str(commit).partition("+")
    return sha[:7] + plus + rest


TEXT = "{}"
"""The format of a text column (left-aligned); any other format makes a figure column."""


def table(
    columns: Iterable[tuple[str, str, str]],
    rows: Iterable[dict[str, Any]],
    notes: Iterable[str] = (),
) -> dict[str, Any]:
    """One table as a results file holds it: ``columns`` as ``(header, key, format)``, ``rows``
    as objects keyed by those keys (a row keeps only the columns' keys), ``notes`` as lines
    under the table. Each cell is formatted now (``cell``), so a table that cannot be drawn
    fails the command that measured it."""
    heads = [list(c) for c in columns]
    keys = [key for _, key, _ in heads]
    spec = {
        "columns": heads,
        "rows": [{k: r[k] for k in keys if k in r} for r in rows],
        "notes": [str(n) for n in notes],
    }
    markdown(spec)
    return spec


def cell(value: Any, fmt: str) -> str:
    """A row's value drawn by its column's format: a number by ``fmt.format(value)``
    (``"{:,.0f}"``), an object by its fields (``"{success:.3f} / {coverage:.3f}"``); a string
    as it is (a label, or a cell its command wrote whole: ``"n/a"``, ``"**c3**"``); a null or
    missing value, or NaN (which a results file saves as null), as "-", and an object with one
    so as well (the same in memory and once saved)."""
    if missing(value):
        return "-"
    if isinstance(value, str):
        return value
    if isinstance(value, dict):
        return "-" if any(missing(v) for v in value.values()) else fmt.format(**value)
    return fmt.format(value)


def missing(value: Any) -> bool:
    """A figure not measured: null, or a non-finite float (which a results file saves as
    null), so a table reads the same before its file is written and after."""
    return value is None or (isinstance(value, float) and not math.isfinite(value))


def markdown(spec: dict[str, Any]) -> list[str]:
    """A table's Markdown lines: the header, the alignment row, a line per row, then its notes
    after a blank line."""
    columns = spec["columns"]
    if not columns or any(len(c) != 3 or not all(isinstance(x, str) for x in c) for c in columns):
        raise ValueError("columns must be [header, key, format] strings")
    lines = [
        "| " + " | ".join(header for header, _, _ in columns) + " |",
        "|" + "".join("---|" if fmt == TEXT else "---:|" for _, _, fmt in columns),
    ]
    for row in spec["rows"]:
        cells = []
        for header, key, fmt in columns:
            try:
                cells.append(cell(row.get(key), fmt))
            except (LookupError, TypeError, ValueError) as err:
                raise ValueError(
                    f"column {header!r}: {row.get(key)!r} by {fmt!r} ({err})"
                ) from None
        lines.append("| " + " | ".join(cells) + " |")
    notes = spec.get("notes") or []
    return [*lines, "", *notes] if notes else lines


OPEN, CLOSE = "<!-- table: ", "<!-- /table -->"


class TableError(UserError, ValueError):
    """A region names a results file that is missing or not JSON, a table the file lacks, or one
    that cannot be drawn."""


def render(name: str, source: str, root: Path) -> str:
    """The body of region ``name`` from ``root / source``: the source line, a blank line, the
    table, each line ending in a newline."""
    path = root / source
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise TableError(f"{source}: no such results file") from None
    except json.JSONDecodeError as err:
        raise TableError(f"{source}: not JSON ({err})") from None
    found = data.get("tables") if isinstance(data, dict) else None
    if not isinstance(found, dict) or name not in found:
        known = ", ".join(found) if isinstance(found, dict) and found else "none"
        raise TableError(f"{source}: no table {name!r} (its tables: {known})")
    try:
        lines = markdown(found[name])
    except (LookupError, TypeError, ValueError, AttributeError) as err:
        raise TableError(f"{source}: table {name} cannot be drawn ({err})") from None
    return "\n".join([source_line(data, source), "", *lines]) + "\n"


def _check_markers(text: str, where: str) -> None:
    """Every opening marker has its own closing one before the next opening (else a rewrite
    could swallow the text between two tables)."""
    depth = 0
    for number, line in enumerate(text.splitlines(), start=1):
        if line.startswith(OPEN):
            if depth or not REGION.match(line + "\n" + CLOSE):
                raise TableError(f"{where}:{number}: a table marker is not closed or malformed")
            depth = 1
        elif line == CLOSE:
            if not depth:
                raise TableError(f"{where}:{number}: {CLOSE} without its opening marker")
            depth = 0
    if depth:
        raise TableError(f"{where}: the last table marker is not closed")


def refreshed(text: str, root: Path, where: str = "") -> str:
    """``text`` with every region's body rendered again (a TableError names ``where``)."""
    _check_markers(text, where)

    def one(match: re.Match[str]) -> str:
        body = _render_in(match, root, where)
        return f"<!-- table: {match['name']} {match['source']} -->\n{body}<!-- /table -->"

    return REGION.sub(one, text)


def _render_in(match: re.Match[str], root: Path, where: str) -> str:
    """``render`` for one region of the document ``where`` (named in any TableError)."""
    try:
        return render(match["name"], match["source"], root)
    except TableError as err:
        raise TableError(f"{where}: {err}" if where else str(err)) from None


def documents(root: Path) -> list[Path]:
    """The Markdown files that may hold regions."""
    return sorted({p for pattern in DOCS for p in root.glob(pattern) if p.is_file()})


def stale(root: Path) -> list[str]:
    """``FILE: table NAME`` for every region whose body differs from its results file's."""
    out = []
    for doc in documents(root):
        text = doc.read_text()
        where = str(doc.relative_to(root))
        _check_markers(text, where)
        for match in REGION.finditer(text):
            if match["body"] != _render_in(match, root, where):
                out.append(f"{where}: table {match['name']} ({match['source']})")
    return out


def write_all(root: Path) -> list[str]:
    """Rewrite every region under ``root``; the files that changed. Every region is rendered
    before any file is written, so a bad region leaves every file as it was."""
    texts = {doc: doc.read_text() for doc in documents(root)}
    new = {doc: refreshed(text, root, str(doc.relative_to(root))) for doc, text in texts.items()}
    changed = [doc for doc in texts if new[doc] != texts[doc]]
    for doc in changed:
        doc.write_text(new[doc])
    return [str(doc.relative_to(root)) for doc in changed]
