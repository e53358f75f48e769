"""Where a measured figure comes from: the command line, the commit, the date and the machine,
written beside the figures in every results file (``docs/`` tables name them)."""

from __future__ import annotations

import os
import platform
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch

SOURCE = Path(__file__).resolve().parents[3]
"""The checkout spreadlab runs from (a git repository for an editable install)."""


def git_commit(where: Path = SOURCE) -> str | None:
    """The commit checked out at ``where`` (with ``+dirty`` for uncommitted changes to tracked
    files), or None outside a git checkout."""
    try:
        head = _git(where, "rev-parse", "HEAD")
        dirty = _git(where, "status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.CalledProcessError):
        return None
    return head + ("+dirty" if dirty else "")


def _git(where: Path, *args: str) -> str:
    done = subprocess.run(["git", "-C", str(where), *args], capture_output=True, text=True,
                          check=True)  # fmt: skip
    return done.stdout.strip()


def cpu_count() -> int:
    """CPUs this process may use (its affinity, e.g. a container's share), not the machine's."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux), else what ``platform`` says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine(device: str = "cpu") -> dict[str, Any]:
    """CPU count (the cores this process may use) and model, torch threads and version, the
    device."""
    return {
        "cpus": cpu_count(),
        "cpu_model": cpu_model(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "device": device,
        "platform": platform.machine(),
    }


def command_line(argv: list[str] | None = None) -> str:
    """The command as a user would type it: ``spreadlab tune qmix ...`` (also when run as
    ``python -m spreadlab.cli``), ``python benchmarks/scaling.py ...`` for a script."""
    args = list(sys.argv if argv is None else argv) or ["python"]
    program = Path(args[0]).name
    if program in ("spreadlab", "cli.py", "__main__.py"):
        head = ["spreadlab"]
    else:
        head = ["python", args[0]] if program.endswith(".py") else [args[0]]
    words = [*head, *args[1:]]
    # A variable the reader sets (``$JAXMARL_SRC``: where their checkout is) stays unquoted.
    return " ".join(w if VARIABLE.fullmatch(w) else shlex.quote(w) for w in words)


VARIABLE = re.compile(r"\$[A-Z_][A-Z0-9_]*")
"""A command-line word that names an environment variable for the reader to set."""


COMMIT_AT_START = git_commit()
"""The commit this process started from (a long measurement may outlive a checkout's HEAD)."""


def timestamp() -> str:
    """Now, as results files date their figures (local time with its UTC offset)."""
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def provenance(argv: list[str] | None = None, device: str = "cpu") -> dict[str, Any]:
    """``command``, ``commit`` (the one the measuring process started from, plus
    ``commit_at_write`` when the checkout has moved since), ``date`` and ``machine`` of a results
    file; ``argv``: the command as typed (default: this process's, program first)."""
    out = {"command": command_line(argv), "commit": COMMIT_AT_START,
           "date": timestamp(), "machine": machine(device)}  # fmt: skip
    now = git_commit()
    if now != COMMIT_AT_START:
        out["commit_at_write"] = now
    return out


def write_results(
    path: Path, figures: dict[str, Any], argv: list[str] | None = None, device: str = "cpu"
) -> Path:
    """A results file: ``figures`` and where they come from (``provenance``), as indented JSON,
    written atomically (an older file of the same name is replaced whole or kept)."""
    from spreadlab.rundir import write_json  # numpy and yaml only; kept out of this module's import

    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, {**figures, **provenance(argv, device)})
    return path
