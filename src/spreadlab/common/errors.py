"""The errors a user can fix, and how an exception is told in one line (logs, status.json,
command-line errors).

``UserError`` is the one base of every error that bad input causes: a config value, a command
line, a results file, or a run directory's state. The ``spreadlab`` command reports those in one
line with exit status 2. Any other exception is a bug of ours or of a library and keeps its
traceback (exit status 1), so that it can be reported and fixed.
"""

from __future__ import annotations


class UserError(Exception):
    """Input the user can fix: reported as one line (``spreadlab: error: ...``), exit status 2.
    Its message says what is wrong and where (a key path, a file, a run directory)."""


class InputError(UserError, ValueError):
    """A value given to a library function that it cannot use (a path, a count, a setting the
    algorithm cannot run): a ValueError to Python, and the user's to fix."""


class TooLargeError(InputError):
    """A request that would not fit in memory, refused before anything is allocated."""


def first_line(err: BaseException) -> str:
    """``"TypeName: first line of the message"`` (torch errors run to many lines)."""
    lines = str(err).strip().splitlines()
    return f"{type(err).__name__}: {lines[0]}" if lines else type(err).__name__
