"""Writes that survive a crash: the new file whole, or the old one, never half of either."""

from __future__ import annotations

import os
from pathlib import Path

TEMP_MARK = ".tmp-"
"""Temporary files are ``.<name>.tmp-<pid>`` beside their target (``stale_temp_files``)."""


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that a crash leaves either the old file or the new one.

    On any error (a full disk, permissions) the temporary file is removed before the error
    goes on, so nothing is left behind but the old file."""
    tmp = path.with_name(f".{path.name}{TEMP_MARK}{os.getpid()}")
    try:
        with open(tmp, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable (a no-op where directories cannot be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def stale_temp_files(folder: Path) -> list[Path]:
    """``atomic_write`` temporaries in ``folder`` whose writing process is gone (a crash, a
    full disk, SIGKILL): safe to delete, since their target was never replaced by them."""
    if not folder.is_dir():
        return []
    stale = []
    for path in folder.iterdir():
        head, mark, pid = path.name.rpartition(TEMP_MARK)
        if not (mark and head.startswith(".") and pid.isdigit()):
            continue
        if int(pid) != os.getpid() and not _alive(int(pid)):
            stale.append(path)
    return sorted(stale)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True
