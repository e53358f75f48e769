"""How an exception is told in one line (logs, status.json, command-line errors)."""

from __future__ import annotations


def first_line(err: BaseException) -> str:
    """``"TypeName: first line of the message"`` (torch errors run to many lines)."""
    lines = str(err).strip().splitlines()
    return f"{type(err).__name__}: {lines[0]}" if lines else type(err).__name__
